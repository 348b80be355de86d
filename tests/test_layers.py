"""Layers 1 and 2: attention, features, Algorithm 2, neighbour selection, labels."""

import math
from collections import deque

import numpy as np
import pytest
import torch

from agents.agent import DEFAULT_CHECKPOINT
from agents.controller import ControllerParams
from agents.features import (N_FEATURES, N_OWN, Sample, SelfLabeler, TrackTable, closest_approach, own_features,
                             pair_features)
from agents.hierarchy import HierarchicalPolicy, k_regional, select_regional
from agents.privacy import laplace_noise
from agents.tgat import HFGATModel, TGATConfig
from hfgat.metrics import auc, precision_recall, truth_labels


def random_batch(B=4, N=6, T=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(B, N, T, N_FEATURES, generator=g)
    own = torch.randn(B, N_OWN, generator=g)
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[1, 4:] = False
    return feats, own, mask


def test_attention_weights_are_a_distribution_over_each_neighbourhood():
    m = HFGATModel(TGATConfig(), TGATConfig())
    feats, own, mask = random_batch()
    logit, alpha, ctx = m.local(feats, own, mask)
    assert logit.shape == (4, 6) and alpha.shape == (4, 6) and ctx.shape == (4, 32)
    assert torch.all(alpha >= 0) and torch.all(alpha <= 1)
    torch.testing.assert_close(alpha.sum(dim=1), torch.ones(4))
    assert torch.all(alpha[1, 4:] == 0)


def test_output_is_invariant_to_the_order_of_neighbours():
    m = HFGATModel(TGATConfig(), TGATConfig())
    feats, own, mask = random_batch()
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    l1, a1, c1 = m.local(feats, own, torch.ones_like(mask))
    l2, a2, c2 = m.local(feats[:, perm], own, torch.ones_like(mask))
    torch.testing.assert_close(l1[:, perm], l2, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a1[:, perm], a2, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(c1, c2, atol=1e-5, rtol=1e-5)


def tracks_for(rel_p0, rel_v, own_v=(0.0, 0.0, 0.0), ticks=8, dt=0.1):
    tt = TrackTable()
    own_v = np.asarray(own_v, dtype=float)
    for k in range(ticks):
        t = k * dt
        own_p = np.array([0.0, 0.0, 50.0]) + own_v * t
        det = {}
        for j, (p0, v) in enumerate(zip(rel_p0, rel_v)):
            p = own_p + np.asarray(p0) + (np.asarray(v)) * t
            det[j + 1] = Sample(t, p, own_v + np.asarray(v), 0)
        tt.update(t, own_p, own_v, det, {})
    return tt


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.is_file(), reason="no shipped checkpoint")
def test_shipped_checkpoint_ranks_a_collision_course_above_a_receding_neighbour():
    model, meta = HFGATModel.load(DEFAULT_CHECKPOINT)
    assert DEFAULT_CHECKPOINT.stat().st_size <= 1 << 20
    # neighbour 1 heads straight at us (8 m/s closing from 20 m), neighbour 2 recedes
    tt = tracks_for([(20.0, 0, 0), (-20.0, 0, 0)], [(-8.0, 0, 0), (-8.0, 0, 0)])
    ids = np.array([1, 2])
    feats = torch.from_numpy(tt.features(ids))[None]
    own = torch.from_numpy(own_features(np.zeros(3), np.array([1.0, 0, 0])))[None]
    with torch.inference_mode():
        logit, _, _ = model.local(feats, own, torch.ones(1, 2, dtype=torch.bool))
    risk = torch.sigmoid(logit)[0]
    assert risk[0] > risk[1] + 0.3, risk


class CountingBlock(torch.nn.Module):
    """Wraps a block and counts calls (to see whether layer 2 ran)."""

    def __init__(self, block):
        super().__init__()
        self.block = block
        self.calls = 0

    def forward(self, *a):
        self.calls += 1
        return self.block(*a)


class FixedRisk(torch.nn.Module):
    def __init__(self, value):
        super().__init__()
        self.value = value

    def forward(self, feats, own, mask):
        B, N = mask.shape
        logit = torch.full((B, N), math.log(self.value / (1 - self.value)))
        return logit, torch.full((B, N), 1.0 / N), torch.zeros(B, 32)


@pytest.mark.parametrize("risk,reflexive", [(0.95, True), (0.5, False)])
def test_algorithm_2_returns_the_reflexive_manoeuvre_above_tau_without_layer_2(risk, reflexive):
    model = HFGATModel(TGATConfig(), TGATConfig())
    model.local = FixedRisk(risk)
    model.regional = CountingBlock(model.regional)
    pol = HierarchicalPolicy(model, 100, ControllerParams(), np.zeros((0, 6)))
    tt = tracks_for([(15.0, 2.0, 0), (40.0, -5.0, 0), (-30.0, 0, 0), (0, 60.0, 0)], [(-5.0, 0, 0)] * 4)
    d = pol.decide(0.7, np.array([0.0, 0, 50.0]), np.zeros(3), np.array([200.0, 0, 50]), tt)
    assert d.reflexive is reflexive
    assert (model.regional.calls == 0) is reflexive
    assert (d.l2_ms is None) is reflexive
    assert d.risk_local == pytest.approx(risk, abs=1e-5)
    assert d.l1_ms >= 0


def test_regional_selection_mixes_nearest_aligned_and_coordinator_with_k_log2_n():
    assert [k_regional(n) for n in (2, 10, 20, 50, 100, 500)] == [1, 4, 5, 6, 7, 9]
    own_p, own_v = np.zeros(3), np.array([10.0, 0, 0])
    rng = np.random.default_rng(0)
    ids = np.arange(100, 140)
    pos = rng.uniform(-300, 300, (40, 3))
    vel = rng.normal(0, 5, (40, 3))
    vel[[30, 31]] = [[9.0, 0.1, 0], [11.0, -0.2, 0]]      # the two most aligned, far away
    pos[[30, 31]] = [[280.0, 250, 0], [-260.0, 270, 0]]
    coordinator = 117
    k = k_regional(500)
    sel = select_regional(ids, pos, vel, own_p, own_v, k, (coordinator,))
    d = np.linalg.norm(pos - own_p, axis=1)
    assert len(sel) == k == 9 and len(set(sel.tolist())) == k
    assert set(sel[:3].tolist()) == set(np.argsort(d)[:3].tolist())
    assert set(sel[3:5].tolist()) == {30, 31}
    assert ids[sel[5]] == coordinator


def test_closest_approach_and_labels_agree_with_hand_computation():
    # relative position (10, 5, 0), relative velocity (-2, 0, 0): closest at t = 5 s, 5 m
    t, d = closest_approach(np.array([10.0, 5.0, 0.0]), np.array([-2.0, 0.0, 0.0]))
    assert t == pytest.approx(5.0) and d == pytest.approx(5.0)
    # ground-truth labeller: j approaches i to 2 m at tick 20 (2 s), horizon 3 s (30 ticks)
    K, n = 60, 2
    traj = np.zeros((K, n, 3))
    ts = np.arange(K) * 0.1
    traj[:, 1, 0] = np.abs(ts - 2.0) * 4.0 + 2.0          # distance 2 m at t = 2 s
    lab = truth_labels(traj, np.array([0, 15, 25, 19]), np.array([0, 0, 0, 0]), np.array([1, 1, 1, 1]), 30, 3.0)
    # from tick 0 the closest approach (t=2 s) is inside 3 s; from 25 it is past; 19 sees tick 20
    assert lab.tolist() == [1.0, 1.0, 0.0, 1.0]
    # the UAV's self-labeller sees the same from its own observations
    sl = SelfLabeler(radius=3.0, horizon=3.0)
    sl.add(0.0, np.array([1]), np.zeros((1, 8, N_FEATURES)), np.zeros(N_OWN))
    sl.add(2.5, np.array([1]), np.zeros((1, 8, N_FEATURES)), np.zeros(N_OWN))
    for k in range(K):
        sl.observe(ts[k], np.array([1]), np.array([traj[k, 1, 0]]))
    done = sl.ready(5.9)
    assert [float(x[2][0]) for x in done] == [1.0, 0.0]


def test_auc_and_precision_recall_by_hand():
    y = np.array([0, 0, 1, 1, 0, 1])
    s = np.array([0.1, 0.4, 0.35, 0.8, 0.2, 0.9])
    # positive scores 0.35, 0.8, 0.9 vs negatives 0.1, 0.4, 0.2: 8 of 9 pairs ordered
    assert auc(y, s) == pytest.approx(8 / 9)
    pr = precision_recall(y, s, 0.5)
    assert pr["precision"] == 1.0 and pr["recall"] == pytest.approx(2 / 3)


def test_position_privacy_noise_has_the_laplace_radius():
    rng = np.random.default_rng(0)
    r = np.array([np.linalg.norm(laplace_noise(rng, 0.5)) for _ in range(20000)])
    assert r.mean() == pytest.approx(3 / 0.5, rel=0.03)     # Gamma(3, 1/eps): mean 3 / eps


def test_features_mark_missing_ticks_and_age():
    tt = TrackTable(window=8)
    for k in range(5):
        t = k * 0.1
        det = {7: Sample(t, np.array([10.0, 0, 50]), np.zeros(3), 0)} if k >= 2 else {}
        rad = {9: Sample(t - 0.3, np.array([0.0, 50, 50]), np.zeros(3), 1)}
        tt.update(t, np.array([0.0, 0, 50]), np.zeros(3), det, rad)
    f = tt.features(np.array([7, 9]))
    assert f.shape == (2, 8, N_FEATURES)
    assert f[0, :, -1].tolist() == [0, 0, 0, 0, 0, 1, 1, 1]     # presence
    assert f[1, -1, 9] == pytest.approx(0.3 / 2.0)              # age of the radio report
    assert f[1, -1, 10] == 1.0 and f[0, -1, 10] == 0.0           # source flags
    assert f[0, -1, 6] == pytest.approx(10.0 / 100.0)           # distance


class QueueTracks:
    """The track table as per-neighbour queues (the layout before the ring buffer): the
    reference that the ring buffer must reproduce exactly."""

    def __init__(self, window=8, max_age=2.0):
        self.window, self.max_age, self.tracks, self.own = window, max_age, {}, deque(maxlen=window)

    def update(self, t, own_p, own_v, sensed, radio):
        self.own.append(np.array([t, *own_p, *own_v]))
        latest = dict(radio)
        latest.update(sensed)
        for j, s in latest.items():
            self.tracks.setdefault(j, deque(maxlen=self.window)).append(
                np.array([s.t, *s.pos, *s.vel, s.source], dtype=float))
        for j in [j for j in self.tracks if j not in latest]:
            q = self.tracks[j]
            if t - q[-1][0] > self.max_age:
                del self.tracks[j]
            else:
                q.append(q[-1])

    def current(self, t):
        ids = np.array(list(self.tracks), dtype=np.int64)
        last = np.array([self.tracks[j][-1] for j in ids.tolist()]).reshape(-1, 8)
        return ids, last[:, 1:4] + last[:, 4:7] * (t - last[:, 0:1]), last[:, 4:7], last[:, 7]

    def features(self, ids):
        T, o = self.window, np.asarray(self.own)
        own = np.zeros((T, 7))
        own[T - len(o):] = o
        rows, present = np.zeros((len(ids), T, 8)), np.zeros((len(ids), T), dtype=bool)
        for r, j in enumerate(ids.tolist()):
            if j in self.tracks:
                L = min(len(self.tracks[j]), len(o))
                rows[r, T - L:] = np.asarray(self.tracks[j])[-L:]
                present[r, T - L:] = True
        age = own[None, :, 0] - rows[:, :, 0]
        p = rows[:, :, 1:4] + rows[:, :, 4:7] * age[..., None]
        out = pair_features(own[None, :, 1:4], own[None, :, 4:7], p, rows[:, :, 4:7], age, rows[:, :, 7])
        out[~present] = 0.0
        return out


def test_the_ring_buffer_track_table_reproduces_per_neighbour_queues_exactly():
    """Neighbours appear, fall silent, expire after max_age and come back, heard by the
    sensor or the radio (whose reports are late); the windows asked for include unknown
    ids. Every tick, what the decision reads is bit-identical."""
    rng = np.random.default_rng(3)
    ring, ref = TrackTable(window=8, max_age=0.5), QueueTracks(window=8, max_age=0.5)
    assert not ring.features(np.array([4])).any()                                            # before any tick
    ring.update(0.0, np.zeros(3), np.zeros(3), {}, {})
    ref.update(0.0, np.zeros(3), np.zeros(3), {}, {})
    np.testing.assert_array_equal(ring.features(np.array([4])), ref.features(np.array([4])))   # no track yet
    for k in range(300):
        t = k * 0.1
        own_p, own_v = rng.normal(size=3) * 50, rng.normal(size=3)
        sensed = {int(j): Sample(t, rng.normal(size=3) * 50, rng.normal(size=3), 0)
                  for j in rng.choice(60, size=rng.integers(0, 12), replace=False)}
        radio = {int(j): Sample(t - rng.uniform(0, 0.4), rng.normal(size=3) * 50, rng.normal(size=3), 1)
                 for j in rng.choice(60, size=rng.integers(0, 25), replace=False)}
        ring.update(t, own_p, own_v, sensed, radio)
        ref.update(t, own_p, own_v, sensed, radio)
        got, want = ring.current(t), ref.current(t)
        assert len(ring) == len(want[0])
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
        ask = np.concatenate([rng.permutation(got[0])[:16], [999]])
        np.testing.assert_array_equal(ring.features(ask), ref.features(ask))


def test_perception_keeps_detections_over_reports_and_flags_a_report_far_from_the_sensor():
    """One observation: UAV 5 sensed and reported 30 m away from where it is sensed (a
    lie), UAV 6 sensed and reported where it is, UAV 7 only reported (twice, late), UAV 3
    only sensed, and the UAV itself in both. The table holds the detections of 5, 6 and 3,
    7's last report, not the UAV; the federated client suspects 5 alone."""
    from agents.agent import Agent, AgentConfig
    from hfgat.wire import Observation, RadioReport

    a = Agent(AgentConfig(run="t", uav=0, connect=(), seed=0, n_uavs=8, fl=True))
    sensed = (0, 0.0, 0.0, 50.0, 0.0, 0.0, 0.0, 5, 10.0, 0.0, 50.0, 1.0, 0.0, 0.0, 6, 0.0, 20.0, 50.0, 0.0, 1.0, 0.0,
              3, -9.0, 0.0, 50.0, 0.0, 0.0, 0.0)
    radio = (RadioReport(5, 0.9, (40.0, 0.0, 50.0), (1.0, 0.0, 0.0)), RadioReport(6, 1.0, (0.0, 20.0, 50.0), (0.0, 1.0, 0.0)),
             RadioReport(7, 0.7, (9.0, 9.0, 50.0), (0.0, 0.0, 0.0)), RadioReport(0, 1.0, (0.0, 0.0, 50.0), (0.0, 0.0, 0.0)),
             RadioReport(7, 0.8, (0.0, -30.0, 50.0), (2.0, 0.0, 0.0)))
    a.perceive(Observation("world", 10, 1.0, 0, (0.0, 0.0, 50.0), (0.0, 0.0, 0.0), (100.0, 0.0, 50.0), sensed, radio))
    ids, pos, vel, src = a.tracks.current(1.0)
    assert ids.tolist() == [5, 6, 7, 3]                 # the reports' order, then detections of the unreported
    # a sender's last report counts (7); a detection wins over a report (5, 6)
    np.testing.assert_allclose(pos, [[10.0, 0.0, 50.0], [0.0, 20.0, 50.0], [0.4, -30.0, 50.0], [-9.0, 0.0, 50.0]])
    assert src.tolist() == [0.0, 0.0, 1.0, 0.0]
    assert a.fed.suspects == {5}


def test_balanced_accuracy_averages_the_recalls_of_the_classes_present():
    y, s = np.array([0, 0, 1, 1]), np.array([0.9, 0.1, 0.95, 0.2])
    assert precision_recall(y, s, 0.8)["balanced_accuracy"] == pytest.approx(0.5)
    # no positive label: the negatives' recall alone (4 of 5 scores at or below 0.8)
    assert precision_recall(np.zeros(5), np.linspace(0, 1, 5), 0.8)["balanced_accuracy"] == pytest.approx(0.8)
    assert precision_recall(np.ones(5), np.linspace(0, 1, 5), 0.8)["balanced_accuracy"] == pytest.approx(0.2)
    assert precision_recall(np.zeros(0), np.zeros(0), 0.8)["balanced_accuracy"] is None


def test_average_ranks_match_scipys_rankdata_with_ties():
    from scipy.stats import rankdata

    from hfgat.metrics import average_ranks

    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 300):
        x = rng.integers(0, 5, size=n).astype(float)
        np.testing.assert_allclose(average_ranks(x), rankdata(x))
    x = rng.random(500)
    np.testing.assert_allclose(average_ranks(x), rankdata(x))


@pytest.mark.parametrize("which", ["random", "shipped"])
def test_the_numpy_layers_match_torch_within_1e_4(which):
    """The decision's numpy T-GAT (``FastBlock``) against torch's, on random inputs of every
    neighbour count the decision sees, for a random model and the shipped checkpoint."""
    from agents.tgat import FastBlock

    torch.manual_seed(3)
    model = HFGATModel.load(DEFAULT_CHECKPOINT)[0] if which == "shipped" else HFGATModel(TGATConfig(), TGATConfig())
    rng = np.random.default_rng(4)
    for block in (model.local, model.regional):
        fast = FastBlock(block)
        for n in list(range(0, 17)) * 3:
            feats = (rng.normal(size=(n, 8, N_FEATURES)) * rng.choice([0.1, 1.0, 3.0])).astype(np.float32)
            own = rng.normal(size=N_OWN).astype(np.float32)
            with torch.inference_mode():
                want = block.embed(torch.from_numpy(feats)[None], torch.from_numpy(own)[None],
                                   torch.ones(1, n, dtype=torch.bool))
                logit = block.risk_logits(*want[:2], want[3])[0].numpy()
            got = fast.embed(feats, own)
            for g, w in zip(got, want):
                assert g.dtype == np.float32 and g.shape == w[0].shape
                np.testing.assert_allclose(g, w[0].numpy(), atol=1e-4, rtol=1e-4)
            if n:
                np.testing.assert_allclose(fast.risk_logits(got[0], got[1], got[3]), logit, atol=1e-4, rtol=1e-4)


def test_the_numpy_layers_follow_a_federated_update_made_in_place():
    from agents.tgat import FastBlock

    model = HFGATModel.load(DEFAULT_CHECKPOINT)[0]
    fast = FastBlock(model.local)
    feats, own = np.ones((3, 8, N_FEATURES), np.float32) * 0.1, np.ones(N_OWN, np.float32) * 0.2
    before = fast.risk_logits(*fast.embed(feats, own)[:2], fast.embed(feats, own)[3])
    with torch.no_grad():
        model.local.head[-1].bias.add_(1.5)              # as FederatedClient.set_params does
    after = fast.risk_logits(*fast.embed(feats, own)[:2], fast.embed(feats, own)[3])
    np.testing.assert_allclose(after - before, 1.5, atol=1e-5)


def test_layer_2_reuses_the_local_windows_and_reads_what_it_would_compute_afresh():
    """Layer 2's windows are taken from layer 1's when every regional neighbour is local:
    its context and conflicts are bit-identical to those from windows built anew, also
    when some regional neighbour lies beyond the local radius (windows built for it)."""
    model = HFGATModel.load(DEFAULT_CHECKPOINT)[0]
    pol = HierarchicalPolicy(model, 1000, ControllerParams(planar=True), np.zeros((0, 6)))
    rng = np.random.default_rng(8)
    for n, spread in ((14, 25.0), (24, 150.0)):
        tracks, vel = TrackTable(), np.array([5.0, 0.0, 0.0])
        p0, v = rng.normal(0, spread, (n, 3)), vel + rng.normal(0, 0.3, (n, 3))     # a flock: no risk
        p0[:, 2] = v[:, 2] = 0.0
        for k in range(8):
            t = 0.1 * k
            tracks.update(t, vel * t, vel, {j: Sample(t, p0[j] + v[j] * t, v[j], 0) for j in range(n)}, {})
        x = pol.learned_inputs(0.7, vel * 0.7, vel, np.array([100.0, 0.0, 0.0]), tracks)
        assert not x["reflexive"] and len(x["regional"]) == pol.k == 10
        beyond = ~np.isin(x["regional"], x["local"])
        assert beyond.any() == (spread > 100)
        _, _, ctx, conflict, _ = pol._embed(model.regional, tracks, x["ids"][x["regional"]], x["own"])
        np.testing.assert_array_equal(x["ctx"], ctx)
        np.testing.assert_array_equal(x["conflict"], conflict)


def test_a_decision_with_the_numpy_layers_flies_the_command_torchs_would():
    """The policy's decisions with both implementations, on crowded random neighbourhoods:
    the same command, and risks within 1e-5."""
    model = HFGATModel.load(DEFAULT_CHECKPOINT)[0]
    ctrl = ControllerParams(planar=True)
    fast = HierarchicalPolicy(model, 30, ctrl, np.zeros((0, 6)))
    ref = HierarchicalPolicy(model, 30, ctrl, np.zeros((0, 6)), fast_blocks=False)
    assert fast.blocks and not ref.blocks
    rng = np.random.default_rng(5)
    reflexive = 0
    for _ in range(40):
        n = int(rng.integers(1, 20))
        tracks, vel = TrackTable(), np.array([5.0, 0.0, 0.0])
        p0, v = rng.normal(0, 12, (n, 3)), rng.normal(0, 4, (n, 3))
        p0[:, 2] = v[:, 2] = 0.0
        for k in range(8):
            t = 0.1 * k
            tracks.update(t, vel * t, vel, {j: Sample(t, p0[j] + v[j] * t, v[j], 0) for j in range(n)}, {})
        a, b = (pol.decide(0.7, vel * 0.7, vel, np.array([100.0, 0.0, 0.0]), tracks) for pol in (fast, ref))
        np.testing.assert_array_equal(a.vcmd, b.vcmd)
        np.testing.assert_allclose(a.local_risk, b.local_risk, atol=1e-5)
        assert a.reflexive == b.reflexive
        reflexive += a.reflexive
    assert 0 < reflexive < 40                  # both branches of Algorithm 2 were taken


def test_bench_decision_flies_one_mission_both_ways_and_writes_its_figures(tmp_path):
    from hfgat.bench.decision import decision

    doc = decision(str(tmp_path), cells=(("swap", 6),), seed=3)
    row = doc["rows"][0]
    assert row["identical_trajectories"] and row["max_position_difference_m"] == 0.0
    assert row["numpy"]["cpu_ms_per_decision"]["n"] == row["torch"]["cpu_ms_per_decision"]["n"] > 0
    assert row["numpy"]["collision_rate"] == row["torch"]["collision_rate"]
    assert (tmp_path / "decision.json").is_file() and (tmp_path / "decision.png").stat().st_size > 1000


def test_bench_fear_sweep_flies_the_shifted_model_and_the_probe_sees_the_shift(tmp_path):
    """A raised bias must reach the flying agents (the probe's reading alone would not show
    a hook that missed them): a large shift makes every UAV fear everything, and fewer
    arrive than unshifted."""
    from hfgat.bench.fear import fear_sweep

    doc = fear_sweep(str(tmp_path), shifts=(0.0, 6.0), seeds=(3,), cells=(("swap", 6),))
    base, far = doc["rows"]
    assert far["probe"]["abeam"]["danger_straight"] > 10 * base["probe"]["abeam"]["danger_straight"]
    assert base["success_rate"] == 1.0 and far["success_rate"] < base["success_rate"]
    assert (tmp_path / "fear-sweep.json").is_file() and (tmp_path / "fear-sweep.png").stat().st_size > 1000
