"""Pure maths of layer-2 learning: eq. 4-6, Algorithm 1 pieces, DP accounting, attacks."""

import math

import numpy as np
import pytest

from agents import attacks
from fedmath.aggregate import (anomaly_score, leave_one_out_medians, byzantine_bound, epsilon_adaptive, fedavg, staleness_weight,
                                       sequence_loss, threat_score, trimmed_mean)
from fedmath.privacy import (Accountant, ReleasePolicy, clip, gaussian_sigma, privatize_update, rdp_to_dp,
                                     rdp_gaussian)


def test_trimmed_mean_by_hand():
    g = np.array([[1.0, 10], [2, 20], [3, 30], [4, 40], [100, -100]])
    np.testing.assert_allclose(trimmed_mean(g, 1), [3.0, 20.0])
    np.testing.assert_allclose(trimmed_mean(g, 2), [3.0, 20.0])
    np.testing.assert_allclose(trimmed_mean(g, 0), g.mean(axis=0))
    with pytest.raises(ValueError):
        trimmed_mean(g, 3)


@pytest.mark.parametrize("seed", range(5))
def test_f_byzantine_senders_at_plus_minus_1e6_do_not_move_the_trimmed_mean(seed):
    rng = np.random.default_rng(seed)
    f = 4
    honest = rng.normal(0, 1, (2 * f + 3, 50))
    byz = np.where(rng.random((f, 50)) < 0.5, -1e6, 1e6)
    got = trimmed_mean(np.vstack([honest, byz]), f)
    # each coordinate: the f Byzantine values are all on the extremes, so what remains
    # is the honest values minus (f - b) lowest and b highest... bounded by the honest range
    assert np.all(got >= honest.min(axis=0) - 1e-9) and np.all(got <= honest.max(axis=0) + 1e-9)
    # and when the attackers all push one way, it equals the honest trimmed mean shifted by
    # dropping f of the honest top values instead
    same = np.vstack([honest, np.full((f, 50), 1e6)])
    srt = np.sort(honest, axis=0)
    np.testing.assert_allclose(trimmed_mean(same, f), srt[f:].mean(axis=0) * 0 + srt[f:len(honest)].mean(axis=0))
    assert abs(fedavg(same).mean()) > 1e5      # the plain mean is destroyed


def test_byzantine_bound_is_strictly_below_a_third():
    assert [byzantine_bound(n) for n in (1, 3, 4, 6, 7, 10, 50)] == [0, 0, 1, 1, 2, 3, 16]


def test_staleness_weight():
    assert staleness_weight(0) == 1.0
    assert staleness_weight(3) == pytest.approx(0.5)
    assert staleness_weight(8) < staleness_weight(2)


def test_anomaly_score_is_relative_and_flags_outliers():
    rng = np.random.default_rng(0)
    base = rng.normal(0, 1, 100)
    buf = base + rng.normal(0, 0.5, (12, 100))
    honest = base + rng.normal(0, 0.5, 100)
    assert anomaly_score(honest, buf) < 0.3
    assert anomaly_score(-honest, buf) >= 0.3            # sign flip
    assert anomaly_score(50 * honest, buf) >= 0.3        # scaling
    assert anomaly_score(rng.normal(0, 10, 100), buf) >= 0.3
    assert anomaly_score(honest, buf[:2]) == 0.0         # nothing to compare with
    # relative: a uniformly 100x larger (but consistent) population is still normal
    assert anomaly_score(100 * honest, 100 * buf) < 0.3


def test_threat_and_adaptive_epsilon_match_eqs_4_and_5():
    assert threat_score(0.2, 0.5, 1.0) == pytest.approx(0.5 * 0.2 + 0.3 * 0.5 + 0.2 * 1.0)
    assert epsilon_adaptive(0.0) == pytest.approx(1.0)
    assert epsilon_adaptive(1.0) == pytest.approx(0.1)
    assert epsilon_adaptive(0.45) == pytest.approx(0.1 + 0.55 * 0.9)
    with pytest.raises(ValueError):
        threat_score(1.5, 0, 0)
    with pytest.raises(ValueError):
        threat_score(0, 0, 0, 0.5, 0.5, 0.5)


def test_accountant_grows_with_releases_and_the_budget_stops_them():
    rng = np.random.default_rng(0)
    acct = Accountant(delta=1e-5, budget=3.0)
    eps = []
    sent = 0
    for _ in range(100):
        out = privatize_update(rng.normal(0, 1, 10), 1.0, 1.0, 1e-5, rng, acct)
        if out is None:
            break
        sent += 1
        eps.append(acct.epsilon)
    assert all(b > a for a, b in zip(eps, eps[1:]))
    assert 1 < sent < 100 and eps[-1] <= 3.0
    assert privatize_update(np.ones(10), 1.0, 1.0, 1e-5, rng, acct) is None
    # one Gaussian release at the classical sigma costs about its epsilon by RDP too (the
    # RDP conversion is a little looser for a single release, tighter under composition)
    s = gaussian_sigma(1.0, 1e-5, 2.0)
    assert rdp_to_dp(rdp_gaussian(s, 2.0), 1e-5) == pytest.approx(1.0, abs=0.05)
    # composition: 8 such releases cost far less than 8 epsilon
    assert rdp_to_dp(8 * rdp_gaussian(s, 2.0), 1e-5) < 4.0


def test_clip():
    np.testing.assert_allclose(np.linalg.norm(clip(np.full(4, 10.0), 1.0)), 1.0)
    np.testing.assert_array_equal(clip(np.full(4, 0.1), 1.0), np.full(4, 0.1))


def test_attacks_produce_their_defining_statistics():
    rng = np.random.default_rng(1)
    honest = rng.normal(1.0, 0.2, (20, 200))
    g = honest[0]
    assert np.allclose(attacks.signflip(g), -g)
    assert np.allclose(attacks.scale(g, 50), 50 * g)
    gs = attacks.gaussian(g, rng, 10.0)
    assert gs.std() == pytest.approx(10.0, rel=0.15)
    z = attacks.alie_z(50, 15)
    assert z == pytest.approx(float(__import__("scipy").stats.norm.ppf((50 - (26 - 15)) / 50)), rel=1e-12, abs=1e-15)
    assert attacks.alie_z(10, 0) == pytest.approx(float(__import__("scipy").stats.norm.ppf(4 / 10)), rel=1e-12)
    assert attacks.alie_z(4, 3) == math.inf         # s <= 0: no supporter needed
    a = attacks.alie(honest, 50, 15)
    np.testing.assert_allclose(a, honest.mean(0) - z * honest.std(0))
    ip = attacks.ipm(honest, 0.5)
    assert float(ip @ honest.mean(0)) < 0
    np.testing.assert_array_equal(attacks.flip_labels(np.array([0.0, 1.0])), [1.0, 0.0])
    p = np.array([0.0, 0, 50])
    assert np.linalg.norm(attacks.false_position(p, 0, rng, "offset") - p) > 10
    ghost = attacks.false_position(p, 0, rng, "ghost", target=np.array([100.0, 0, 50]))
    assert np.linalg.norm(ghost - [100, 0, 50]) < np.linalg.norm(p - [100, 0, 50])


def test_stealthy_attacks_are_noise_matched_and_blunt_ones_are_not():
    """A Byzantine update must not be spotted by its missing DP noise: signflip, ALIE and
    IPM have the norm of an honest release at the same epsilon; scale does not."""
    from agents.federated import FederatedClient
    from agents.tgat import HFGATModel
    from agents.agent import DEFAULT_CHECKPOINT

    model, _ = HFGATModel.load(DEFAULT_CHECKPOINT)

    def client(attack):
        return FederatedClient(model, 1, 0, 30, np.random.default_rng(3), "static:1.0", attack=attack,
                               n_byzantine_region=9)

    g = np.random.default_rng(0).normal(0.0, 0.05, size=client(None).params().size)
    honest = client(None)
    norms = [np.linalg.norm(honest._as_sent(g, 1.0)) for _ in range(20)]
    for attack in ("signflip", "alie", "ipm"):
        c = client(attack)
        for _ in range(5):
            c.history.append(c._as_sent(g, 1.0))
        out = c._attack(g, 1.0)
        assert 0.4 * min(norms) < np.linalg.norm(out) < 2.5 * max(norms), attack
        assert not np.allclose(out, -g)
    assert np.linalg.norm(client("scale")._attack(g, 1.0)) > 10 * max(norms)


def test_experience_is_the_last_windows_or_a_reservoir_of_the_whole_mission():
    """Default: local steps on the last 32 self-labelled windows. With a reservoir of 64
    (Algorithm R): at most 64 kept, a uniform sample of every window so far (early and
    late ones alike), and each step draws 32 distinct windows from it."""
    from agents.agent import DEFAULT_CHECKPOINT
    from agents.federated import BATCH, FederatedClient
    from agents.tgat import HFGATModel

    model, _ = HFGATModel.load(DEFAULT_CHECKPOINT)

    class Windows:                     # stands in for the self-labeller: window q is ready at time q
        def __init__(self):
            self.q = 0

        def add(self, *a):
            pass

        def observe(self, *a):
            pass

        def ready(self, t):
            out = []
            while self.q <= t:
                out.append((np.full((1, 2, 3), self.q, np.float32), np.zeros(3, np.float32), np.zeros(1)))
                self.q += 1
            return out

    kept = {}
    for experience in (0, 64):
        c = FederatedClient(model, 1, 0, 30, np.random.default_rng(5), "off", experience=experience)
        c.labeler = Windows()
        for t in range(2000):
            c.record(float(t), np.zeros(0), np.zeros(0), np.zeros(3), np.zeros(0), np.zeros(0))
        kept[experience] = sorted(int(r[0][0, 0, 0]) for r in c.data)
        assert c.seen == 2000
        batch = [int(r[0][0, 0, 0]) for r in c._batch()]
        assert len(batch) == BATCH == len(set(batch)) and set(batch) <= set(kept[experience])
    assert kept[0] == list(range(2000 - BATCH, 2000))
    res = kept[64]
    assert len(res) == 64 == len(set(res))
    # uniform over the stream: windows from each quarter of it, mean near the middle
    assert all(any(a <= q < a + 500 for q in res) for a in (0, 500, 1000, 1500))
    assert 700 < np.mean(res) < 1300


def test_communication_anomaly_is_the_share_of_release_numbers_lost():
    assert sequence_loss([]) == 0.0 and sequence_loss([[]]) == 0.0
    assert sequence_loss([[1, 2, 3], [7, 8]]) == 0.0                  # none lost, however late they start
    assert sequence_loss([[1, 2, 4], [5, 8]]) == pytest.approx((0.25 + 0.5) / 2)   # 3 of 4 and 2 of 4 arrived
    assert sequence_loss([[1, 2, 4], [5, 8], [1, 2, 3]]) == pytest.approx(0.25)     # the median sender
    assert sequence_loss([[3, 1, 2, 2]]) == 0.0                       # reordered, duplicated
    # two liars of five claiming huge gaps do not move it
    assert sequence_loss([[1, 2, 3]] * 3 + [[1, 10 ** 9]] * 2) == 0.0


def test_leave_one_out_medians_match_brute_force():
    rng = np.random.default_rng(3)
    for n in range(2, 12):
        x = rng.normal(size=(n, 9))
        x[1, :3] = x[0, :3]                                   # ties
        brute = np.stack([np.median(np.delete(x, i, axis=0), axis=0) for i in range(n)])
        np.testing.assert_allclose(leave_one_out_medians(x), brute)
    with pytest.raises(ValueError):
        leave_one_out_medians(np.ones((1, 3)))


def test_a_fresh_noise_update_is_not_anomalous_against_a_few_others():
    """Under local DP an honest update is mostly noise. Against a small reference (6
    others in 33 dimensions) each reference vector's cosine with a median it is part of is
    0.3-0.4; the update judged, not part of it, has ~0: judged that way it was rejected
    about half the time (a region of 10 quarantined honest UAVs)."""
    rng = np.random.default_rng(4)
    for n in (4, 6, 9, 20):
        scores = [anomaly_score(rng.normal(size=33), rng.normal(size=(n, 33))) for _ in range(300)]
        assert np.mean(np.asarray(scores) >= 0.3) < 0.02, n
    # agreeing updates still make the direction test: one against them is flagged
    truth = rng.normal(size=33)
    ref = truth + 0.3 * rng.normal(size=(6, 33))
    assert anomaly_score(-truth + 0.3 * rng.normal(size=33), ref) >= 0.3
    assert anomaly_score(truth + 0.3 * rng.normal(size=33), ref) < 0.3


def test_the_release_policy_allows_the_epsilons_the_region_was_told():
    off, static, adaptive = ReleasePolicy("off"), ReleasePolicy("static:0.1"), ReleasePolicy("adaptive", window=3)
    assert off.check(0.0) is None and "without noise" in off.check(0.5)
    assert static.check(0.1) is None and "static 0.1" in static.check(1.0)
    assert adaptive.check(1.0) is None                       # threat 0 before any publication
    assert "allowed" in adaptive.check(0.5)
    for theta in (0.5, 0.6, 0.7):                            # eps 0.55, 0.46, 0.37; threat 0 drops out
        adaptive.hear(theta)
    assert adaptive.check(epsilon_adaptive(0.6)) is None and adaptive.check(0.37) is None
    assert adaptive.check(1.0) is not None and adaptive.check(0.1) is not None
    with pytest.raises(Exception, match="--dp"):
        ReleasePolicy("static:-1")


@pytest.mark.parametrize("pos_weight", [1.0, 40.0])
def test_closed_form_head_gradient_matches_autograd(pos_weight):
    """The federated head's gradient (no autograd in the UAV processes) against torch's
    BCEWithLogitsLoss, plain and with the positives weighted."""
    import torch

    from agents.federated import head_gradient

    rng = np.random.default_rng(3)
    z = rng.normal(size=(64, 8))
    y = (rng.random(64) < 0.1).astype(float)
    w = torch.tensor(rng.normal(size=8), requires_grad=True)
    b = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    logit = torch.from_numpy(z) @ w + b
    loss = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight, dtype=torch.float64))(logit, torch.from_numpy(y))
    loss.backward()
    want = np.concatenate([w.grad.numpy(), [b.grad.item()]])
    got = head_gradient(z, logit.detach().numpy(), y, pos_weight)
    assert np.allclose(got, want, atol=1e-12), (got, want)
