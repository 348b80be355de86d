"""``hfgat bench probe``: the federated part read on two fixed encounters (pure logic on
the shipped model; the runs it reads are the benchmark's)."""

import json

import numpy as np

from hfgat.bench.probe import Prober, probe_runs


def test_the_shipped_model_gives_way_head_on_and_ignores_a_parallel_neighbour():
    p = Prober().probe()
    head, abeam = p["head-on"], p["abeam"]
    assert head["danger_straight"] > 0.1 > abeam["danger_straight"]
    assert abs(head["sideways"]) > 1.0 and abeam["sideways"] == 0.0


def test_a_blind_or_a_fearful_federated_part_shows_on_the_encounters():
    pr = Prober()
    blind = pr.shipped.copy()
    blind[-1] = -60.0                   # danger 0 whatever the geometry: flies straight at the neighbour
    fearful = pr.shipped.copy()
    fearful[-1] = 60.0                  # danger 1 everywhere
    b, f = pr.probe(blind), pr.probe(fearful)
    assert b["head-on"]["danger_straight"] < 1e-6 and b["head-on"]["sideways"] == 0.0
    assert f["abeam"]["danger_least"] > 0.99
    assert pr.probe() == Prober().probe()      # probing leaves the model as shipped
    assert "error" in pr.probe(np.full(3, 0.0)) and "error" in pr.probe(np.full(len(blind), np.nan))


def test_probe_runs_reads_each_federated_runs_final_part(tmp_path):
    theta = Prober().shipped.copy()
    theta[-1] = 60.0
    for name, attack, dp in (("a-s1", "alie", "adaptive"), ("b-s1", None, "adaptive"), ("c-s1", None, "static:0.1")):
        run = tmp_path / "policy-runs" / name
        run.mkdir(parents=True)
        run.joinpath("results.json").write_text(json.dumps({"seed": 1, "scenario": "swap", "n_uavs": 30, "federated": {
            "attack": attack, "aggregation": "fedavg", "dp": dp, "regions": [{"region": 0, "model_version": 3,
                                                                               "theta": theta.tolist()}]}}))
    (tmp_path / "policy-runs" / "d-s1").mkdir()          # a run without results is skipped
    for name, text in (("e-s1", "[1, 2]"), ("f-s1", '{"federated": {"regions": [7, {"theta": "x"}]}}')):
        (tmp_path / "policy-runs" / name).mkdir()          # results of another shape: skipped or an error row
        (tmp_path / "policy-runs" / name / "results.json").write_text(text)
    doc = probe_runs(tmp_path, heldout=("swap", 8, 6.0, 950))
    assert sorted(doc["summary"]) == ["None-None-hfgat+fl", "swap-30-hfgat+fl", "swap-30-hfgat+fl+alie/fedavg",
                                      "swap-30-hfgat+fl+dp=static:0.1"]
    bad = [r for r in doc["rows"] if r["run"] == "f-s1"][0]
    assert "not a list of numbers" in bad["probe"]["error"] and "error" in bad["heldout"]
    assert doc["summary"]["swap-30-hfgat+fl+alie/fedavg"]["abeam"]["danger_least"] > 0.99
    assert json.loads((tmp_path / "probe.json").read_text())["rows"][0]["model_version"] == 3
    assert doc["summary"]["swap-30-hfgat+fl"]["heldout"]["balanced_accuracy"]["mean"] == 0.5       # danger 1 everywhere
    assert doc["shipped"]["heldout"]["balanced_accuracy"] > 0.6
    # adaptive and static 0.1 read the same: 0 points apart, not the 12 the target asks
    assert doc["targets"] == {"swap-30_adaptive_heldout_balanced_accuracy_12_points_above_static_0.1": False}


def test_the_privacy_targets_compare_adaptive_with_both_static_epsilons():
    from hfgat.bench.policy import _targets

    def cell(ad, hi, lo):
        return {f"swap-30-{s}": {"success_rate": {"mean": v}} for s, v in
                (("hfgat+fl", ad), ("hfgat+fl+dp=static:1.0", hi), ("hfgat+fl+dp=static:0.1", lo))}

    stacks = ["hfgat+fl", "hfgat+fl+dp=static:1.0", "hfgat+fl+dp=static:0.1"]
    met = _targets(cell(0.99, 1.0, 0.85), [("swap", 30)], stacks)
    assert met == {"swap-30_adaptive_success_within_2_points_of_static_1.0": True,
                   "swap-30_adaptive_success_12_points_above_static_0.1": True}
    assert not any(_targets(cell(0.95, 1.0, 0.9), [("swap", 30)], stacks).values())


def test_the_held_out_accuracy_ranks_the_shipped_part_and_sees_a_constant_one_as_chance(tmp_path):
    from agents.policy import DANGER_SEP_M, separation_penalty
    from hfgat.bench.probe import LEVEL, NEAR_M

    assert LEVEL == separation_penalty(NEAR_M) and DANGER_SEP_M == 4.0
    pr = Prober(cache_dir=tmp_path, heldout=("swap", 8, 6.0, 950))        # a small mission: seconds
    got = pr.accuracy()
    assert got["dangerous"] > 0 and got["auc"] > 0.9 and got["balanced_accuracy"] > 0.6
    fearful = pr.shipped.copy()
    fearful[-1] = 60.0
    assert pr.accuracy(fearful)["balanced_accuracy"] == 0.5
    assert "error" in pr.accuracy(np.zeros(4))
    again = Prober(cache_dir=tmp_path, heldout=("swap", 8, 6.0, 950))       # from the cached pairs
    assert again.accuracy() == got and len(list(tmp_path.glob("probe-heldout-*.npz"))) == 1
