import numpy as np
import pytest

from sim_world.collisions import CollisionMonitor, point_box_distance, segment_box_min_distance, segment_min_distance


def brute(a0, a1, b0, b1, k=20001):
    s = np.linspace(0, 1, k)[:, None]
    return np.min(np.linalg.norm((a0 + s * (a1 - a0)) - (b0 + s * (b1 - b0)), axis=1))


def test_a_crossing_between_samples_is_caught():
    # two UAVs swap places in one step: far apart at both samples, they meet mid-step
    a0, a1 = np.array([[-1.0, 0, 10]]), np.array([[1.0, 0, 10]])
    b0, b1 = a1.copy(), a0.copy()
    assert np.linalg.norm(a0 - b0) == 2.0 and np.linalg.norm(a1 - b1) == 2.0
    assert segment_min_distance(a0, a1, b0, b1)[0] == pytest.approx(0.0)
    m = CollisionMonitor(2, radius=0.5, tolerance=0.1, boxes=np.zeros((0, 6)))
    m.check(np.vstack([a0, b0]), np.vstack([a1, b1]), t=0.02)
    assert m.collided.all()
    assert m.min_sep[0] == pytest.approx(0.0)
    assert m.overlap[0] == pytest.approx(1.0)
    assert m.events[0]["with"] == "uav"


def test_segment_distance_agrees_with_brute_force():
    rng = np.random.default_rng(0)
    a0, a1, b0, b1 = (rng.normal(0, 3, (200, 3)) for _ in range(4))
    got = segment_min_distance(a0, a1, b0, b1)
    want = np.array([brute(a0[i], a1[i], b0[i], b1[i]) for i in range(200)])
    np.testing.assert_allclose(got, want, atol=1e-3)


def test_tolerance_decides_a_graze():
    p0 = np.array([[0.0, 0, 10], [0.95, 0, 10]])
    m = CollisionMonitor(2, radius=0.5, tolerance=0.1, boxes=np.zeros((0, 6)))
    m.check(p0, p0.copy(), 0.02)  # 0.95 m apart: within 1.0, but not below 0.9
    assert not m.collided.any()
    assert m.min_sep[0] == pytest.approx(0.95)
    p1 = np.array([[0.0, 0, 10], [0.85, 0, 10]])
    m.check(p0, p1, 0.04)
    assert m.collided.all()


def test_segment_box_distance():
    lo, hi = np.array([[0.0, 0, 0]]), np.array([[10.0, 10, 10]])
    assert point_box_distance(np.array([[13.0, 14, 5]]), lo, hi)[0] == pytest.approx(5.0)
    # a segment passing 2 m beside a face, endpoints far from it
    d = segment_box_min_distance(np.array([[-5.0, 12, 5]]), np.array([[15.0, 12, 5]]), lo, hi)
    assert d[0] == pytest.approx(2.0, abs=1e-6)
    # a segment that passes through a corner region between samples
    d = segment_box_min_distance(np.array([[-1.0, 11, 5]]), np.array([[11.0, -1, 5]]), lo, hi)
    assert d[0] == pytest.approx(0.0, abs=1e-6)


def test_obstacle_and_ground_collisions():
    box = np.array([[0.0, 0, 0, 10, 10, 30]])
    m = CollisionMonitor(2, radius=0.5, tolerance=0.1, boxes=box)
    p0 = np.array([[-0.3, 5, 20], [50, 50, 2.0]])
    p1 = np.array([[-0.2, 5, 20], [50, 50, 0.2]])
    m.check(p0, p1, 0.02)
    assert m.collided.tolist() == [True, True]
    assert {e["with"] for e in m.events} == {"obstacle", "ground"}
