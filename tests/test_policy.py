"""The pieces of the learned decision path (issue 21): the safety shield, the policy head
(its numpy forward against the torch one), the pair geometry, and the privileged expert.
The world runs in process here (``sim_world.world.World``: its dynamics, sensing and
radio); the UAVs keep their own track tables from what they sense, as in flight."""

import numpy as np
import pytest
import torch

from agents.controller import ControllerParams
from agents.shield import ShieldParams, clearance, shield

CTRL = ControllerParams(planar=True)


def test_a_safe_command_passes_and_a_head_on_one_is_replaced_by_the_nearest_safe_one():
    pos, vel = np.array([0.0, 0.0, 50.0]), np.array([8.0, 0.0, 0.0])
    far = (np.array([[60.0, 30.0, 50.0]]), np.array([[-8.0, 0.0, 0.0]]))
    v, hit = shield(vel, pos, vel, *far, np.zeros((0, 6)), CTRL)
    assert not hit and np.array_equal(v, vel)
    head_on = (np.array([[16.0, 0.0, 50.0]]), np.array([[-8.0, 0.0, 0.0]]))
    v, hit = shield(vel, pos, vel, *head_on, np.zeros((0, 6)), CTRL)
    assert hit and clearance(pos, vel, v[None], *head_on, np.zeros((0, 6)), ShieldParams())[0] >= 0
    assert v[2] == 0.0                                   # planar: it stays at its altitude


def test_the_shields_prediction_is_the_worlds_dynamics_with_its_limits():
    """The shield predicts a command's path as the world flies it (drag aside): the
    autopilot's lag under the airframe's horizontal, climb and descent limits."""
    from agents.shield import AIRFRAME as p, limited_paths
    from sim_world.dynamics import MultirotorParams, derivative

    mp = MultirotorParams(drag=0.0)
    assert (p.tau, p.a_up, p.a_down, p.v_max) == (mp.tau, mp.a_up_max, mp.descent_accel, mp.v_max)
    assert abs(p.a_horizontal - mp.a_horizontal_max) < 0.01
    rng = np.random.default_rng(4)
    t = np.linspace(0.1, 1.5, 15)
    for _ in range(4):
        vel, cmd = rng.normal(size=3) * 5, rng.normal(size=3) * 6      # some faster than v_max
        pred, pred_v = (x[0] for x in limited_paths(np.zeros(3), vel, cmd[None], t, p, velocity=True))
        pos, v, dt, got, got_v = np.zeros((1, 3)), vel[None].copy(), 1e-3, [], []
        for k in range(1, 1501):
            v = v + dt * derivative(v, cmd[None], np.zeros((1, 3)), np.zeros(3), mp)[1]
            pos = pos + dt * v
            if k % 100 == 0:
                got.append(pos[0].copy())
                got_v.append(v[0].copy())
        np.testing.assert_allclose(pred, np.array(got), atol=0.02)
        np.testing.assert_allclose(pred_v, np.array(got_v), atol=0.05)
        assert limited_paths(np.zeros(3), vel, cmd[None], t, p)[1] is None


def test_a_reversal_the_airframe_cannot_fly_in_time_is_overridden():
    """Head-on at 6 m/s each, 12 m apart, the command reverses: through the lag alone it
    looks done within a few tenths of a second, but at the airframe's 6.9 m/s^2 it takes
    1.7 s, and the UAV closes on the neighbour first. The shield turns aside instead."""
    pos, vel = np.array([0.0, 0.0, 50.0]), np.array([6.0, 0.0, 0.0])
    head_on = (np.array([[12.0, 0.0, 50.0]]), np.array([[-6.0, 0.0, 0.0]]))
    back = np.array([-6.0, 0.0, 0.0])
    v, hit = shield(back, pos, vel, *head_on, np.zeros((0, 6)), CTRL)
    assert hit and clearance(pos, vel, v[None], *head_on, np.zeros((0, 6)), ShieldParams())[0] >= 0


def test_the_shield_leaves_room_to_stop_after_its_horizon():
    """10 m/s at a wall 10 m ahead: slowing to 8 m/s keeps the margin for a second, but
    then no stop short of the wall is left; the shield takes a command that leaves one.
    And two UAVs that would pass through each other between two checked instants count."""
    from agents.shield import closest

    pos, vel, none = np.array([0.0, 0.0, 30.0]), np.array([10.0, 0.0, 0.0]), np.zeros((0, 3))
    wall = np.array([[10.0, -20.0, 0.0, 20.0, 20.0, 80.0]])
    slower = np.array([8.0, 0.0, 0.0])
    assert clearance(pos, vel, slower[None], none, none, wall, ShieldParams())[0] < 0
    v, hit = shield(slower, pos, vel, none, none, wall, ControllerParams())
    assert hit and clearance(pos, vel, v[None], none, none, wall, ShieldParams())[0] >= 0
    rel = np.array([[[3.0, 0.5, 0.0], [-3.0, 0.5, 0.0]]])
    assert abs(closest(rel)[0, 0] - 0.5) < 1e-9


def test_the_shield_keeps_off_buildings_and_the_ground():
    pos, vel = np.array([0.0, 0.0, 30.0]), np.array([10.0, 0.0, 0.0])
    wall = np.array([[14.0, -20.0, 0.0, 20.0, 20.0, 80.0]])    # 1.4 s ahead, inside the stopping distance
    none = np.zeros((0, 3))
    v, hit = shield(vel, pos, vel, none, none, wall, ControllerParams())
    assert hit and clearance(pos, vel, v[None], none, none, wall, ShieldParams())[0] >= 0
    low = np.array([0.0, 0.0, 2.0])
    v, hit = shield(np.array([0.0, 0.0, -6.0]), low, np.zeros(3), none, none, np.zeros((0, 6)), ControllerParams())
    assert hit and clearance(low, np.zeros(3), v[None], none, none, np.zeros((0, 6)), ShieldParams())[0] >= 0


def test_a_shield_that_finds_no_safe_command_passes_the_nearest_threat_on_its_right():
    """Two UAVs 9 m apart head-on at 8 m/s each, 0.2 m off line, and a third beside the
    first: no command keeps 2 m. Each shield takes, of the commands that keep nearly the
    most room, the one most to the right of the UAV its command came closest to; so the
    two turn apart (the first to -y, the second to +y), whatever the third does to the
    margins."""
    from agents.controller import candidates
    from agents.shield import margins

    ctrl = ControllerParams()
    a_pos, a_vel = np.array([0.0, 0.0, 30.0]), np.array([8.0, 0.0, 0.0])
    b_pos, b_vel = np.array([9.0, 0.2, 30.0]), np.array([-8.0, 0.0, 0.0])
    c_pos, c_vel = np.array([-1.0, -4.0, 30.0]), np.array([8.0, 0.0, 0.0])
    none = np.zeros((0, 6))
    for pos, vel, nbr_pos, nbr_vel, sign in ((a_pos, a_vel, np.stack([b_pos, c_pos]), np.stack([b_vel, c_vel]), -1),
                                             (b_pos, b_vel, np.stack([a_pos, c_pos]), np.stack([a_vel, c_vel]), 1)):
        cand = candidates(vel, vel, ctrl)[1:]
        keep = clearance(pos, vel, cand, nbr_pos, nbr_vel, none, ShieldParams())
        assert keep.max() < 0                                    # nothing is safe
        v, hit = shield(vel.copy(), pos, vel, nbr_pos, nbr_vel, none, ctrl)
        assert hit and np.sign(v[1]) == sign
        got = clearance(pos, vel, v[None], nbr_pos, nbr_vel, none, ShieldParams())[0]
        assert got >= keep.max() - ShieldParams().tie_m
        _, per = margins(pos, vel, vel[None], nbr_pos, nbr_vel, none, ShieldParams())
        r = nbr_pos[int(np.argmin(per[0]))] - pos
        right = np.array([r[1], -r[0], 0.0])
        near = keep >= keep.max() - ShieldParams().tie_m
        assert v @ right == pytest.approx((cand[near] @ right).max())


def _fly(scenario, n, seed, duration, command, use_shield):
    """Fly ``command(rng, obs, world) -> velocity`` for every UAV in process, through the shield
    or not; the UAVs' per-UAV results."""
    from agents.agent import Agent, AgentConfig
    from hfgat.wire import Action
    from sim_world import spec as world_spec
    from sim_world.world import World

    w = World(world_spec.load(scenario, {"uavs": n, "duration": duration, "seed": seed}))
    ctrl = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=w.spec.dynamics.v_max, planar=w.sc.planar)
    agents = [Agent(AgentConfig(run="t", uav=i, connect=(), seed=seed, controller=ctrl, stack="geometric", n_uavs=n))
              for i in range(n)]
    rng = np.random.default_rng(seed)
    interventions = 0
    while not w.done():
        for o in w.observations():
            a = agents[o.uav]
            a.perceive(o)
            v = command(rng, o, w)
            if use_shield:
                _, npos, nvel, _ = a.tracks.current(o.t)
                v, hit = shield(v, np.asarray(o.pos), np.asarray(o.vel), npos, nvel, w.sc.boxes, ctrl)
                interventions += hit
            w.apply_action(Action("t", o.tick, o.uav, tuple(v), 0.0))
        w.advance_tick()
    return w.uav_results(), interventions


def _random_then_goal(rng, o, w):  # noqa: ARG001
    """A random policy: a random horizontal velocity, half the time straight to the goal."""
    pos, goal = np.asarray(o.pos), np.asarray(o.goal)
    if rng.random() < 0.5:
        d = goal - pos
        return d / max(np.linalg.norm(d), 1e-9) * 8.0 * np.array([1.0, 1.0, 0.0])
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a), 0.0]) * rng.uniform(0, 12.0)


def test_the_shield_keeps_a_random_policy_collision_free():
    off, _ = _fly("swap", 16, 7, 25.0, _random_then_goal, False)
    on, hits = _fly("swap", 16, 7, 25.0, _random_then_goal, True)
    assert sum(u["collided"] for u in off) >= 2                 # the random policy alone collides
    assert sum(u["collided"] for u in on) == 0 and hits > 0


def test_the_numpy_head_is_the_torch_head():
    from agents.policy import N_CAND, N_GEOM, FastHead, PolicyHead

    torch.manual_seed(0)
    head = PolicyHead(32)
    fast = FastHead(head)
    rng = np.random.default_rng(0)
    for n, m in ((5, 59), (1, 7), (16, 287)):
        h_j, h_i, ctx = (rng.normal(size=s).astype(np.float32) for s in ((n, 32), (32,), (32,)))
        geom = rng.normal(size=(m, n, N_GEOM)).astype(np.float32)
        cand = rng.normal(size=(m, N_CAND)).astype(np.float32)
        for reflexive in (False, True):
            want, logit, _ = head(*(torch.from_numpy(x)[None] for x in (h_j, h_i, ctx, geom, cand)),
                               torch.ones(1, n, dtype=torch.bool), reflexive)
            got, danger = fast.cost(h_j, h_i, ctx, geom, cand, reflexive)
            np.testing.assert_allclose(got, want[0].detach().numpy(), rtol=1e-5, atol=1e-4)
            np.testing.assert_allclose(danger, torch.sigmoid(logit[0]).detach().numpy(), rtol=1e-5, atol=1e-6)


def test_the_danger_gate_counts_only_the_pairs_predicted_near_and_reports_every_danger():
    """``gate_m`` (an experiment of ``bench fear-sweep``): a pair adds its danger to a
    candidate's cost only where its predicted closest approach (the geometry's first
    column, in 10 m) is below the gate; the dangers returned are the ungated ones."""
    from agents.policy import N_CAND, N_GEOM, FastHead, PolicyHead

    torch.manual_seed(0)
    head = PolicyHead(32)
    rng = np.random.default_rng(2)
    n, m = 6, 40
    h_j, h_i, ctx = (rng.normal(size=s).astype(np.float32) for s in ((n, 32), (32,), (32,)))
    geom = rng.normal(size=(m, n, N_GEOM)).astype(np.float32)
    geom[..., 0] = rng.uniform(0.0, 3.0, size=(m, n))                   # closest approaches of 0-30 m
    cand = rng.normal(size=(m, N_CAND)).astype(np.float32)
    plain, danger = FastHead(head).cost(h_j, h_i, ctx, geom, cand)
    gated, danger_g = FastHead(head, gate_m=12.0).cost(h_j, h_i, ctx, geom, cand)
    np.testing.assert_array_equal(danger, danger_g)
    far = (danger * (geom[..., 0] >= 1.2)).sum(axis=1)
    assert (far > 0).mean() > 0.5                           # the gate had something to leave out
    np.testing.assert_allclose(gated, plain - FastHead(head).w_sep * far, rtol=1e-5, atol=1e-6)


def test_the_pair_geometry_follows_the_limited_lag_and_batches_as_in_flight():
    """The closest distance is that of the UAV's path through the autopilot's limited lag against
    the neighbour at constant velocity; a padded training batch gives each sample's
    flight geometry."""
    from agents.policy import TIMES, pair_geometry, separation_penalty
    from agents.shield import closest, limited_paths

    rng = np.random.default_rng(1)
    rel_p, nvel, cand = rng.normal(size=(6, 3)) * 20, rng.normal(size=(6, 3)) * 5, rng.normal(size=(40, 3)) * 6
    cand *= np.minimum(1.0, 12.0 / np.linalg.norm(cand, axis=1, keepdims=True))      # as the candidates: at most v_max
    vel = rng.normal(size=3) * 4
    g = pair_geometry(rel_p, vel, cand, nvel)
    t = np.concatenate([[0.0], TIMES])                                              # from now on
    own = np.concatenate([np.zeros((len(cand), 1, 3)), limited_paths(np.zeros(3), vel, cand, TIMES)[0]], axis=1)
    them = rel_p[:, None] + nvel[:, None] * t[:, None]                              # (N, S + 1, 3)
    d = closest(them[None] - own[:, None]).min(axis=2)                              # along the segments
    np.testing.assert_allclose(g[..., 0] * 10.0, d, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(g[..., 6], separation_penalty(d), atol=1e-5)
    two = pair_geometry(np.stack([rel_p, rel_p[::-1]]), np.stack([vel, -vel]), np.stack([cand, cand]),
                        np.stack([nvel, nvel[::-1]]))
    np.testing.assert_array_equal(two[0], g)
    np.testing.assert_array_equal(two[1], pair_geometry(rel_p[::-1], -vel, cand, nvel[::-1]))


def test_the_lag_offsets_computed_once_give_the_same_geometry_and_obstacle_features():
    """The decision computes the candidates' lag offsets once for the pair geometry and the
    obstacle features: bit-identical to computing them in each. A command above the
    airframe's speed is capped for the obstacles, and its offsets are computed anew."""
    from agents.policy import TIMES, candidate_features, pair_geometry
    from agents.shield import AIRFRAME, lag_offsets, limited_paths

    rng = np.random.default_rng(2)
    ctrl = ControllerParams()
    boxes = np.array([[10.0, -5.0, 0.0, 30.0, 5.0, 80.0]])
    pos, vel = np.array([0.0, 0.0, 40.0]), rng.normal(size=3) * 4
    rel_p, nvel = rng.normal(size=(5, 3)) * 20, rng.normal(size=(5, 3)) * 5
    for top in (1.5 * ctrl.v_max, 2.0 * ctrl.v_max):
        cand = rng.normal(size=(30, 3)) * 8
        cand *= np.minimum(1.0, top / np.linalg.norm(cand, axis=1, keepdims=True))
        off = lag_offsets(cand - vel, TIMES)[0]
        np.testing.assert_array_equal(limited_paths(pos, vel, cand, TIMES, offsets=off)[0],
                                      limited_paths(pos, vel, cand, TIMES)[0])
        np.testing.assert_array_equal(pair_geometry(rel_p, vel, cand, nvel, offsets=off),
                                      pair_geometry(rel_p, vel, cand, nvel))
        np.testing.assert_array_equal(candidate_features(pos, cand, cand[0], vel, boxes, ctrl, offsets=off),
                                      candidate_features(pos, cand, cand[0], vel, boxes, ctrl))
        # the caller's offsets are used for the commands within the airframe's speed, and only for them
        moved, true = limited_paths(pos, vel, cand, TIMES, offsets=off + 1.0)[0], limited_paths(pos, vel, cand, TIMES)[0]
        capped = np.linalg.norm(cand, axis=1) * (1 - 1e-9) > AIRFRAME.v_max
        assert capped.any() and (~capped).any()
        np.testing.assert_array_equal(moved[capped], true[capped])
        np.testing.assert_allclose(moved[~capped], true[~capped] + 1.0)


def test_the_danger_target_is_the_penalty_of_the_worse_of_the_true_and_the_held_future():
    """Neighbour 1 flies head-on and keeps on; neighbour 2 hovers aside but, at the
    sample, was moving at the UAV (its held future closes in, its true one does not)."""
    from agents.policy import separation_penalty
    from agents.shield import closest, limited_paths
    from hfgat.imitation import Sample, hindsight

    hz, K = 10.0, 80
    t = np.arange(K) / hz
    traj = np.zeros((K, 3, 3))
    traj[:, 1] = np.array([30.0, 0.0, 50.0]) + np.array([-6.0, 0.0, 0.0]) * t[:, None]
    traj[:, 2] = np.array([4.0, 35.0, 50.0])
    nvel = np.array([[-6.0, 0.0, 0.0], [0.0, -10.0, 0.0]])
    cand = np.array([[6.0, 0.0, 0.0], [0.0, 6.0, 0.0], [0.0, -6.0, 0.0]], np.float32)
    s = Sample(0, 0, np.array([1, 2]), None, None, None, None, None, None, cand, None, np.array([0.0, 0.0, 50.0]),
               np.array([6.0, 0.0, 0.0]), nvel)
    hindsight([s], traj, hz)
    tt = np.arange(41) / hz                                  # every tick of the 4 s horizon
    own = limited_paths(s.true_pos, s.true_vel, cand.astype(float), tt)[0][:, None]
    did = traj[np.arange(41)][:, [1, 2]].transpose(1, 0, 2)
    held = traj[0, [1, 2]][:, None] + nvel[:, None] * tt[:, None]
    d = np.minimum(closest(did[None] - own).min(2), closest(held[None] - own).min(2))        # along the segments
    np.testing.assert_allclose(s.danger.astype(float), separation_penalty(d), atol=2e-3)
    assert s.danger[0, 0] > 0.9 and s.danger[2, 0] < s.danger[0, 0]
    assert s.danger[1, 1] > 0.2 and s.danger[2, 1] == 0     # toward the held future of neighbour 2, and away
    assert np.linalg.norm(own[1, 0] - did[1], axis=-1).min() > DANGER_FREE_M


def test_an_encounter_over_between_two_instants_is_seen_by_the_geometry_and_the_labels():
    """Head-on at 20 m/s closing from 5 m: contact within 0.25 s, before the geometry's
    first instant (0.5 s) and between two of a 24 m/s pass's ticks. Both the pair
    geometry's closest distance and the hindsight target see the contact; read at the
    instants alone, they saw 5 m and more, and the policy flew into such pairs at swap 100."""
    from agents.policy import pair_geometry
    from hfgat.imitation import Sample, hindsight

    g = pair_geometry(np.array([[5.0, 0.0, 0.0]]), np.array([10.0, 0.0, 0.0]), np.array([[10.0, 0.0, 0.0]]),
                      np.array([[-10.0, 0.0, 0.0]]))
    assert g[0, 0, 0] * 10.0 < 0.05 and abs(g[0, 0, 1] * 4.0 - 0.25) < 0.01      # closest 0 m, at 0.25 s
    hz, K = 10.0, 60
    t = np.arange(K) / hz
    traj = np.zeros((K, 2, 3))
    traj[:, 0] = np.array([0.0, 0.0, 50.0]) + np.array([12.0, 0.0, 0.0]) * t[:, None]
    traj[:, 1] = np.array([1.2, 0.0, 50.0]) + np.array([-12.0, 0.0, 0.0]) * t[:, None]   # passes at t = 0.05 s
    s = Sample(0, 0, np.array([1]), None, None, None, None, None, None, np.array([[12.0, 0.0, 0.0]], np.float32), None,
               traj[0, 0].copy(), np.array([12.0, 0.0, 0.0]), np.array([[-12.0, 0.0, 0.0]]))
    hindsight([s], traj, hz)
    assert float(s.danger[0, 0]) > 0.95


DANGER_FREE_M = 4.0
"""beyond it the separation penalty is zero (``agents.policy.DANGER_SEP_M``)"""


def test_the_self_labeller_gives_the_soft_penalty_of_the_closest_observed_distance():
    from agents.features import SelfLabeler

    lab = SelfLabeler(horizon=2.0, soft=4.0)
    lab.add(0.0, np.array([5, 6, 7]), np.zeros((3, 2)), np.zeros(2))
    for t, d in ((0.5, (6.0, 9.0)), (1.0, (2.0, 9.0)), (1.5, (3.0, 9.0))):
        lab.observe(t, np.array([5, 6]), np.array(d))
    assert lab.ready(1.9) == []
    (_, _, y), = lab.ready(2.0)
    np.testing.assert_allclose(y, [0.25, 0.0, 0.0])          # (1 - 2/4)^2; 9 m: none; 7 never seen


def test_the_expert_flies_a_swap_without_collision():
    from hfgat.expert import ExpertParams, plan

    plans = {}

    def expert(rng, o, w):
        if o.tick not in plans:
            ctrl = ControllerParams(cruise_speed=w.sc.cruise_speed, v_max=w.spec.dynamics.v_max, planar=w.sc.planar)
            plans[o.tick] = plan(w.pos, w.vel, w.sc.goals, w.alive, w.sc.boxes, ctrl, ExpertParams())[0]
        return plans[o.tick][o.uav]

    res, _ = _fly("swap", 12, 3, 40.0, expert, False)
    assert sum(u["collided"] for u in res) == 0 and all(u["reached_goal"] for u in res)


def test_with_a_policy_head_the_federated_part_is_the_danger_networks_last_layer():
    """Its gradient on a UAV's self-labelled pairs (the danger network's hidden layer
    under the flown velocity, soft separation labels) is the mean BCE's, as autograd
    computes it, and its labeller is the soft one."""
    from agents.federated import FederatedClient
    from agents.tgat import HFGATModel, TGATConfig

    torch.manual_seed(0)
    model = HFGATModel(TGATConfig(), TGATConfig(), policy=True)
    rng0 = np.random.default_rng(0)
    fed = FederatedClient(model, 0, 0, 10, rng0)
    assert fed.pairs and fed.head is model.policy.danger[-1] and fed.params().size == 33
    assert fed.labeler.soft and not FederatedClient(HFGATModel(TGATConfig(), TGATConfig()), 0, 0, 10, rng0).labeler.soft
    rng = np.random.default_rng(2)
    fed.data.extend((rng.random((n, 32)).astype(np.float32), None, rng.random(n).astype(np.float32) ** 3)
                    for n in (3, 1, 5))
    z = torch.from_numpy(np.concatenate([r[0] for r in fed.data]))
    y = torch.from_numpy(np.concatenate([r[2] for r in fed.data]))
    head = model.policy.danger[-1]
    loss = torch.nn.functional.binary_cross_entropy_with_logits(head(z).squeeze(-1), y)
    gw, gb = torch.autograd.grad(loss, [head.weight, head.bias])
    np.testing.assert_allclose(fed._gradient(), np.concatenate([gw.ravel().numpy(), gb.numpy()]), rtol=1e-4, atol=1e-6)


def test_the_dagger_rollouts_broadcast_as_flight_does(monkeypatch):
    """Training sees the radio tracks flight sees: each UAV of a DAgger rollout broadcasts
    its position under the privacy noise with its action (``Agent.radio_report``), so its
    neighbours hear it. (The rollouts once sent no broadcast, and the policy learned on
    sensor-only tracks flew a swap 2 s slower in real runs, where the noisy radio tracks
    are there.)"""
    from agents.tgat import HFGATModel, TGATConfig
    from hfgat import imitation
    from sim_world.world import World

    heard, sent = [], []
    real_obs, real_act = World.observations, World.apply_action

    def observations(self, *a, **k):
        obs = real_obs(self, *a, **k)
        heard.extend(r for o in obs for r in o.radio)
        return obs

    def apply_action(self, a):
        sent.append((a.report, self.pos[a.uav].copy()))
        return real_act(self, a)

    monkeypatch.setattr(World, "observations", observations)
    monkeypatch.setattr(World, "apply_action", apply_action)
    samples, res, _ = imitation.rollout("swap", 6, 3.0, {}, 7, HFGATModel(TGATConfig(), TGATConfig()), 1.0, 5)
    assert samples and len(res) == 6
    assert all(r is not None for r, _ in sent)
    assert len(heard) > 0.5 * 5 * len(sent), (len(heard), len(sent))   # each UAV hears most of the others
    err = np.array([np.linalg.norm(np.asarray(r.pos)[:2] - p[:2]) for r, p in sent])
    assert 0.3 < np.median(err) < 10.0, np.median(err)   # privatized: near the truth, never on it


def test_a_uav_flies_the_danger_weight_it_is_configured_with():
    """``AgentConfig.danger_weight`` reaches the cost the UAV minimises: cost = pref + W *
    sum_j danger (the weight ``hfgat bench weight-sweep`` tunes); unset, the shipped W_SEP."""
    from agents.agent import Agent, AgentConfig
    from agents.policy import N_CAND, N_GEOM, W_SEP

    rng = np.random.default_rng(1)
    h_j, h_i, ctx = (rng.normal(size=s).astype(np.float32) for s in ((4, 32), (32,), (32,)))
    geom = rng.normal(size=(9, 4, N_GEOM)).astype(np.float32)
    cand = rng.normal(size=(9, N_CAND)).astype(np.float32)
    costs = {}
    for w in (None, 2.0, 7.5):
        fast = Agent(AgentConfig(run="t", uav=0, connect=(), seed=0, n_uavs=8, danger_weight=w)).policy.fast
        assert fast.w_sep == (W_SEP if w is None else w)
        costs[w], danger = fast.cost(h_j, h_i, ctx, geom, cand)
    np.testing.assert_allclose(costs[7.5] - costs[2.0], 5.5 * danger.sum(axis=1), rtol=1e-5, atol=1e-5)
