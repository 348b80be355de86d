"""Bad input is rejected cleanly (issue 18, items 15-21): the real CLI exits 2 with one
line on stderr that names the problem, before any process starts (no output folder is
made: the launcher makes it, with its logs, before the first router), with no traceback.
None of these starts a process, so each returns in a few seconds."""

import os
import time

import pytest
import torch

from conftest import ROOT, run_hfgat

SHIPPED = ROOT / "agents" / "models" / "hfgat.pt"
QUICK_S = 30.0
"""a rejected command returns well within this (importing torch is most of it)"""


def rejected(r, *needles):
    """Exit 2, exactly one line on stderr containing each of ``needles``, no traceback."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    for n in needles:
        assert n in lines[0], lines[0]
    assert r.stdout == ""
    return lines[0]


def bad_run(tmp_path, *args):
    """`hfgat run` with ``args`` into tmp_path/out: rejected quickly, out never made."""
    out = tmp_path / "out"
    t0 = time.monotonic()
    r = run_hfgat("run", "--no-figures", "--quiet", "--out", str(out), *args, timeout=90)
    wall = time.monotonic() - t0
    assert not out.exists(), "the output folder of a rejected run was made"
    assert wall < QUICK_S, f"took {wall:.1f} s: something started"
    return r


# ------------------------------------------------------------- 15: scenario files
def test_a_binary_toml_file_is_rejected(tmp_path):
    f = tmp_path / "noise.toml"
    f.write_bytes(bytes(range(128, 256)) * 3)
    rejected(bad_run(tmp_path, "--scenario", str(f)), "noise.toml", "not UTF-8 text", "expected a TOML")


def test_a_directory_named_toml_is_rejected(tmp_path):
    d = tmp_path / "dir.toml"
    d.mkdir()
    rejected(bad_run(tmp_path, "--scenario", str(d)), "dir.toml", "not a regular file", "expected a TOML")


def test_a_fifo_named_toml_is_not_read(tmp_path):
    f = tmp_path / "pipe.toml"
    os.mkfifo(f)                      # reading it would block for ever
    rejected(bad_run(tmp_path, "--scenario", str(f)), "not a regular file")


@pytest.mark.parametrize("body,needles", [
    ("uavs = 100000\n", ["uavs", "at most 2000"]),                            # 21
    ("duration = 1" + "0" * 400 + "\n", ["duration", "finite number"]),      # an int where a float goes
    ("seed = 1" + "0" * 5000 + "\n", ["does not parse"]),                    # past Python's int limit
    ("uavs = 1" + "0" * 30 + "\n", ["uavs", "below 2**63"]),
    ("duration = 1000000.0\n", ["duration", "at most 86400"]),
    ("[wind]\ngust_length = -5.0\n", ["wind.gust_length", "> 0"]),          # nan positions
    ("[wind]\ngust_sigma = -1.0\n", ["wind.gust_sigma", ">= 0"]),           # the world dies
    ("[dynamics]\nmax_tilt_deg = 90.0\n", ["dynamics.max_tilt_deg", "(0, 90)"]),
    ("[dynamics]\ndescent_accel = -1.0\n", ["dynamics.descent_accel", "> 0"]),
    ("[world]\ndecision_hz = 0.000001\n", ["decision_hz", "0.1"]),          # 5e7 physics steps a tick
    ("[world]\nlockstep_deadline_s = 1e9\n", ["lockstep_deadline_s", "3600"]),
    ("[world]\nregion_size = 1000000000\n", ["region_size", "2000"]),
    ("[radio]\nrange_m = 1e300\n", ["radio.range_m", "magnitude at most 1e+06"]),
    ("[params]\nradius = 1e300\n", ["params.radius", "magnitude at most 1e+06"]),
    ("[[faults]]\nat = 1.0\nlatency_ms = -5.0\n", ["faults[0].latency_ms", "-1"]),
])
def test_out_of_range_numbers_in_a_scenario_file_are_rejected(tmp_path, body, needles):
    f = tmp_path / "s.toml"
    f.write_text('scenario = "swap"\n' + body)
    rejected(bad_run(tmp_path, "--scenario", str(f)), *needles)


def test_too_many_buildings_are_rejected_before_the_layout_is_drawn(tmp_path):
    f = tmp_path / "u.toml"
    f.write_text('scenario = "urban"\n[params]\nbuildings = 100000000\n')
    rejected(bad_run(tmp_path, "--scenario", str(f)), "params.buildings", "at most 10000")


# ------------------------------------------------------------- 16: output folders
def test_out_under_proc_is_rejected(tmp_path):
    r = run_hfgat("run", "--no-figures", "--out", "/proc/hfgat-x", timeout=90)
    rejected(r, "--out", "/proc/hfgat-x", "cannot create")
    assert not os.path.exists("/proc/hfgat-x")


def test_out_under_a_device_is_rejected():
    rejected(run_hfgat("run", "--no-figures", "--out", "/dev/null/x", timeout=90),
             "--out", "/dev/null is not a directory")


def test_out_that_is_an_existing_file_is_rejected_and_left_alone(tmp_path):
    f = tmp_path / "results"
    f.write_text("keep me")
    rejected(run_hfgat("run", "--no-figures", "--out", str(f), timeout=90), "--out", "not a directory")
    assert f.read_text() == "keep me"
    assert list(tmp_path.iterdir()) == [f]


def test_out_below_an_existing_file_is_rejected(tmp_path):
    f = tmp_path / "file"
    f.write_text("")
    rejected(run_hfgat("run", "--no-figures", "--out", str(f / "a" / "b"), timeout=90), "is not a directory")
    assert list(tmp_path.iterdir()) == [f]


# ------------------------------------------------------------- 17: checkpoints
def _shipped():
    return torch.load(SHIPPED, map_location="cpu", weights_only=True)


def _random_bytes(p):
    p.write_bytes(os.urandom(4096))


def _truncated(p):
    p.write_bytes(SHIPPED.read_bytes()[:5000])


def _wrong_structure(p):
    torch.save({"weights": [1, 2, 3]}, p)


def _wrong_shape(p):
    ck = _shipped()
    ck["state"]["local.temporal.weight_ih_l0"] = torch.zeros(96, 13)   # 13 features, not 12
    torch.save(ck, p)


def _huge_layers(p):
    ck = _shipped()
    ck["local"]["hidden"] = 10**9       # building it would need terabytes
    torch.save(ck, p)


def _nan_weights(p):
    ck = _shipped()
    ck["state"]["local.head.2.bias"] = torch.tensor([float("nan")])
    torch.save(ck, p)


def _policy_flag_not_a_bool(p):
    ck = _shipped()
    ck["policy"] = "yes"
    torch.save(ck, p)


def _policy_without_its_weights(p):
    ck = _shipped()
    ck["policy"] = True                 # says it has a policy head, holds none
    ck["state"] = {k: v for k, v in ck["state"].items() if not k.startswith("policy.")}
    torch.save(ck, p)


BAD_CHECKPOINTS = [
    (_random_bytes, "not a torch checkpoint"),
    (_truncated, "not a torch checkpoint"),
    (_wrong_structure, "no 'local' table"),
    (_wrong_shape, "size mismatch"),
    (_huge_layers, "local.hidden"),
    (_nan_weights, "nan or inf"),
    (_policy_flag_not_a_bool, "policy: expected true or false"),
    (_policy_without_its_weights, "not a usable model"),
]


@pytest.mark.parametrize("make,needle", BAD_CHECKPOINTS, ids=["random", "truncated", "structure", "shape", "huge",
                                                             "nan", "policy-flag", "policy-missing"])
def test_the_checkpoint_check_names_what_is_wrong_with_each_bad_file(tmp_path, make, needle):
    """The check the command line runs (in this process: each case costs a torch load, not a
    fresh interpreter); the next test runs the real command on a few of them."""
    from hfgat.errors import ConfigError
    from hfgat.options import check_checkpoint

    ck = tmp_path / "bad.pt"
    make(ck)
    with pytest.raises(ConfigError) as exc:
        check_checkpoint(ck)
    assert "\n" not in str(exc.value) and needle in str(exc.value) and "hfgat train" in str(exc.value)


@pytest.mark.parametrize("make,needle,fl", [
    (_random_bytes, "not a torch checkpoint", []),
    (_random_bytes, "not a torch checkpoint", ["--no-fl"]),     # every UAV died loading it; the launcher waited
    (_policy_without_its_weights, "not a usable model", ["--no-fl"]),
], ids=["random", "random-no-fl", "policy-missing-no-fl"])
def test_a_bad_checkpoint_is_rejected_before_anything_starts(tmp_path, make, needle, fl):
    ck = tmp_path / "bad.pt"
    make(ck)
    rejected(bad_run(tmp_path, "--checkpoint", str(ck), *fl), "--checkpoint", needle, "hfgat train")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.pt"]


# ------------------------------------------------------------- 18-20 and other numbers of hfgat run
@pytest.mark.parametrize("args,needles", [
    (["--privacy-epsilon", "nan"], ["--privacy-epsilon", "finite"]),            # 18
    (["--privacy-epsilon", "inf"], ["--privacy-epsilon", "finite"]),            # 19
    (["--privacy-budget", "nan"], ["--privacy-budget", "finite"]),              # 20
    (["--privacy-budget", "inf"], ["--privacy-budget", "finite"]),
    (["--uavs", "2001"], ["uavs", "at most 2000"]),                             # 21
    (["--routers", "100000"], ["--routers", "16"]),
    (["--seed", "9223372036854775808"], ["seed", "below 2**63"]),
    (["--duration", "100000"], ["duration", "86400"]),
    (["--trust-radius", "-0.1"], ["--trust-radius", "0 (none) to 100"]),
])
def test_bad_numbers_on_the_run_command_line_are_rejected(tmp_path, args, needles):
    rejected(bad_run(tmp_path, *args), *needles)


# ------------------------------------------------------------- the other commands
@pytest.mark.parametrize("args,needles", [
    (["bench", "consensus", "--gap", "nan"], ["--gap", "finite"]),
    (["bench", "consensus", "--gap", "inf"], ["--gap", "finite"]),
    (["bench", "scale", "--sizes", "10,3000"], ["--sizes", "1 to 2000"]),
    (["bench", "scale", "--sizes", "\u00b2"], ["--sizes"]),                      # isdigit, but not int()
    (["bench", "scale", "--duration", "-5"], ["duration"]),
    (["bench", "realtime", "--scenario", "nosuch"], ["unknown scenario"]),
    (["bench", "layers", "--ticks", "0"], ["--ticks"]),
    (["bench", "avoidance", "--seeds", "99999999999999999999"], ["--seeds"]),
    (["bench", "avoidance", "--planar-uavs", "0"], ["--planar-uavs"]),
    (["bench", "orca-sweep", "--margins", "0.5,x"], ["--margins", "numbers"]),
    (["bench", "policy", "--cells", "swap"], ["--cells", "swap:30"]),
    (["bench", "policy", "--cells", "nosuch:30"], ["unknown scenario"]),
    (["bench", "policy", "--stacks", "hfgat,magic"], ["--stacks", "geometric"]),
    (["bench", "policy", "--stacks", "hfgat+fl+signflip/median"], ["--stacks", "trimmed-mean, fedavg"]),
    (["bench", "policy", "--stacks", "hfgat+fl+dp=static:-1"], ["--stacks", "hfgat+fl+dp=static:EPS|off"]),
    (["bench", "probe", "--out", "/nonexistent-folder"], ["--out", "policy-runs"]),
    (["bench", "policy", "--summarize-only", "--cells", "swap:6"], ["--summarize-only", "missing 20"]),
    (["bench", "decision", "--cells", "swap:x"], ["--cells", "swap:30"]),
    (["bench", "decision", "--seed", "-3"], ["--seed"]),
    (["bench", "orca-sweep", "--horizons", "0"], ["--horizons", "(0, 30]"]),
    (["bench", "weight-sweep", "--weights", "4,-1"], ["--weights", "(0, 100]"]),
    (["bench", "weight-sweep", "--seeds", "3,x"], ["--seeds"]),
    (["bench", "weight-sweep", "--cells", "swap:x"], ["--cells", "scenario:uavs"]),
    (["bench", "weight-sweep", "--cells", "swap:100000"], ["uavs"]),
    (["bench", "fear-sweep", "--shifts", "1,x"], ["--shifts"]),
    (["bench", "fear-sweep", "--shifts", "0,50"], ["--shifts", "[-10, 10]"]),
    (["bench", "fear-sweep", "--cells", "crossing:y"], ["--cells", "swap:30"]),
    (["bench", "fear-sweep", "--danger-gate-m", "0"], ["--danger-gate-m", "(0, 100]"]),
    (["bench", "fear-sweep", "--radius", "0"], ["--radius", "(0, 100]"]),
    (["bench", "fear-sweep", "--radius", "0.08", "--shifts", "0,1"], ["--radius", "--shifts"]),
    (["bench", "policy", "--stacks", "hfgat+trust=0.1"], ["--stacks", "+trust=R"]),
    (["bench", "policy", "--stacks", "hfgat+fl+trust=x"], ["--stacks", "+trust=R"]),
    (["bench", "orca-sweep", "--seeds", "-1"], ["--seeds"]),
    (["bench", "federated", "--fl-pos-weight", "0"], ["--fl-pos-weight"]),
    (["bench", "federated", "--byzantine", "60"], ["--byzantine"]),
    (["bench", "federated", "--uavs", "5000"], ["at most 2000"]),
])
def test_bad_bench_numbers_are_rejected_before_the_output_folder(tmp_path, args, needles):
    out = tmp_path / "out"
    rejected(run_hfgat(*args, "--out", str(out), timeout=90), *needles)
    assert not out.exists()


def test_a_bad_bench_checkpoint_is_rejected(tmp_path):
    ck = tmp_path / "bad.pt"
    _random_bytes(ck)
    out = tmp_path / "out"
    rejected(run_hfgat("bench", "layers", "--checkpoint", str(ck), "--out", str(out), timeout=90),
             "--checkpoint", "not a torch checkpoint")
    assert not out.exists()


@pytest.mark.parametrize("extra,needles", [
    (["--gossip-ms", "nan"], ["--gossip-ms", "finite"]),
    (["--busy-gossip-ms", "inf"], ["--busy-gossip-ms", "finite"]),
    (["--relay-stall-ms", "nan"], ["--relay-stall-ms", "finite"]),
    (["--relay-stall-ms", "1e300"], ["--relay-stall-ms", "milliseconds"]),
    (["--seed", "-1"], ["--seed"]),
])
def test_bad_ledger_peer_numbers_are_rejected(extra, needles):
    rejected(run_hfgat("ledger-peer", "--run", "abcd", "--connect", "tcp/127.0.0.1:9", "--index", "0",
                       "--peers", "4", *extra, timeout=60), *needles)


def test_ledger_peer_out_that_cannot_be_made_is_rejected():
    rejected(run_hfgat("ledger-peer", "--run", "abcd", "--connect", "tcp/127.0.0.1:9", "--index", "0",
                       "--peers", "4", "--out", "/dev/null/x", timeout=60), "--out")


def test_ledger_keys_into_an_existing_file_is_rejected(tmp_path):
    f = tmp_path / "keys"
    f.write_text("")
    rejected(run_hfgat("ledger-keys", "--peers", "4", "--out", str(f), timeout=60), "--out", "not a directory")


@pytest.mark.parametrize("args,needles", [
    (["--out", "/proc/hfgat-train"], ["--out", "cannot create"]),
    (["--checkpoint", "{tmp}/missing/dir/x.pt"], ["--checkpoint", "not a directory"]),
])
def test_train_rejects_places_it_cannot_write_before_training(tmp_path, args, needles):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    t0 = time.monotonic()
    rejected(run_hfgat("train", "--budget", "tiny", *args, timeout=90), *needles)
    assert time.monotonic() - t0 < QUICK_S
    assert not (tmp_path / "out").exists()


def test_audit_does_not_read_a_fifo(tmp_path):
    f = tmp_path / "record.json"
    os.mkfifo(f)
    keys = tmp_path / "peers.json"
    keys.write_text("[]")
    rejected(run_hfgat("audit", "verify", str(f), "--peers", str(keys), timeout=60), "not a regular file")


@pytest.mark.parametrize("opts", [["--members"], ["--uav-keys"], ["--authority-keys"], ["--key-file", "--members"]])
def test_ledger_peer_key_files_that_are_fifos_or_huge_are_rejected(tmp_path, opts):
    """A key file named on the command line is read only if it is a regular file of at
    most a few MiB (a FIFO blocked the peer for ever; a huge file was read whole)."""
    fifo = tmp_path / "keys.fifo"
    os.mkfifo(fifo)
    huge = tmp_path / "keys.json"
    huge.write_bytes(b" " * (5 << 20))
    base = ("ledger-peer", "--run", "abcd", "--connect", "tcp/127.0.0.1:9", "--index", "0", "--peers", "4")
    t0 = time.monotonic()
    for path, needle in ((fifo, "not a regular file"), (huge, "more than a key file's")):
        rejected(run_hfgat(*base, *(x for o in opts for x in (o, str(path))), timeout=60), needle)
    assert time.monotonic() - t0 < 2 * QUICK_S


def test_only_the_unchanged_shipped_checkpoint_skips_the_deep_check(tmp_path):
    """The shipped checkpoint's SHA-256 beside it matches it (so runs need not load torch to
    check it); a copy elsewhere, or a changed file, is checked in full."""
    import hashlib
    import shutil

    from agents import DEFAULT_CHECKPOINT
    from hfgat.options import _is_shipped

    recorded = DEFAULT_CHECKPOINT.with_name("hfgat.pt.sha256").read_text().split()[0]
    assert recorded == hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    assert _is_shipped(DEFAULT_CHECKPOINT)
    copy = tmp_path / "hfgat.pt"
    shutil.copy(DEFAULT_CHECKPOINT, copy)
    assert not _is_shipped(copy)


@pytest.mark.parametrize("radius,needles", [(-0.5, ["trust_radius", "0 (none) to 100"]),
                                            ("far", ["trust_radius"])])
def test_a_server_config_with_a_bad_trust_radius_is_rejected_before_the_server_starts(tmp_path, radius, needles):
    """A regional server started by hand (``python -m regional_server --config``) checks
    its trust radius, as ``hfgat run --trust-radius`` does, before it opens a session."""
    import json
    import subprocess
    import sys

    cfg = tmp_path / "region.json"
    cfg.write_text(json.dumps({"run": "r", "connect": ["tcp/127.0.0.1:9"], "region": 0, "index": 0, "members": [0, 1],
                               "theta0": [0.0, 0.0], "out": str(tmp_path / "out"), "trust_radius": radius}))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "regional_server", "--config", str(cfg)], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert time.monotonic() - t0 < QUICK_S
    rejected(r, *needles)
    assert not (tmp_path / "out").exists()
