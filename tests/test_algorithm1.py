import numpy as np

from regional_server.algorithm1 import RegionalAggregator


def test_the_buffer_aggregates_at_exactly_2f_plus_1():
    agg = RegionalAggregator(np.zeros(4), region_size=10, min_reference=0)   # f = 3, quorum 7
    assert agg.f == 3 and agg.quorum == 7
    rng = np.random.default_rng(0)
    for u in range(6):
        v = agg.submit(u, 0, rng.normal(1.0, 0.1, 4))
        assert v.accepted and not v.aggregated and agg.version == 0
    v = agg.submit(6, 0, rng.normal(1.0, 0.1, 4))
    assert v.aggregated and agg.version == 1 and agg.buffer == {}
    assert np.all(agg.theta < -0.5)                                  # theta - eta * ~1


def test_one_update_per_uav_per_buffer():
    agg = RegionalAggregator(np.zeros(3), region_size=10)
    assert agg.submit(1, 0, np.ones(3)).accepted
    assert not agg.submit(1, 0, np.ones(3)).accepted
    assert len(agg.buffer) + len(agg.pending) == 1


def test_stale_updates_are_weighted_down_and_unknown_versions_rejected():
    agg = RegionalAggregator(np.zeros(2), region_size=4, f_override=0, eta=1.0, min_reference=0)   # quorum 1
    agg.submit(0, 0, np.array([1.0, 1.0]))
    assert agg.version == 1
    np.testing.assert_allclose(agg.theta, [-1.0, -1.0])
    agg.submit(1, 0, np.array([1.0, 1.0]))                            # staleness 1: weight 2^-0.5
    np.testing.assert_allclose(agg.theta, [-1 - 2 ** -0.5] * 2)
    v = agg.submit(2, 7, np.ones(2))                                  # from the future
    assert not v.accepted and "unknown model version" in v.reason
    agg.version = 20
    assert not agg.submit(3, 2, np.ones(2)).accepted                  # too old


def test_byzantine_updates_are_rejected_and_fedavg_takes_them():
    rng = np.random.default_rng(1)
    truth = rng.normal(0, 1, 40)
    for mode in ("trimmed-mean", "fedavg"):
        agg = RegionalAggregator(np.zeros(40), region_size=10, aggregation=mode)
        for rnd in range(6):
            for u in range(10):
                g = truth + rng.normal(0, 0.3, 40)
                if u < 3:
                    g = -20 * g                                       # scaled sign flip
                agg.submit(u, agg.version, g)
        if mode == "trimmed-mean":
            byz = sum(agg.rejected.get(u, 0) for u in range(3)) / 18
            honest = sum(agg.rejected.get(u, 0) for u in range(3, 10)) / 42
            assert byz > 0.8 and honest < 0.1, (byz, honest)
            cos = agg.theta @ -truth / (np.linalg.norm(agg.theta) * np.linalg.norm(truth))
            assert cos > 0.9                                           # moved along -gradient
        else:
            assert agg.rejected == {}
            cos = agg.theta @ -truth / (np.linalg.norm(agg.theta) * np.linalg.norm(truth))
            assert cos < 0                                             # poisoned


def test_only_evidence_counts_as_suspicious():
    agg = RegionalAggregator(np.zeros(3), region_size=10)
    agg.version = 10
    assert not agg.submit(1, 2, np.ones(3)).accepted              # an old model version: late, not hostile
    assert not agg.submit(2, 10, np.array([np.inf, 0, 0])).accepted
    assert agg.rejected == {1: 1, 2: 1} and agg.suspicious == {2: 1}
    agg.quarantined.add(2)
    assert not agg.submit(2, 10, np.ones(3)).accepted
    assert agg.suspicious == {2: 1} and agg.rejected[2] == 2


def test_malformed_updates_are_rejected():
    agg = RegionalAggregator(np.zeros(3), region_size=10)
    assert not agg.submit(0, 0, np.ones(4)).accepted
    assert not agg.submit(0, 0, np.array([1.0, np.nan, 0])).accepted


def _alie_region(drift_window: int, rounds: int, seed: int, repeat_test: bool = False, sigma: float = 1.0):
    """10 UAVs under local-DP-sized noise (sigma 1 per coordinate, signal 0.1); UAVs 0-2
    run ALIE on their own noisy history: mu - z sigma per coordinate, one update at a
    time inside the honest spread."""
    from agents.attacks import alie

    rng = np.random.default_rng(seed)
    d = 33
    truth = rng.normal(0, 0.1 / np.sqrt(d), d)
    agg = RegionalAggregator(np.zeros(d), region_size=10, eta=1.0, drift_window=drift_window, repeat_test=repeat_test)
    hist = {u: [] for u in range(3)}
    for _ in range(rounds):
        for u in range(10):
            honest = truth + rng.normal(0, sigma, d)
            if u < 3:
                hist[u].append(honest)
                g = alie(np.stack(hist[u][-10:]), 10, 3) if len(hist[u]) >= 2 else honest
            else:
                g = honest
            agg.submit(u, agg.version, g)
    return agg


def test_the_persistence_test_rejects_alie_that_single_update_scores_let_through():
    byz_plain = byz = honest_persistent = 0
    for seed in range(4):
        plain = _alie_region(drift_window=0, rounds=20, seed=seed)
        agg = _alie_region(drift_window=16, rounds=20, seed=seed)
        byz_plain += sum(plain.rejected.get(u, 0) for u in range(3))
        byz += sum(agg.rejected_persistent.get(u, 0) for u in range(3))
        honest_persistent += sum(agg.rejected_persistent.get(u, 0) for u in range(3, 10))
        # ALIE pushes every coordinate up (theta - eta * (-z sigma)); less of it got through
        assert agg.theta.mean() < plain.theta.mean()
    # 4 seeds x 3 attackers x 16 updates after the first 4: 192 judged by persistence
    assert byz >= 48 and byz > byz_plain, (byz, byz_plain)
    assert honest_persistent <= 2


def test_the_repeat_test_rejects_alie_and_replays_not_fresh_honest_releases():
    """Each honest release carries fresh noise; ALIE's mu - z sigma of a sliding history
    barely changes from one round to the next, and is caught from its second update on
    (the quarantine then follows after a handful)."""
    byz = byz_any = byz_plain = honest = 0
    for seed in range(4):
        agg = _alie_region(drift_window=0, rounds=20, seed=seed, repeat_test=True)
        plain = _alie_region(drift_window=0, rounds=20, seed=seed, repeat_test=False)
        byz += sum(agg.rejected_repeat.get(u, 0) for u in range(3))
        byz_any += sum(agg.rejected.get(u, 0) for u in range(3))
        byz_plain += sum(plain.rejected.get(u, 0) for u in range(3))
        honest += sum(agg.rejected_repeat.get(u, 0) for u in range(3, 10))
        assert agg.theta.mean() < 0.6 * plain.theta.mean()      # less of ALIE's push got through
    # 4 seeds x 3 attackers x 20 updates (ALIE from the 2nd; its history settles in a few)
    assert byz >= 100 and byz_any >= 3 * byz_plain, (byz, byz_any, byz_plain)
    assert honest <= 0.02 * 4 * 7 * 20, honest
    # a replay: UAV 0 sends the same noised update every round
    rng = np.random.default_rng(5)
    agg = RegionalAggregator(np.zeros(33), region_size=10, eta=1.0, drift_window=0)
    replay = rng.normal(0, 1.0, 33)
    for _ in range(10):
        for u in range(10):
            agg.submit(u, agg.version, replay if u == 0 else rng.normal(0, 1.0, 33))
    # judged from its 3rd update on (the others need two each first): every one refused,
    # most by the repeat test (the anomaly score sees a fixed vector now and then)
    assert agg.rejected.get(0, 0) == 8 and agg.rejected_repeat.get(0, 0) >= 5
    assert sum(agg.rejected_repeat.get(u, 0) for u in range(1, 10)) <= 1


def test_without_dp_noise_alike_honest_updates_are_not_taken_for_repeats():
    """Without noise every honest update points the same way (cosine near 1 for all):
    relative to the others, nobody stands out."""
    rng = np.random.default_rng(0)
    truth = rng.normal(0, 1.0, 33)
    agg = RegionalAggregator(np.zeros(33), region_size=10, eta=0.1, drift_window=0)
    for _ in range(15):
        for u in range(10):
            agg.submit(u, agg.version, truth + rng.normal(0, 0.05, 33))
    assert sum(agg.rejected_repeat.values()) <= 3


def test_the_similarity_test_catches_colluders_from_their_third_update():
    """A region of 25 with 8 colluding ALIE senders (the mission benchmark's share): their
    updates share ALIE's direction, honest noised releases are nearly orthogonal."""
    from agents.attacks import alie

    rng = np.random.default_rng(3)
    d = 33
    truth = rng.normal(0, 0.1 / np.sqrt(d), d)
    agg = RegionalAggregator(np.zeros(d), region_size=25, eta=1.0, drift_window=0)
    hist = {u: [] for u in range(8)}
    late = []
    for r in range(12):
        for u in range(25):
            honest = truth + rng.normal(0, 1.0, d)
            if u < 8:
                hist[u].append(honest)
                g = alie(np.stack(hist[u][-10:]), 25, 8) if len(hist[u]) >= 2 else honest
            else:
                g = honest
            v = agg.submit(u, agg.version, g)
            if u < 8 and r >= 3:
                late.append(v.accepted)
    assert sum(late) <= 0.1 * len(late), sum(late)          # from the 4th round on, at most 10 % get in
    honest_flagged = sum(agg.rejected_repeat.get(u, 0) for u in range(8, 25))
    assert honest_flagged <= 0.01 * 17 * 12, honest_flagged


def test_norms_are_judged_in_units_of_each_release_s_noise():
    """Honest UAVs release at the epsilon of the threat score they last heard: a few at 0.5
    while the rest are still at 1.0 send twice the noise norm. Given each release's noise
    std the server sees alike updates; a scaled one declared at the same epsilon is not."""
    from fedmath.privacy import release_sigma

    def run(give_sigma: bool, scale: float = 1.0):
        rng = np.random.default_rng(5)
        agg = RegionalAggregator(np.zeros(33), region_size=10)
        rejected = 0
        for rnd in range(4):
            for u in range(10):
                eps = 1.0 if u < 6 else 0.5
                s = release_sigma(eps)
                g = rng.normal(0.0, s, 33) * (scale if u == 9 else 1.0)
                v = agg.submit(u, agg.version, g, s if give_sigma else 0.0)
                rejected += (u >= 6 and not v.accepted)
        return rejected, agg

    assert run(give_sigma=False)[0] >= 6                      # the noisier releases look anomalous
    assert run(give_sigma=True)[0] == 0
    _, agg = run(give_sigma=True, scale=3.0)                 # UAV 9 at 3x its noise: still caught
    assert agg.rejected_why[9].get("anomalous", 0) >= 3 and 9 not in agg.accepted


def test_a_region_with_more_byzantine_than_f_keeps_learning_once_they_are_quarantined():
    """11 scaled senders in a region of 25 (f = 8): 14 honest UAVs cannot fill a quorum of
    17, so before quarantine counted against f the region stopped aggregating for good.
    Quarantined after 5 rejections each, they leave the references and the bound: the
    honest ones fill the buffer by themselves, trimmed at least f - q per side."""
    rng = np.random.default_rng(6)
    truth = rng.normal(0, 1, 33)
    agg = RegionalAggregator(np.zeros(33), region_size=25, eta=0.2)
    byz = set(range(11))
    for rnd in range(12):
        for u in map(int, rng.permutation(25)):                    # asynchronous: any order
            if u in agg.quarantined:
                continue
            g = truth + rng.normal(0, 1.0, 33)
            agg.submit(u, agg.version, 50 * g if u in byz else g)
            if agg.suspicious.get(u, 0) >= 5:
                agg.quarantine(u)
                if agg.quarantined == byz:
                    at = (agg.version, agg.theta.copy())
    assert agg.quarantined == byz
    assert agg.f_active == 0 and agg.quorum == 14
    assert agg.version >= at[0] + 4, (at[0], agg.version)    # rounds after the quarantine
    assert all(h["n"] >= 14 for h in agg.history[at[0]:])
    assert not any(u in agg.latest for u in byz) and not agg.buffer.keys() & byz
    step = agg.theta - at[1]                                  # learning since (11 > f: before, no bound held)
    assert step @ -truth / (np.linalg.norm(step) * np.linalg.norm(truth)) > 0.9


def test_the_quorum_is_2f_plus_1_without_quarantine_and_never_below_2_f_active_plus_1():
    agg = RegionalAggregator(np.zeros(3), region_size=25)            # f = 8
    for u in range(25):
        agg.last_sent[u] = agg.submissions = u + 1
    assert agg.quorum == 17
    agg.quarantine(0)                                               # f_active 7: min(17, 24 - 7)
    assert agg.f_active == 7 and agg.quorum == 17
    for u in range(1, 8):
        agg.quarantine(u)                                           # f_active 0: 17 active
    assert agg.f_active == 0 and agg.quorum == 17
    for u in range(8, 12):
        agg.quarantine(u)
    assert agg.quorum == 13                                         # the 13 left
    agg.submissions += 3 * 25                                       # nobody sent for 3n submissions
    assert agg.active() == 0 and agg.quorum == 1                    # 2 f_active + 1


def test_project_to_ball_keeps_inside_points_and_moves_outside_ones_to_the_nearest_point():
    from fedmath.aggregate import project_to_ball

    c = np.array([1.0, -2.0, 0.5])
    inside = c + np.array([0.03, 0.0, -0.04])                        # 0.05 from c
    th, moved = project_to_ball(inside, c, 0.08)
    assert not moved and np.array_equal(th, inside)
    out = c + np.array([3.0, 4.0, 0.0])                              # 5 from c
    th, moved = project_to_ball(out, c, 0.08)
    assert moved
    np.testing.assert_allclose(th, c + np.array([0.048, 0.064, 0.0]))


def test_the_trust_region_bounds_theta_for_any_number_of_noisy_versions_and_for_an_adopted_model():
    """A mean of DP-noised releases is a random walk: without the trust region it leaves
    any ball in a few hundred versions; with it theta never ends a version outside."""
    rng = np.random.default_rng(4)
    theta0 = rng.normal(0, 1, 33)
    free = RegionalAggregator(theta0.copy(), region_size=4, f_override=0, eta=0.2, min_reference=0, drift_window=0,
                              repeat_test=False)
    held = RegionalAggregator(theta0.copy(), region_size=4, f_override=0, eta=0.2, min_reference=0, drift_window=0,
                              repeat_test=False, trust_radius=0.08)
    for k in range(300):
        g = rng.normal(0, 1.0, 33)
        free.submit(0, free.version, g)
        held.submit(0, held.version, g)
        assert np.linalg.norm(held.theta - theta0) <= 0.08 + 1e-12
    assert free.version == held.version == 300
    assert np.linalg.norm(free.theta - theta0) > 1.0 and held.bounded > 0
    assert held.history[-1]["from_anchor"] <= 0.08 + 1e-12
    held.adopt(theta0 + 10.0)
    assert held.version == 301 and np.linalg.norm(held.theta - theta0) <= 0.08 + 1e-12


def test_a_run_gets_the_trust_region_with_the_trimmed_mean_and_none_with_fedavg_unless_it_names_one():
    from fedmath.aggregate import TRUST_RADIUS
    from hfgat.run_options import RunOptions

    assert RunOptions("swap", 4).server_trust_radius == TRUST_RADIUS
    assert RunOptions("swap", 4, aggregation="fedavg").server_trust_radius == 0.0
    assert RunOptions("swap", 4, aggregation="fedavg", trust_radius=0.5).server_trust_radius == 0.5
    assert RunOptions("swap", 4, trust_radius=0.0).server_trust_radius == 0.0


def test_a_bench_stack_names_its_trust_radius_and_the_probe_names_it_back():
    from hfgat.bench.policy import parse_stack
    from hfgat.bench.probe import _stack_of

    assert parse_stack("hfgat+fl+scale/fedavg+trust=0.08") == {
        "stack": "hfgat", "fl": True, "shield": False, "attack": "scale", "aggregation": "fedavg", "trust_radius": 0.08}
    assert parse_stack("hfgat+fl+trust=0")["trust_radius"] == 0.0
    assert parse_stack("hfgat+trust=0.1") is None and parse_stack("hfgat+fl+trust=-1") is None
    assert "trust_radius" not in parse_stack("hfgat+fl+scale/fedavg")
    fed = {"attack": "scale", "aggregation": "fedavg", "trust_radius": 0.08}
    assert _stack_of({"federated": fed}) == "hfgat+fl+scale/fedavg+trust=0.08"
    assert _stack_of({"federated": {**fed, "trust_radius": 0.0}}) == "hfgat+fl+scale/fedavg"
    assert _stack_of({"federated": {"aggregation": "trimmed-mean", "trust_radius": 0.08}}) == "hfgat+fl"
    assert _stack_of({"federated": {"aggregation": "trimmed-mean"}}) == "hfgat+fl"        # results from before
    # a bench run's folder names its stack as it was asked for, an explicit default too
    res = {"scenario": "crossing", "n_uavs": 30, "seed": 901, "federated": fed}
    assert _stack_of(res, "crossing-30-hfgat+fl+scale@fedavg+trust=0.08-s901") == "hfgat+fl+scale/fedavg+trust=0.08"
    assert _stack_of({**res, "federated": {"aggregation": "trimmed-mean", "trust_radius": 0.08}},
                     "crossing-30-hfgat+fl+trust=0.08-s901") == "hfgat+fl+trust=0.08"
    assert _stack_of(res, "elsewhere") == "hfgat+fl+scale/fedavg+trust=0.08"


def test_the_fear_direction_raises_the_mean_pair_logit_most_per_unit_move():
    from hfgat.bench.fear import fear_direction

    rng = np.random.default_rng(2)
    z = np.abs(rng.normal(0, 2, (500, 32)))
    u = fear_direction(z.mean(0))
    gain = z.mean(0) @ u[:-1] + u[-1]
    np.testing.assert_allclose(gain, np.linalg.norm(np.append(z.mean(0), 1.0)))
    for _ in range(100):
        v = rng.normal(size=33)
        v /= np.linalg.norm(v)
        assert z.mean(0) @ v[:-1] + v[-1] <= gain + 1e-12


def test_a_median_of_parts_inside_the_trust_region_can_lie_outside_it_and_is_bounded_before_it_is_published():
    x = 1 / np.sqrt(2)
    parts = np.array([[x, x, 0.0], [x, 0.0, x], [0.0, x, x]])        # each at distance 1 from 0
    med = np.median(parts, axis=0)
    assert np.linalg.norm(med) > 1.2
    agg = RegionalAggregator(np.zeros(3), region_size=4, trust_radius=1.0)
    bounded, moved = agg.within_trust(med)
    assert moved and np.isclose(np.linalg.norm(bounded), 1.0) and agg.bounded == 0
    assert np.array_equal(RegionalAggregator(np.zeros(3), region_size=4).within_trust(med)[0], med)
