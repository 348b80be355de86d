import math

import numpy as np
import pytest

from sim_world.radio import Channel, Fault, JammingZone, RadioParams, loss_probability
from hfgat.errors import ConfigError


def line(n, spacing):
    return np.column_stack([np.arange(n) * spacing, np.zeros(n), np.full(n, 50.0)])


def blast(ch, pos, rounds, t0=0.0, dt=0.1):
    n = len(pos)
    got = []
    for r in range(rounds):
        t = t0 + r * dt
        ch.transmit(t, np.arange(n), pos, [(s, t) for s in range(n)], np.ones(n, dtype=bool))
        for recv, msgs in ch.deliver(t + 1.0).items():
            for s, ts in msgs:
                got.append((recv, s, ts))
    return got


def test_loss_rate_matches_the_model_within_a_binomial_tolerance():
    p = RadioParams(base_loss=0.2, distance_loss=0.0, latency_ms=0, jitter_ms=0, max_neighbours=1)
    ch = Channel(p, (), np.random.default_rng(1))
    pos = line(2, 10.0)
    got = blast(ch, pos, 5000)
    offered = 2 * 5000
    rate = 1 - len(got) / offered
    sigma = math.sqrt(0.2 * 0.8 / offered)
    assert abs(rate - 0.2) < 4 * sigma
    assert ch.lost + len(got) == ch.sent == offered


def test_distance_dependent_loss_and_range():
    p = RadioParams(range_m=1000.0, base_loss=0.1, distance_loss=0.5)
    assert loss_probability(0.0, p) == pytest.approx(0.1)
    assert loss_probability(1000.0, p) == pytest.approx(0.1 + 0.9 * 0.5)
    assert loss_probability(500.0, p) == pytest.approx(0.1 + 0.9 * 0.5 * 0.25)
    ch = Channel(RadioParams(range_m=100.0, base_loss=0.0, distance_loss=0.0), (), np.random.default_rng(0))
    got = blast(ch, line(2, 150.0), 10)
    assert got == []  # out of range


def test_latency_and_jitter_statistics():
    p = RadioParams(base_loss=0.0, distance_loss=0.0, latency_ms=50.0, jitter_ms=20.0, max_neighbours=1)
    ch = Channel(p, (), np.random.default_rng(2))
    pos = line(2, 10.0)
    delays = []
    for r in range(2000):
        ch.transmit(float(r), np.arange(2), pos, [float(r)] * 2, np.ones(2, dtype=bool))
        step = 0.0005
        for k in range(int(0.1 / step) + 1):
            for msgs in ch.deliver(r + k * step).values():
                delays += [r + k * step - m for m in msgs]
    d = np.asarray(delays)
    assert len(d) == 4000
    assert d.min() >= 0.050 - 1e-9 and d.max() <= 0.070 + step
    assert d.mean() == pytest.approx(0.060, abs=0.001)


def test_jamming_partition_and_fault_schedule():
    pos = np.array([[-10.0, 0, 50], [10.0, 0, 50]])
    jam = RadioParams(base_loss=0.0, distance_loss=0.0, jamming=(JammingZone((-10, 0, 50), 5.0, 1.0),))
    assert blast(Channel(jam, (), np.random.default_rng(0)), pos, 20) == []
    clean = RadioParams(base_loss=0.0, distance_loss=0.0)
    faults = (Fault(at=1.0, partition="x:0"), Fault(at=2.0, partition="none", base_loss=1.0))
    ch = Channel(clean, faults, np.random.default_rng(0))
    before = blast(ch, pos, 10, t0=0.0)
    during = blast(ch, pos, 10, t0=1.0)
    after = blast(ch, pos, 10, t0=2.0)
    assert len(before) == 20 and during == [] and after == []
    assert ch.p.base_loss == 1.0 and ch.partition is None


def test_a_receiver_listens_to_a_bounded_neighbourhood():
    n = 60
    pos = line(n, 5.0)
    p = RadioParams(base_loss=0.0, distance_loss=0.0, max_neighbours=8)
    ch = Channel(p, (), np.random.default_rng(0))
    got = blast(ch, pos, 1)
    per_recv = {}
    for recv, s, _ in got:
        per_recv.setdefault(recv, set()).add(s)
    assert max(len(v) for v in per_recv.values()) == 8
    # the kept senders are the nearest ones
    assert per_recv[30] == {26, 27, 28, 29, 31, 32, 33, 34}


@pytest.mark.parametrize("kwargs", [{"base_loss": 1.5}, {"range_m": 0.0}, {"max_neighbours": 0}, {"latency_ms": -1.0}])
def test_invalid_radio_parameters(kwargs):
    with pytest.raises(ConfigError):
        RadioParams(**kwargs)


def test_invalid_partition():
    with pytest.raises(ConfigError, match="partition"):
        Fault(at=1.0, partition="w:3")
