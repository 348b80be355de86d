import math

import numpy as np
import pytest

from agents.agent import Agent, AgentConfig
from agents.controller import ControllerParams, choose_velocity, ray_box_time, time_to_collision
from sim_world import spec
from sim_world.world import World


def test_time_to_collision_head_on():
    rel_p = np.array([[10.0, 0, 0]])
    rel_v = np.array([[[-2.0, 0, 0]]])  # closing at 2 m/s
    assert time_to_collision(rel_p, rel_v, 2.0)[0, 0] == pytest.approx(4.0)
    assert math.isinf(time_to_collision(rel_p, -rel_v, 2.0)[0, 0])
    assert time_to_collision(np.array([[1.0, 0, 0]]), rel_v, 2.0)[0, 0] == 0.0  # inside and closing


def test_ray_box_time():
    lo, hi = np.array([[10.0, -5, 0]]), np.array([[20.0, 5, 30]])
    t = ray_box_time(np.array([0.0, 0, 10]), np.array([[5.0, 0, 0], [-5.0, 0, 0], [0, 5.0, 0]]), lo, hi, 0.0)
    assert t[0, 0] == pytest.approx(2.0)
    assert math.isinf(t[1, 0]) and math.isinf(t[2, 0])


def test_avoidance_steers_off_a_head_on_course_and_goal_seeking_does_not():
    p = ControllerParams(cruise_speed=8.0, planar=True)
    pos, goal = np.array([0.0, 0, 50]), np.array([100.0, 0, 50])
    other_p, other_v = np.array([[20.0, 0, 50]]), np.array([[-8.0, 0, 0]])
    v, _ = choose_velocity(pos, np.array([8.0, 0, 0]), goal, other_p, other_v, np.zeros((0, 6)), p)
    assert abs(v[1]) > 0.5 or v[0] < 4.0
    v0, _ = choose_velocity(pos, np.array([8.0, 0, 0]), goal, other_p, other_v, np.zeros((0, 6)), p, avoid=False)
    np.testing.assert_allclose(v0, [8.0, 0, 0])


def run_world(name, n, avoid, seed=1, **over):
    s = spec.load(name, {"uavs": n, "seed": seed, **over})
    w = World(s)
    cp = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=s.dynamics.v_max, planar=w.sc.planar)
    agents = [Agent(AgentConfig(run="t", uav=i, connect=(), seed=seed, boxes=tuple(map(tuple, w.sc.boxes)),
                                     controller=cp, avoid=avoid, stack="geometric", n_uavs=n))
              for i in range(n)]
    while not w.done():
        for o in w.observations():
            w.apply_action(agents[o.uav].decide(o))
        w.advance_tick()
    return w


def test_swap_in_process_avoidance_vs_goal_seeking():
    w = run_world("swap", 10, True)
    assert not w.monitor.collided.any() and w.reached.all()
    w = run_world("swap", 10, False)
    assert w.monitor.collided.any()


def test_world_core_is_deterministic():
    a = run_world("crossing", 8, True, seed=3, duration=8.0)
    b = run_world("crossing", 8, True, seed=3, duration=8.0)
    np.testing.assert_array_equal(np.asarray(a.trajectory), np.asarray(b.trajectory))
