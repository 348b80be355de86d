"""The ledger peer's gossip policy (``ledger.gossip``), in process: whom relay names next,
when a named peer answers, the want budget, the answer-time mean and its timers, what
push sends a member, fork evidence, and the buffer of events whose parents are missing.
No network and no clock: every time is passed in."""

import itertools
import os
import random

import pytest

from hfgat.identity import peer_key, public_bytes
from ledger.gossip import (MAX_WAITING, RELAY_ANSWER_CAP_S, RELAY_RETRIES, RELAY_RETRY_S, RELAY_SILENT_S,
                           RELAY_WANT_S, Buffer, Evidence, Holdings, Relay, fill, held, held_vector, newest_other,
                           push_targets)
from hfgat.ledger_wire import MAX_BATCH, MAX_WANT, encode_event, make_event
from ledger.hashgraph import Hashgraph

KEYS = [peer_key(0, i) for i in range(7)]


def graph(n: int = 4) -> Hashgraph:
    return Hashgraph([public_bytes(k) for k in KEYS[:n]])


def grow(hg: Hashgraph, creators: list[int], t0: int = 1) -> list:
    """Events of ``creators`` in turn, each on its creator's head and the previous event,
    inserted into ``hg``; returns them."""
    out, prev = [], None
    for k, c in enumerate(creators):
        head = hg.heads[c]
        seq = hg.nodes[head].ev.seq + 1 if head else 0
        e = make_event(KEYS[c], c, seq, head or b"", prev or b"", t0 + k)
        hg.insert(e)
        out.append(e)
        prev = e.hash
    return out


def relay(n: int = 7, me: int = 0, seed: int = 1, now: float = 100.0) -> Relay:
    return Relay(me, n, 0.01, random.Random(seed), now)


# ------------------------------------------------------------------- relay: naming
def test_the_next_member_is_one_of_the_half_least_recently_named_or_heard():
    hg, r = graph(7), relay()
    r.heard_at[:] = [0.0] * 7
    for j, t in zip(range(1, 7), (50.0, 10.0, 60.0, 20.0, 70.0, 30.0)):
        r.named_at[j] = t
    assert {r.name_next(hg, 100.0) for _ in range(200)} == {2, 4, 6}
    r.heard_at[2] = 99.0                    # just made an event: not among the least recent now
    assert {r.name_next(hg, 100.0) for _ in range(200)} == {4, 6, 1}


def test_silent_members_are_passed_over_but_a_supermajority_is_always_left():
    hg, r, now = graph(7), relay(), 100.0
    r.heard_at[:] = [0.0] * 7

    clock = itertools.count()

    def named(k=400):
        out = set()
        for _ in range(k):
            j = r.name_next(hg, now)
            r.named_at[j] = next(clock)     # as if named one after another
            out.add(j)
        return out

    assert named() == {1, 2, 3, 4, 5, 6}
    for j, ago in ((1, 0.4), (2, 0.3), (3, 0.2), (4, 0.1)):      # 4 silenced last
        r.silent_until[j] = now + 1.0 - ago
    assert named() == {1, 2, 5, 6}          # the two most recently silenced passed over
    assert len(named() | {0}) >= hg.supermajority
    r.gone.update({5, 6})                   # crashed: never named
    assert named() == {1, 2, 3, 4}
    hg.forkers.add(3)                       # known to fork: never named
    assert named() == {1, 2, 4}


def test_every_member_gone_names_one_of_the_others_anyway():
    hg, r = graph(4), relay(4)
    r.gone.update({1, 2, 3})
    assert r.name_next(hg, 100.0) in {1, 2, 3}


def test_a_message_carries_the_full_want_budget_unless_this_peer_answers_a_name():
    hg, r = graph(4), relay(4)
    top = grow(hg, [1])[0]
    nxt, want, silent = r.name(hg, 100.0)
    assert nxt != 0 and want == 4 and silent is None and r.last_named == (nxt, 100.0) and r.named_at[nxt] == 100.0
    assert r.should_answer(hg, top, busy=False, want=3)      # idle, but a waiting member named within 3 hops
    assert r.name(hg, 101.0)[1] == 2                          # one hop less
    assert r.name(hg, 102.0)[1] == 4                          # used once
    assert r.should_answer(hg, top, busy=True, want=0)
    assert r.name(hg, 103.0)[1] == 4                          # busy: the full budget
    assert r.counts["made_for_want"] == 1 and r.counts["made_named"] == 1


def test_a_named_peer_that_is_idle_or_has_moved_on_does_not_answer():
    hg, r = graph(4), relay(4)
    top, mine = grow(hg, [1, 0])
    r.named_by = top.hash
    assert not r.should_answer(hg, top, busy=False, want=0) and r.counts["named_idle"] == 1
    assert r.named_by is None
    assert not r.should_answer(hg, top, busy=True) and r.counts["named_superseded"] == 1   # own head is newer
    newer = grow(hg, [2], t0=10)[0]
    assert r.should_answer(hg, newer, busy=True)


def test_a_name_whose_event_lacks_parents_is_kept_for_later():
    r = relay(4)
    r.named_early(b"h" * 32, 3)
    assert (r.named_by, r.named_want, r.counts["named_parents_missing"]) == (b"h" * 32, 3, 1)


# ------------------------------------------------------------------- relay: answers and timers
def test_the_answer_time_mean_learns_from_the_named_members_first_answer_only():
    hg, r = graph(4), relay(4)
    mine = grow(hg, [0])[0]
    r.named(2, 100.0)
    r.sent_named(mine.hash, b"msg", 100.0)
    assert r.awaiting == (mine.hash, b"msg", 100.0, 0, 2)
    start = r.answer_s
    answer = make_event(KEYS[2], 2, 0, b"", mine.hash, 5)
    r.inserted(answer, 100.004)
    assert r.awaiting is None and r.answer_s == pytest.approx(start + 0.1 * (0.004 - start))
    assert r.heard_at[2] == 100.004

    r.sent_named(mine.hash, b"msg", 200.0)          # a bridging member answers instead: no sample
    before = r.answer_s
    r.inserted(make_event(KEYS[3], 3, 0, b"", mine.hash, 6), 200.05)
    assert r.awaiting is None and r.answer_s == before

    r.named(1, 300.0)
    r.sent_named(mine.hash, b"msg", 300.0)          # a very late answer counts at most the cap
    r.inserted(make_event(KEYS[1], 1, 0, b"", mine.hash, 7), 310.0)
    assert r.answer_s == pytest.approx(before + 0.1 * (RELAY_ANSWER_CAP_S - before))


def test_an_unanswered_name_is_resent_at_most_relay_retries_times():
    r = relay(4)
    wait = r.retry_wait()
    assert wait == max(RELAY_RETRY_S, 3 * r.answer_s)
    assert r.retry_at(wait) == float("inf") and r.resend_due(1e9, wait) is None
    r.sent_named(b"e" * 32, b"payload", 100.0)
    assert r.retry_at(wait) == 100.0 + wait
    assert r.resend_due(100.0 + wait / 2, wait) is None
    t = 100.0
    for k in range(RELAY_RETRIES):
        t += wait
        assert r.resend_due(t, wait) == b"payload"
        r.resent(t)
    assert r.resend_due(t + 10, wait) is None and r.retry_at(wait) == float("inf")
    assert r.counts["resent"] == RELAY_RETRIES
    r.answer_s = 0.01
    assert r.retry_wait() == pytest.approx(0.03)


def test_the_stall_timer_is_random_between_one_and_two_times_its_base():
    r = relay(4)
    assert all(0.01 <= r.stall() < 0.02 for _ in range(100))
    r.answer_s = 0.01                       # slow answers: at least 3 of them
    assert all(0.03 <= r.stall() < 0.06 for _ in range(100))


def test_a_reported_silence_is_doubted_when_the_member_was_heard_a_moment_ago():
    r = relay(7, now=0.0)
    r.heard_at[2], r.heard_at[3] = 99.995, 99.0
    r.told_silent(2, 100.0)
    r.told_silent(3, 100.0)
    r.told_silent(0, 100.0)                 # this peer itself: ignored
    assert r.silent_until[2] == 0.0 and r.silent_until[3] == 100.0 + RELAY_SILENT_S and r.silent_until[0] == 0.0
    assert r.counts["silence_doubted"] == 1


def test_bridging_marks_the_named_member_silent_only_if_nothing_came_from_it_since():
    r = relay(7, now=0.0)
    r.named(4, 50.0)
    r.heard_at[4] = 51.0                    # it answered (the stall was elsewhere)
    r.bridging(60.0)
    assert r.silent_until[4] == 0.0 and r.tell_silent is None
    r.named(5, 70.0)
    r.bridging(80.0)
    assert r.silent_until[5] == 80.0 + RELAY_SILENT_S and r.tell_silent == 5
    assert r.name(graph(7), 81.0)[2] == 5 and r.tell_silent is None     # said once


def test_missing_parents_are_asked_for_at_most_every_relay_want_s():
    r = relay(4)
    assert r.ask_due(1.0) and not r.ask_due(1.0 + RELAY_WANT_S / 2) and r.ask_due(1.0 + 2 * RELAY_WANT_S)
    assert r.counts["asked"] == 2


# ------------------------------------------------------------------- what members hold; push
def test_push_sends_a_member_what_it_lacks_parents_first_and_no_more_than_a_batch():
    hg = graph(4)
    events = grow(hg, [0, 1, 2, 3, 0, 1])
    h = Holdings(0, 4)
    assert h.batch_for(hg, 1) == events                     # knows nothing yet: all, in order
    h.heard(1, [0, 0, -1, -1])
    assert h.batch_for(hg, 1) == [e for e in events if (e.creator, e.seq) not in ((0, 0), (1, 0))]
    h.sent_to([1], events)
    assert h.batch_for(hg, 1) == []
    twin = make_event(KEYS[3], 3, 0 + 1, events[3].hash, b"", 99, (b"twin",))      # a second seq 1
    assert h.batch_for(hg, 1, twin) == [twin]
    many = graph(4)
    grow(many, [0, 1] * (MAX_BATCH // 2 + 10))
    assert len(Holdings(0, 4).batch_for(many, 2)) == MAX_BATCH


def test_a_relayed_event_counts_as_held_by_every_member_but_its_sender_and_this_peer():
    hg = graph(4)
    e = grow(hg, [2])[0]
    stranger = make_event(KEYS[3], 3, 0, b"", b"", 9)         # not in the graph: not counted
    h = Holdings(0, 4)
    h.relayed(hg, [e, stranger], sender=1)
    assert [h.sent[j][2] for j in range(4)] == [-1, -1, 0, 0] and h.sent[2][3] == -1


def test_push_targets_are_distinct_others_and_repeat_with_the_seed():
    got = push_targets(2, 7, 3, random.Random(5))
    assert len(set(got)) == 3 and 2 not in got and got == push_targets(2, 7, 3, random.Random(5))
    assert sorted(push_targets(0, 4, 9, random.Random(1))) == [1, 2, 3]


def test_fork_evidence_goes_once_to_each_member():
    ev = Evidence(0, 4)
    assert not ev.pending() and ev.for_all([1, 2, 3]) == []
    ev.events += [make_event(KEYS[1], 1, 0, b"", b"", t) for t in range(MAX_WANT + 5)]
    assert ev.pending()
    assert ev.for_member(1) == ev.events[:MAX_WANT] and ev.for_member(1) == ev.events[MAX_WANT:]
    assert ev.for_member(1) == []
    assert ev.for_all([1, 2, 3]) == ev.events[:MAX_WANT]      # the least-sent member decides
    assert ev.for_all([1, 2, 3]) == ev.events[MAX_WANT:] and not ev.pending()


# ------------------------------------------------------------------- what this peer holds
def test_held_recognises_an_event_by_creator_position_and_signature_without_decoding_it():
    hg = graph(4)
    e = grow(hg, [1])[0]
    x = encode_event(e)
    assert held(hg, x, 4)
    assert not held(hg, x[:6] + [bytes(64)], 4)               # a twin: another signature
    assert not held(hg, [9] + x[1:], 4) and not held(hg, "junk", 4) and not held(hg, [1, "0"] + x[2:], 4)


def test_vectors_fill_and_the_newest_other_head():
    hg = graph(4)
    assert held_vector(hg) == [-1] * 4 and newest_other(hg, 0) is None
    events = grow(hg, [0, 1, 1, 2])
    assert held_vector(hg) == [0, 1, 0, -1]
    assert newest_other(hg, 0) == events[3].hash and newest_other(hg, 2) == events[2].hash
    assert fill(hg, [events[2].hash]) == [events[1], events[2]]    # with its self-ancestors, parents first
    assert fill(hg, [os.urandom(32)]) == []


# ------------------------------------------------------------------- the buffer
def test_the_buffer_inserts_parents_first_and_keeps_events_whose_parents_are_missing():
    src, hg = graph(4), graph(4)
    a, b, c, d = grow(src, [0, 1, 2, 3])
    buf, got, refused = Buffer(4), [], []
    buf.insert(hg, [d, c], got.append, lambda: refused.append(1))     # parents not yet here
    assert got == [] and buf.waiting == [d, c] and buf.missing(hg) == [c.hash, b.hash]
    buf.insert(hg, [b, a], got.append, lambda: refused.append(1))
    assert got == [a, b, c, d] and buf.waiting == [] and refused == []


def test_the_buffer_refuses_forged_events_and_caps_each_member_when_full():
    hg, buf, refused = graph(4), Buffer(4), []

    def orphans(key, creator, k):
        return [make_event(key, creator, 1 + i, os.urandom(32), os.urandom(32), i) for i in range(k)]

    buf.insert(hg, orphans(peer_key(99, 1), 1, 30), lambda e: None, lambda: refused.append(1))
    assert buf.waiting == [] and len(refused) == 30
    mine = orphans(KEYS[2], 2, 10)
    buf.insert(hg, mine, lambda e: None, lambda: refused.append(1))
    buf.insert(hg, orphans(KEYS[1], 1, MAX_WAITING + 100), lambda e: None, lambda: refused.append(1))
    assert len(buf.waiting) <= MAX_WAITING and set(mine) <= set(buf.waiting)
    assert sum(e.creator == 1 for e in buf.waiting) == MAX_WAITING // 4 and len(refused) == 30


def test_an_event_already_verified_is_not_verified_again(monkeypatch):
    import ledger.gossip as gossip

    src, hg = graph(4), graph(4)
    a, b = grow(src, [0, 1])
    calls = []
    real = gossip.ed25519.verify
    monkeypatch.setattr(gossip.ed25519, "verify", lambda *x: calls.append(1) or real(*x))
    Buffer(4).insert(hg, [b], lambda e: None, lambda: None, checked=b.hash)
    assert calls == []
