"""The privacy-utility study's simulation (hfgat bench privacy) on synthetic data: the
real Algorithm 1 aggregator and DP release learn a separable head without noise, and
strong noise keeps it from learning."""

import math

import numpy as np

from hfgat.bench_privacy import score, simulate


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
