"""The pieces of the learned decision path (issue 21): the safety shield, the policy head
(its numpy forward against the torch one), the pair geometry, and the privileged expert.
The world runs in process here (``sim_world.world.World``: its dynamics, sensing and
radio); the UAVs keep their own track tables from what they sense, as in flight."""

import numpy as np
import torch

from agents.controller import ControllerParams
from agents.shield import ShieldParams, clearance, shield

CTRL = ControllerParams(planar=True)


def test_a_safe_command_passes_and_a_head_on_one_is_replaced_by_the_nearest_safe_one():
    pos, vel = np.array([0.0, 0.0, 50.0]), np.array([8.0, 0.0, 0.0])
    far = (np.array([[60.0, 30.0, 50.0]]), np.array([[-8.0, 0.0, 0.0]]))
    v, hit = shield(vel, pos, vel, *far, np.zeros((0, 6)), CTRL)
    assert not hit and np.array_equal(v, vel)
    head_on = (np.array([[12.0, 0.0, 50.0]]), np.array([[-8.0, 0.0, 0.0]]))
    v, hit = shield(vel, pos, vel, *head_on, np.zeros((0, 6)), CTRL)
    assert hit and clearance(pos, vel, v[None], *head_on, np.zeros((0, 6)), ShieldParams())[0] >= 0
    assert v[2] == 0.0                                   # planar: it stays at its altitude


def test_the_shield_keeps_off_buildings_and_the_ground():
    pos, vel = np.array([0.0, 0.0, 30.0]), np.array([10.0, 0.0, 0.0])
    wall = np.array([[6.0, -20.0, 0.0, 20.0, 20.0, 80.0]])
    none = np.zeros((0, 3))
    v, hit = shield(vel, pos, vel, none, none, wall, ControllerParams())
    assert hit and clearance(pos, vel, v[None], none, none, wall, ShieldParams())[0] >= 0
    low = np.array([0.0, 0.0, 2.0])
    v, hit = shield(np.array([0.0, 0.0, -6.0]), low, np.zeros(3), none, none, np.zeros((0, 6)), ControllerParams())
    assert hit and clearance(low, np.zeros(3), v[None], none, none, np.zeros((0, 6)), ShieldParams())[0] >= 0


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
            want, logit = head(*(torch.from_numpy(x)[None] for x in (h_j, h_i, ctx, geom, cand)),
                               torch.ones(1, n, dtype=torch.bool), reflexive)
            got, danger = fast.cost(h_j, h_i, ctx, geom, cand, reflexive)
            np.testing.assert_allclose(got, want[0].detach().numpy(), rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(danger, torch.sigmoid(logit[0]).detach().numpy(), rtol=1e-5, atol=1e-6)


def test_the_training_geometry_is_the_flight_geometry():
    from agents.policy import pair_geometry
    from hfgat.imitation import _geometry_t

    rng = np.random.default_rng(1)
    rel_p, nvel, cand = rng.normal(size=(6, 3)) * 20, rng.normal(size=(6, 3)) * 5, rng.normal(size=(40, 3)) * 6
    cand[0] = nvel[0]                                   # no relative motion at all
    got = _geometry_t(*(torch.from_numpy(x.astype(np.float32))[None] for x in (rel_p, nvel, cand)))[0].numpy()
    np.testing.assert_allclose(got, pair_geometry(np.zeros(3), cand, rel_p, nvel), rtol=1e-4, atol=1e-5)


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
    under the flown velocity) is the mean BCE's, as autograd computes it."""
    from agents.federated import FederatedClient
    from agents.tgat import HFGATModel, TGATConfig

    torch.manual_seed(0)
    model = HFGATModel(TGATConfig(), TGATConfig(), policy=True)
    fed = FederatedClient(model, 0, 0, 10, np.random.default_rng(0))
    assert fed.pairs and fed.head is model.policy.danger[-1] and fed.params().size == 33
    rng = np.random.default_rng(2)
    fed.data.extend((rng.random((n, 32)).astype(np.float32), None, (rng.random(n) < 0.3).astype(np.float32))
                    for n in (3, 1, 5))
    z = torch.from_numpy(np.concatenate([r[0] for r in fed.data]))
    y = torch.from_numpy(np.concatenate([r[2] for r in fed.data]))
    head = model.policy.danger[-1]
    loss = torch.nn.functional.binary_cross_entropy_with_logits(head(z).squeeze(-1), y)
    gw, gb = torch.autograd.grad(loss, [head.weight, head.bias])
    np.testing.assert_allclose(fed._gradient(), np.concatenate([gw.ravel().numpy(), gb.numpy()]), rtol=1e-4, atol=1e-6)
