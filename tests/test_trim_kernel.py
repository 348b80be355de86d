"""The compiled trimmed mean: its sorting network, the pruning, and agreement with numpy."""

import itertools

import numpy as np
import pytest

from fedmath import trim_kernel as tk
from fedmath.aggregate import trimmed_mean


def _apply(net, x):
    x = list(x)
    for i, j in net:
        if x[j] < x[i]:
            x[i], x[j] = x[j], x[i]
    return x


@pytest.mark.parametrize("n", range(2, 13))
def test_batcher_network_sorts_every_0_1_input(n):
    # the 0-1 principle: a comparator network that sorts all 2^n 0/1 inputs sorts everything
    net = tk.batcher_network(n)
    assert all(0 <= i < j < n for i, j in net)
    for bits in itertools.product((0, 1), repeat=n):
        assert _apply(net, bits) == sorted(bits)


@pytest.mark.parametrize("n,f", [(4, 1), (7, 2), (10, 3), (12, 2), (12, 3)])
def test_pruned_network_still_partitions_every_0_1_input(n, f):
    net = tk.trim_network(n, f)
    assert len(net) < len(tk.batcher_network(n))       # the pruning removed something
    for bits in itertools.product((0, 1), repeat=n):
        out, ref = _apply(net, bits), sorted(bits)
        assert sorted(out[:f]) == ref[:f] and sorted(out[n - f:]) == ref[n - f:]


@pytest.mark.parametrize("n", [33, 50, 64, 100])
def test_pruned_network_partitions_random_values(n):
    rng = np.random.default_rng(n)
    f = (n - 1) // 3
    net = tk.trim_network(n, f)
    for _ in range(200):
        x = rng.integers(0, 6, n).tolist()      # many ties
        out, ref = _apply(net, x), sorted(x)
        assert sorted(out[f:n - f]) == ref[f:n - f]


@pytest.mark.parametrize("n,f,dtype", [(10, 3, np.float64), (31, 10, np.float32)])
def test_compiled_kernel_equals_numpy(n, f, dtype):
    rng = np.random.default_rng(n)
    d = 3001                                     # not a multiple of any vector width
    g = rng.normal(size=(n, d)).astype(dtype)
    g[:, :500] = rng.integers(-2, 3, size=(n, 500))   # ties
    g[:f, 500:600] = 1e6                          # Byzantine extremes
    got = tk.trimmed_mean_compiled(g, f)
    assert got.dtype == dtype and got.shape == (d,)
    np.testing.assert_allclose(got, trimmed_mean(g.astype(np.float64), f), rtol=1e-5, atol=1e-6)


def test_large_finite_inputs_take_the_compiled_path(monkeypatch):
    calls = []
    monkeypatch.setattr(tk, "trimmed_mean_compiled", lambda g, f: calls.append(g.shape) or np.zeros(g.shape[1]))
    g = np.ones((10, (1 << 20) // 10 + 1))
    trimmed_mean(g, 3)                           # not vouched finite: numpy
    assert calls == []
    trimmed_mean(g, 3, finite=True)
    assert calls == [g.shape]
