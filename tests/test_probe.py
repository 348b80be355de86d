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
    for name, attack in (("a-s1", "alie"), ("b-s1", None)):
        run = tmp_path / "policy-runs" / name
        run.mkdir(parents=True)
        run.joinpath("results.json").write_text(json.dumps({"seed": 1, "federated": {
            "attack": attack, "aggregation": "fedavg", "regions": [{"region": 0, "model_version": 3,
                                                                     "theta": theta.tolist()}]}}))
    (tmp_path / "policy-runs" / "c-s1").mkdir()          # a run without results is skipped
    doc = probe_runs(tmp_path)
    assert sorted(doc["summary"]) == ["hfgat+fl", "hfgat+fl+alie/fedavg"]
    assert doc["summary"]["hfgat+fl+alie/fedavg"]["abeam"]["danger_least"] > 0.99
    assert json.loads((tmp_path / "probe.json").read_text())["rows"][0]["model_version"] == 3
