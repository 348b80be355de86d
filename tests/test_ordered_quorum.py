"""A ledger decision takes effect at a process once f + 1 of the n peers signed it at the
same place of the order, and in the order's order (hfgat.decisions.OrderedQuorum): one
Byzantine peer, or any process on the network, cannot make a decision take effect or
reorder two. Real Ed25519 keys and signatures; the transport is left out (the
coordinator-handover run test covers the processes)."""

import json

import msgpack
import pytest

from hfgat.decisions import (GAP_S, DecisionStream, OrderedQuorum, authorize, decision_stream, ordered_message,
                             sign_decision)
from hfgat.identity import key_list_file, public_keys as ledger_public_keys, region_key
from hfgat.errors import ConfigError, WireError
from ledger.peer import peer_key
from hfgat.identity import public_bytes

BASE = "hfgat/qtest"
FOUR = [public_bytes(peer_key(5, i)).hex() for i in range(4)]
"""four distinct peer keys (hex), for the process configs below"""


def _members(n: int, seed: int = 5):
    keys = [peer_key(seed, i) for i in range(n)]
    return keys, [public_bytes(k) for k in keys]


def test_a_decision_takes_effect_at_the_f_plus_1th_signed_copy_and_once():
    keys, pubs = _members(7)                 # f = 2: three copies
    q = OrderedQuorum(BASE, pubs)
    tx = b"quarantine region=0 uav=4"
    assert q.offer(ordered_message(keys[0], BASE, 0, 0, tx), 0.0) == []
    assert q.offer(ordered_message(keys[0], BASE, 0, 0, tx), 0.0) == []    # the same peer twice counts once
    assert q.offer(ordered_message(keys[5], BASE, 5, 0, tx), 0.0) == []
    assert q.offer(ordered_message(keys[3], BASE, 3, 0, tx), 0.0) == [tx]
    for j in (1, 2, 4, 6):                   # the other copies change nothing
        assert q.offer(ordered_message(keys[j], BASE, j, 0, tx), 0.1) == []
    assert q.counts["applied"] == 1 and q.counts["late"] == 4


def test_f_byzantine_peers_cannot_make_a_decision_take_effect_or_replace_one():
    keys, pubs = _members(4)                 # f = 1: two copies
    q = OrderedQuorum(BASE, pubs)
    forged, real = b"coordinator region=0 uav=3 was=0", b"coordinator region=0 uav=1 was=0"
    assert q.offer(ordered_message(keys[2], BASE, 2, 0, forged), 0.0) == []       # peer 2 is Byzantine
    assert q.offer(ordered_message(keys[2], BASE, 2, 0, real), 0.0) == []         # and changes its mind: a conflict
    assert q.counts["conflicting"] == 1
    assert q.offer(ordered_message(keys[0], BASE, 0, 0, real), 0.0) == []
    assert q.offer(ordered_message(keys[1], BASE, 1, 0, real), 0.0) == [real]
    # a copy signed by a key outside the membership, claiming to be a member, is refused
    outsider = peer_key(99, 0)
    with pytest.raises(WireError, match="bad signature of peer 1"):
        q.offer(ordered_message(outsider, BASE, 1, 1, forged), 0.0)
    # ... and so is a member's copy from another run (the signature binds the run's key base)
    with pytest.raises(WireError, match="bad signature"):
        q.offer(ordered_message(keys[0], "hfgat/other", 0, 1, forged), 0.0)
    for bad, why in ((b"\xc1", "not an ordered"), (msgpack.packb({"peer": 0, "index": 1, "tx": b"x"}), "not an ordered"),
                     (ordered_message(keys[0], BASE, 7, 1, forged), "members are 0..3"),
                     (msgpack.packb({"peer": 0, "index": -1, "tx": b"x", "sig": b"s"}), "index >= 0")):
        with pytest.raises(WireError, match=why):
            q.offer(bad, 0.0)
    assert q.counts["applied"] == 1 and q.next == 1


def test_decisions_take_effect_in_the_order_even_when_a_later_one_reaches_its_quorum_first():
    keys, pubs = _members(4)
    q = OrderedQuorum(BASE, pubs)
    first, second = b"coordinator region=0 uav=1 was=0", b"coordinator region=0 uav=2 was=1"
    # the Byzantine peer 3 rushes index 1; with the first honest copy of it, index 1 has
    # its two signers while index 0 has one
    assert q.offer(ordered_message(keys[3], BASE, 3, 1, second), 0.0) == []
    assert q.offer(ordered_message(keys[0], BASE, 0, 0, first), 0.0) == []
    assert q.offer(ordered_message(keys[0], BASE, 0, 1, second), 0.0) == []      # held back behind index 0
    assert q.offer(ordered_message(keys[1], BASE, 1, 0, first), 0.0) == [first, second]


def test_a_missed_index_is_passed_over_only_after_the_gap_period():
    keys, pubs = _members(4)
    q = OrderedQuorum(BASE, pubs)
    tx = b"adopt model version=2 sha256=ab"
    # subscribed late: index 0 went by before; index 1 has its quorum at t = 10
    for j in (0, 1):
        assert q.offer(ordered_message(keys[j], BASE, j, 1, tx), 10.0) == []
    assert q.poll(10.0 + GAP_S / 2) == []
    assert q.poll(10.0 + GAP_S) == [tx]
    assert q.counts["skipped"] == 1 and q.next == 2


def test_copies_far_beyond_the_next_index_are_refused():
    keys, pubs = _members(4)
    q = OrderedQuorum(BASE, pubs)
    with pytest.raises(WireError, match="beyond the next"):
        q.offer(ordered_message(keys[0], BASE, 0, 10**9, b"x"), 0.0)
    assert q.votes == {}


def test_ledger_keys_in_a_config_are_checked():
    _, pubs = _members(4)
    assert ledger_public_keys([p.hex() for p in pubs]) == pubs
    assert decision_stream(BASE, (), ()) is None
    assert decision_stream(BASE, [p.hex() for p in pubs], [pubs[0].hex()]).quorum.need == 2
    with pytest.raises(ConfigError, match="authority_keys"):
        decision_stream(BASE, [p.hex() for p in pubs], ())
    for bad in (["zz"], [pubs[0].hex()[:10]], [3]):
        with pytest.raises(ConfigError, match="ledger_keys"):
            ledger_public_keys(bad)


def test_a_key_list_file_is_read_and_checked(tmp_path):
    _, pubs = _members(4)
    good = tmp_path / "members.json"
    good.write_text(json.dumps([p.hex() for p in pubs]))
    assert key_list_file(good, "--members") == tuple(p.hex() for p in pubs)
    for text, why in (("{}", "not a list"), ('["ab"]', "32 bytes"), ("nope", "readable JSON")):
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(ConfigError, match=f"--members.*{why}|--members: every key"):
            key_list_file(tmp_path / "bad.json", "--members")
    with pytest.raises(ConfigError, match="--members: .*missing.json"):
        key_list_file(tmp_path / "missing.json", "--members")


@pytest.mark.parametrize("module,cfg,match", [
    ("regional_server", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "region": 0, "index": 0, "members": [0, 1], "theta0": [0.0], "out": "o",
                         "ledger": {"peers": 4, "peer_keys": FOUR[:3]}}, "one public key per ledger peer (4), got 3"),
    ("regional_server", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "region": 0, "index": 0, "members": [0, 1], "theta0": [0.0], "out": "o",
                         "ledger": {"peers": 4, "peer_keys": ["xy"] * 4}}, "64-digit hex"),
    ("regional_server", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "region": 0, "index": 0, "members": [0, 1], "theta0": [0.0], "out": "o",
                         "ledger": {"peers": 4, "peer_keys": ["00" * 32] * 4, "authority_keys": FOUR[:1]}}, "distinct"),
    ("regional_server", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "region": 0, "index": 0, "members": [0, 1], "theta0": [0.0], "out": "o",
                         "ledger": {"peers": 4, "authority_keys": FOUR[:1]}}, "peer_keys"),
    ("sim_world", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "spec": {}, "out": "o", "ledger": {"peers": 1, "peer_keys": ["ab"]}},
     "32 bytes"),
    ("sim_world", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "spec": {}, "out": "o", "ledger": {"peers": 1, "peer_keys": FOUR[:1]}},
     "authority_keys"),
    ("sim_world", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "spec": {}, "out": "o", "ledger_keys": FOUR},
     "unknown key 'ledger_keys'"),
    ("regional_server", {"run": "q", "connect": ["tcp/127.0.0.1:1"], "region": 1, "index": 0, "members": [0, 1],
                         "theta0": [0.0], "out": "o", "ledger": {"peers": 4, "peer_keys": FOUR,
                                                                 "authority_keys": ["00" * 32] * 2}},
     "not the one in ledger.authority_keys"),
])
def test_a_process_configured_with_bad_ledger_keys_exits_2_with_one_line(tmp_path, module, cfg, match):
    import json
    import subprocess
    import sys

    from conftest import ROOT

    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(cfg))
    r = subprocess.run([sys.executable, "-m", module, "--config", str(path)], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and match in lines[0], r.stderr


def test_only_a_decision_signed_by_the_region_it_concerns_takes_effect():
    keys, pubs = _members(4)
    regions = [region_key(5, r) for r in range(2)]
    stream = DecisionStream(BASE, pubs, [public_bytes(k) for k in regions])
    good = sign_decision(regions[1], BASE, b"quarantine uav=30 region=1 by=region1.0")
    assert authorize(good, BASE, stream.authorities) == b"quarantine uav=30 region=1 by=region1.0"
    assert authorize(sign_decision(regions[0], BASE, b"adopt model version=3 sha256=ab"), BASE,
                     stream.authorities) == b"adopt model version=3 sha256=ab"       # global: region 0
    for bad, why in ((b"quarantine uav=30 region=1", "unsigned"),
                     (sign_decision(regions[0], BASE, b"quarantine uav=30 region=1"), "not signed by region 1"),
                     (good.replace(b"uav=30", b"uav=31"), "not signed by region 1"),
                     (sign_decision(regions[1], "hfgat/other", b"quarantine uav=30 region=1"), "not signed"),
                     (sign_decision(regions[1], BASE, b"quarantine uav=3 region=7"), "regions are 0..1"),
                     (b"coordinator region=x uav=1 sig=zz", "bad region or signature")):
        with pytest.raises(WireError, match=why):
            authorize(bad, BASE, stream.authorities)
    # through the stream: an unauthorized decision ordered by the ledger is counted, not acted on
    forged = b"quarantine uav=31 region=1 by=region1.0"
    for i, tx in enumerate((forged, good)):
        for j in (0, 1):
            got = stream.offer(ordered_message(keys[j], BASE, j, i, tx), 0.0)
    assert got == [(good, b"quarantine uav=30 region=1 by=region1.0")]
    assert stream.counts["unauthorized"] == 1 and stream.counts["applied"] == 2
    with pytest.raises(ValueError):
        sign_decision(regions[0], BASE, b"x sig=00")


def test_coordinator_changes_come_out_of_the_stream_and_a_malformed_one_is_counted():
    keys, pubs = _members(4)
    region = region_key(5, 0)
    stream = DecisionStream(BASE, pubs, [public_bytes(region)])
    good = sign_decision(region, BASE, b"coordinator region=0 uav=4 was=0")
    bad = sign_decision(region, BASE, b"coordinator region=0 uav=four was=0")
    other = sign_decision(region, BASE, b"quarantine region=0 uav=2")
    got = []
    for i, tx in enumerate((bad, other, good)):
        for j in (0, 1):
            got += stream.coordinators(ordered_message(keys[j], BASE, j, i, tx), 0.0)
    assert got == [(good, 0, 4)]
    assert stream.counts["malformed"] == 1 and stream.counts["applied"] == 3


def test_extreme_and_mistyped_copies_raise_wire_error_only_and_change_nothing():
    """Issue 18: every copy on ``ledger/ordered/<i>`` is checked against its schema
    before use. A boolean where a peer or index belongs (True packs as a boolean, and was
    taken for 1: a member's signature at peer 1 made it count), huge, infinite or
    negative numbers, a decision over MAX_TX_BYTES signed by a member (it was taken: a
    process then held it), a short signature, a message over MAX_ORDERED_BYTES, other
    types and non-msgpack bytes: each raises WireError, never another exception, and the
    quorum holds nothing."""
    import random

    from hfgat.decisions import MAX_ORDERED_BYTES, MAX_TX_BYTES, ordered_signed_part

    keys, pubs = _members(4)
    q = OrderedQuorum(BASE, pubs)
    tx = b"quarantine region=0 uav=1"
    sig1 = keys[1].sign(ordered_signed_part(BASE, 1, 0, tx))
    big = b"x" * (MAX_TX_BYTES + 1)
    bad = [msgpack.packb({"peer": True, "index": 0, "tx": tx, "sig": sig1}),
           msgpack.packb({"peer": 1, "index": False, "tx": tx, "sig": sig1}),
           ordered_message(keys[1], BASE, 1, 0, big),
           msgpack.packb({"peer": 1, "index": 0, "tx": tx, "sig": sig1[:63]}),
           msgpack.packb({"peer": 1, "index": 0, "tx": b"", "sig": sig1}),
           msgpack.packb({"peer": 1, "index": 0, "tx": tx, "sig": sig1, "pad": b"x" * MAX_ORDERED_BYTES})]
    for v in (float("inf"), float("nan"), 1e300, 2 ** 64 - 1, -2 ** 63, "1", [1], {"a": 1}, None, b"\x00" * 40):
        for f in ("peer", "index", "tx", "sig"):
            bad.append(msgpack.packb({"peer": 1, "index": 0, "tx": tx, "sig": sig1, f: v}))
    rng = random.Random(18)
    bad += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))) for _ in range(300)]
    bad += [msgpack.packb(x) for x in ([1, 2], 7, "peer", None, {"peer": {"x": 1}}, [[[[]]]])]
    bad += [b"\x91" * 100_000, b"\xdf\xff\xff\xff\xff"]           # deep nesting; a map claiming 4 billion entries
    for raw in bad:
        with pytest.raises(WireError):
            q.offer(raw, 0.0)
    assert q.votes == {} and q.counts["copies"] == 0 and q.held == [0] * 4
    # the true copy at peer 1 still counts (nothing above was taken for it)
    assert q.offer(ordered_message(keys[1], BASE, 1, 0, tx), 0.0) == []
    assert q.offer(ordered_message(keys[2], BASE, 2, 0, tx), 0.0) == [tx]


def test_a_byzantine_member_cannot_make_a_process_hold_more_than_its_budget_of_copies():
    """A member may sign copies at up to MAX_AHEAD indices ahead: with decisions of
    MAX_TX_BYTES that was 640 MB held at every process. Past MAX_HELD_BYTES of its copies
    waiting for their quorum, its next ones raise WireError (counted over_budget); the
    other members' copies still count, and the budget frees as the order goes past."""
    from hfgat.decisions import MAX_HELD_BYTES, MAX_TX_BYTES

    keys, pubs = _members(4)
    q = OrderedQuorum(BASE, pubs)
    fill = b"quarantine region=0 uav=2 " + b"x" * (MAX_TX_BYTES - 40)
    fits = MAX_HELD_BYTES // len(fill)
    for i in range(fits):
        assert q.offer(ordered_message(keys[3], BASE, 3, 1 + i, fill), 0.0) == []
    with pytest.raises(WireError, match="holds"):
        q.offer(ordered_message(keys[3], BASE, 3, 1 + fits, fill), 0.0)
    assert q.counts["over_budget"] == 1 and q.held[3] <= MAX_HELD_BYTES
    tx = b"quarantine region=0 uav=1"
    assert q.offer(ordered_message(keys[0], BASE, 0, 0, tx), 0.0) == []
    assert q.offer(ordered_message(keys[1], BASE, 1, 0, tx), 0.0) == [tx]
    # the order goes past peer 3's copies (the others ordered something else there)
    for i in range(1, fits + 1):
        for j in (0, 1):
            q.offer(ordered_message(keys[j], BASE, j, i, b"adopt model version=%d" % i), 0.0)
    assert q.next == fits + 1 and q.held[3] == 0
    assert q.offer(ordered_message(keys[3], BASE, 3, fits + 1, fill), 0.0) == []


@pytest.mark.parametrize("text", [b"coordinator region=0 uav=+3", b"coordinator region=0 uav=",
                                  b"coordinator region=0 uav=1_0", b"coordinator region=0 uav=" + b"9" * 5000,
                                  b"coordinator region=-1 uav=3", b"coordinator region=0 uav=\xc2\xb2"])
def test_a_decisions_integer_fields_are_plain_small_decimals(text):
    from hfgat.decisions import region_uav

    with pytest.raises(WireError, match="integer region= and uav="):
        region_uav(text, "coordinator")
