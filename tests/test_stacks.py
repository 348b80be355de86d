"""Integration: the learned stack (Algorithm 2 with the shipped checkpoint), the
monolithic baseline and ORCA, each as a real multi-process run; training end to end."""

import json

import pytest

from conftest import run_hfgat

pytestmark = pytest.mark.slow


def results(out):
    return json.loads((out / "results.json").read_text())


SHIPPED_ALONE = ("run", "--scenario", "swap", "--uavs", "12", "--duration", "25", "--seed", "2", "--shield", "off",
                 "--no-figures", "--quiet")
"""the shipped model alone (the shield off), on a swap whose paths all cross the centre"""


@pytest.fixture(scope="module")
def shipped_alone(tmp_path_factory):
    out = tmp_path_factory.mktemp("shipped") / "hfgat"
    r = run_hfgat(*SHIPPED_ALONE, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return results(out)


def test_the_shield_is_on_by_default_on_the_command_line():
    from hfgat.cli import build_parser

    assert build_parser().parse_args(["run"]).shield == "on"


def test_hfgat_stack_reports_layers_reflexive_share_and_risk_auc(shipped_alone):
    res = shipped_alone
    assert res["stack"] == "hfgat"
    lat = res["decision_latency_ms"]
    assert lat["layer1"]["n"] > 0 and lat["layer1"]["p50"] > 0
    assert lat["layer2"]["n"] > 0 and lat["layers_1_and_2"]["n"] > 0
    assert 0.0 <= res["reflexive_share"] <= 1.0
    ra = res["risk_accuracy"]
    # the learned policy keeps 4 m: a neighbour within 3 m (a positive) may never happen, and
    # the AUC is then undefined
    assert ra["predictions"] > 100 and (ra["auc"] is not None) == (ra["positives"] > 0)
    assert res["collision_rate"] == 0.0 and res["success_rate"] == 1.0
    assert res["privacy_epsilon_per_m"] == 0.5
    assert res["shield"] is False and res["shield_interventions"]["decisions"] == 0


@pytest.mark.parametrize("stack", ["monolithic", "orca"])
def test_baseline_stacks_run_the_same_scenario(tmp_path, stack):
    out = tmp_path / stack
    r = run_hfgat("run", "--scenario", "swap", "--uavs", "12", "--duration", "25", "--seed", "2",
                  "--stack", stack, "--out", str(out), "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    res = results(out)
    assert res["stack"] == stack
    assert res["distinct_uav_pids"] == 12
    assert res["reached_rate"] > 0.5
    if stack == "monolithic":
        assert res["decision_latency_ms"]["layer1"]["n"] > 0
        assert res["decision_latency_ms"]["layer2"]["n"] == res["decision_latency_ms"]["layer1"]["n"] - round(
            res["reflexive_share"] * res["decision_latency_ms"]["layer1"]["n"])
    else:
        assert res["decision_latency_ms"]["layer1"]["n"] == 0


def test_train_with_a_tiny_budget_runs_end_to_end(tmp_path):
    ck = tmp_path / "tiny.pt"
    r = run_hfgat("train", "--budget", "tiny", "--seed", "3", "--out", str(tmp_path), "--checkpoint", str(ck))
    assert r.returncode == 0, r.stderr
    assert ck.is_file() and ck.stat().st_size < 1 << 20
    m = json.loads((tmp_path / "train_metrics.json").read_text())
    assert m["meta"]["train_samples"]["l1"] > 0 and len(m["curve"]) == 2
    assert (tmp_path / "learning_curve.png").stat().st_size > 1000
    assert "held-out risk AUC" in r.stdout
    # the tiny checkpoint drives a run
    out = tmp_path / "run"
    r = run_hfgat("run", "--scenario", "swap", "--uavs", "6", "--duration", "5", "--checkpoint", str(ck),
                  "--out", str(out), "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    # training is reproducible by seed: the same seed gives the same weights, policy head included
    import torch

    again = tmp_path / "again"
    r = run_hfgat("train", "--budget", "tiny", "--seed", "3", "--out", str(again), "--checkpoint", str(again / "t.pt"))
    assert r.returncode == 0, r.stderr
    a, b = (torch.load(p, weights_only=True)["state"] for p in (ck, again / "t.pt"))
    assert any(k.startswith("policy.") for k in a) and a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_missing_checkpoint_is_a_clear_error(tmp_path):
    r = run_hfgat("run", "--checkpoint", str(tmp_path / "nope.pt"), timeout=60)
    assert r.returncode == 2 and "no model checkpoint" in r.stderr


def _flipped(src, dst):
    """The checkpoint at ``src`` with its danger network's last layer negated: it finds
    danger where there is none and none where there is."""
    from agents.tgat import HFGATModel

    model, meta = HFGATModel.load(src)
    last = model.policy.danger[-1]
    last.weight.data.neg_()
    last.bias.data.neg_()
    model.save(dst, meta)
    return dst


def test_a_worse_model_flies_worse(tmp_path, shipped_alone):
    """The learned layers decide: with the shield off, the shipped policy flies the swap
    without collision and the same checkpoint with its danger sign-flipped collides."""
    from agents import DEFAULT_CHECKPOINT

    out = tmp_path / "flipped"
    r = run_hfgat(*SHIPPED_ALONE, "--checkpoint", str(_flipped(DEFAULT_CHECKPOINT, tmp_path / "f.pt")), "--out", str(out))
    assert r.returncode == 0, r.stderr
    flipped = results(out)
    assert flipped["shield"] is False and flipped["shield_interventions"]["decisions"] == 0
    assert shipped_alone["collision_rate"] == 0.0 and shipped_alone["reached_rate"] >= 0.9
    assert flipped["collision_rate"] >= 0.25, flipped["collision_rate"]
