"""The privacy-utility study's simulation (hfgat bench privacy) on synthetic data: the
real Algorithm 1 aggregator and DP release learn a separable head without noise, and
strong noise keeps it from learning."""

import math

import numpy as np

from hfgat.bench.privacy import score, simulate


def _data(seed, n_uav=20, per=400):
    rng = np.random.default_rng(seed)
    z = rng.normal(size=(n_uav * per, 4))
    y = (z[:, 0] + 0.3 * rng.normal(size=len(z)) > 1.6).astype(float)    # about 6 % positives
    return {"z": z, "y": y, "uav": np.repeat(np.arange(n_uav), per)}


def test_learning_without_noise_and_none_under_strong_noise():
    train, held = _data(1), _data(2)
    base = train["y"].mean()
    cold = np.array([0.0, 0.0, 0.0, 0.0, math.log(base / (1 - base))])
    assert score(cold, held)["balanced_accuracy"] == 0.5                 # constant risk: nothing above 0.8
    clean = simulate(cold, train, None, 5.0, seed=0, releases=30, clip=1.0)
    learnt = np.mean([score(t, held)["auc"] for t in clean["thetas"]])
    assert learnt > 0.95 and clean["epsilon_spent"] == 0.0 and min(clean["versions"]) >= 20
    noisy = simulate(cold, train, 0.01, 5.0, seed=0, releases=30, clip=1.0)
    assert noisy["epsilon_spent"] > 0.01                                 # the accountant composed the releases
    assert np.mean([score(t, held)["auc"] for t in noisy["thetas"]]) < learnt - 0.1


def test_objective_weights_put_the_balanced_decision_where_they_say():
    """The weighted loss's optimum for a constant near-miss probability pi is
    w pi / (w pi + 1 - pi): at pi = p (the balanced accuracy's Bayes decision) it is 0.5
    with (1 - p) / p and 0.8 with 4 (1 - p) / p; plain BCE gives the calibrated p."""
    from agents.federated import head_gradient
    from hfgat.bench.privacy import objective_weight

    p, m = 0.016, 10_000
    y = (np.arange(m) < int(p * m)).astype(float)
    z = np.zeros((m, 0))

    def optimum(w):
        lo, hi = -20.0, 20.0                      # the bias's gradient rises with the bias: bisect its zero
        for _ in range(80):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if head_gradient(z, np.full(m, mid), y, w)[-1] < 0 else (lo, mid)
        return 1 / (1 + math.exp(-lo))

    assert abs(optimum(objective_weight("bce", p)) - p) < 1e-6
    assert abs(optimum(objective_weight("balanced", p)) - 0.5) < 1e-6
    assert abs(optimum(objective_weight("balanced-at-0.8", p)) - 0.8) < 1e-6
