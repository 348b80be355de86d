"""Integration: the learned stack (Algorithm 2 with the shipped checkpoint), the
monolithic baseline and ORCA, each as a real multi-process run; training end to end."""

import json

import pytest

from conftest import run_hfgat

pytestmark = pytest.mark.slow


def results(out):
    return json.loads((out / "results.json").read_text())


def test_hfgat_stack_reports_layers_reflexive_share_and_risk_auc(tmp_path):
    out = tmp_path / "hfgat"
    r = run_hfgat("run", "--scenario", "swap", "--uavs", "12", "--duration", "25", "--seed", "2",
                  "--out", str(out), "--no-figures")
    assert r.returncode == 0, r.stderr
    res = results(out)
    assert res["stack"] == "hfgat"
    lat = res["decision_latency_ms"]
    assert lat["layer1"]["n"] > 0 and lat["layer1"]["p50"] > 0
    assert lat["layer2"]["n"] > 0 and lat["layers_1_and_2"]["n"] > 0
    assert 0.0 <= res["reflexive_share"] <= 1.0
    ra = res["risk_accuracy"]
    assert ra["predictions"] > 100 and ra["positives"] > 0 and ra["auc"] is not None
    assert res["collision_rate"] == 0.0 and res["success_rate"] == 1.0
    assert res["privacy_epsilon_per_m"] == 0.5
    # the command line's default: the shield checks every command, and counts what it replaced
    assert res["shield"] is True and 0 <= res["shield_interventions"]["decisions"] <= res["observations_answered"]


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


def test_a_missing_checkpoint_is_a_clear_error(tmp_path):
    r = run_hfgat("run", "--checkpoint", str(tmp_path / "nope.pt"), timeout=60)
    assert r.returncode == 2 and "no model checkpoint" in r.stderr
