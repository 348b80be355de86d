import math

import numpy as np
import pytest

from sim_world.dynamics import G, Gusts, MultirotorParams, WindParams, commanded_accel, step


def simulate(p, vcmd, t_end, dt=0.001, v0=None, wind=None, mean=None):
    pos = np.zeros((1, 3))
    vel = np.zeros((1, 3)) if v0 is None else np.array([v0], dtype=float)
    wind = np.zeros((1, 3)) if wind is None else np.array([wind], dtype=float)
    mean = np.zeros(3) if mean is None else np.array(mean, dtype=float)
    cmd = np.array([vcmd], dtype=float)
    for _ in range(int(round(t_end / dt))):
        pos, vel = step(pos, vel, cmd, wind, mean, p, dt)
    return pos[0], vel[0]


def test_first_order_lag_matches_the_analytic_solution():
    # no saturation (tiny command), no drag: v(t) = vc (1 - exp(-t / tau))
    p = MultirotorParams(tau=0.2, drag=0.0)
    vc = np.array([0.3, -0.2, 0.1])
    for t in (0.1, 0.2, 0.5):
        _, v = simulate(p, vc, t)
        np.testing.assert_allclose(v, vc * (1 - math.exp(-t / 0.2)), rtol=2e-3)
    pos, _ = simulate(p, vc, 0.5)
    expected = vc * (0.5 - 0.2 * (1 - math.exp(-0.5 / 0.2)))
    np.testing.assert_allclose(pos, expected, rtol=5e-3)


def test_horizontal_and_vertical_limits_follow_thrust_to_weight():
    p = MultirotorParams(thrust_to_weight=1.5, max_tilt_deg=80.0, descent_accel=3.0, drag=0.0)
    assert p.a_horizontal_max == pytest.approx(G * math.sqrt(1.5 ** 2 - 1))
    assert p.a_up_max == pytest.approx(0.5 * G)
    a = commanded_accel(np.zeros((3, 3)), np.array([[12.0, 0, 0], [0, 0, 12.0], [0, 0, -12.0]]), np.zeros(3), p)
    assert np.linalg.norm(a[0, :2]) == pytest.approx(p.a_horizontal_max)
    assert a[1, 2] == pytest.approx(p.a_up_max)
    assert a[2, 2] == pytest.approx(-3.0)
    # tilt limit binds when it is tighter than the thrust margin
    q = MultirotorParams(thrust_to_weight=3.0, max_tilt_deg=20.0)
    assert q.a_horizontal_max == pytest.approx(G * math.tan(math.radians(20.0)))


def test_speed_cap_holds_for_any_command():
    p = MultirotorParams(v_max=10.0)
    _, v = simulate(p, [100.0, 100.0, 50.0], 5.0, dt=0.02)
    assert np.linalg.norm(v) <= 10.0 + 1e-9
    assert np.linalg.norm(v) > 9.5


def test_known_mean_wind_is_compensated_and_gusts_push():
    p = MultirotorParams(drag=0.3)
    _, v = simulate(p, [5.0, 0, 0], 3.0, dt=0.01, wind=[0, 4.0, 0], mean=[0, 4.0, 0])
    np.testing.assert_allclose(v, [5.0, 0, 0], atol=1e-3)
    # an unmodelled gust (true wind != mean) deflects the UAV toward the gust
    _, v = simulate(p, [5.0, 0, 0], 3.0, dt=0.01, wind=[0, 4.0, 0], mean=[0, 0, 0])
    assert v[1] > 0.1


def test_dryden_gusts_have_the_stated_rms_and_are_reproducible():
    wp = WindParams(mean=(1.0, 0.0, 0.0), gust_sigma=0.8, gust_length=20.0)
    g1 = Gusts(400, wp, np.random.default_rng(3))
    g2 = Gusts(400, wp, np.random.default_rng(3))
    samples = []
    for _ in range(200):
        w1 = g1.sample(np.full(400, 5.0), 0.02)
        np.testing.assert_array_equal(w1, g2.sample(np.full(400, 5.0), 0.02))
        samples.append(w1 - np.array([1.0, 0, 0]))
    s = np.asarray(samples)
    assert s.std() == pytest.approx(0.8, rel=0.1)
    # strongly correlated from one step to the next (correlation exp(-V dt / L) ~ 0.995)
    assert np.corrcoef(s[:-1].ravel(), s[1:].ravel())[0, 1] > 0.98


def test_invalid_parameters_are_rejected():
    with pytest.raises(ValueError):
        MultirotorParams(thrust_to_weight=0.9)
