"""Checkpoints read without torch (agents.ptfile), against torch.load on real files."""

import pickle
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from agents import DEFAULT_CHECKPOINT
from agents.ptfile import CheckpointError, read_checkpoint
from conftest import ROOT


def _same(ours, theirs):
    """ours (numpy arrays in containers) equals theirs (tensors), dtype and bits."""
    if isinstance(theirs, torch.Tensor):
        ref = theirs.numpy()
        assert isinstance(ours, np.ndarray) and ours.dtype == ref.dtype and ours.shape == ref.shape
        assert ours.tobytes() == ref.tobytes()
    elif isinstance(theirs, dict):
        assert list(ours) == list(theirs)
        for k in theirs:
            _same(ours[k], theirs[k])
    elif isinstance(theirs, (list, tuple)):
        assert type(ours) is type(theirs) and len(ours) == len(theirs)
        for a, b in zip(ours, theirs):
            _same(a, b)
    else:
        assert ours == theirs


def test_the_shipped_checkpoint_reads_as_torch_reads_it():
    _same(read_checkpoint(DEFAULT_CHECKPOINT), torch.load(DEFAULT_CHECKPOINT, weights_only=True))


def test_views_offsets_and_every_dtype_read_as_torch_reads_them(tmp_path):
    base = torch.arange(60, dtype=torch.float32).reshape(5, 12)
    obj = {"t": base.t(), "slice": base[1:, 3:7], "scalar": torch.tensor(2.5, dtype=torch.float64),
           "empty": torch.zeros(0, 3), "half": torch.randn(4, 4).half(), "long": torch.arange(7),
           "int": torch.arange(3, dtype=torch.int32), "bool": torch.tensor([True, False]),
           "byte": torch.arange(5, dtype=torch.uint8), "nested": [torch.ones(2), (torch.zeros(1), 3)], "meta": {"a": 1}}
    path = tmp_path / "c.pt"
    torch.save(obj, path)
    _same(read_checkpoint(path), torch.load(path, weights_only=True))


def test_the_regional_servers_start_from_the_weights_torch_loads_without_loading_torch(tmp_path):
    from agents.tgat import HFGATModel, TGATConfig

    from hfgat.roles import initial_head

    for policy in (True, False):
        model = HFGATModel(TGATConfig(), TGATConfig(), policy=policy)
        path = tmp_path / f"m{policy}.pt"
        model.save(path, {"seed": 1})
        loaded, _ = HFGATModel.load(path)
        head = loaded.policy.danger[-1] if policy else loaded.local.head[-1]
        assert initial_head(str(path)) == [float(v) for v in list(head.weight.detach().ravel())
                                           + list(head.bias.detach().ravel())]
    code = "import sys\nfrom hfgat.roles import initial_head\nassert len(initial_head('')) > 0\nprint('torch' in sys.modules)"
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "False", p.stderr[-2000:]


class _Evil:
    def __reduce__(self):
        return (print, ("pwned",))


@pytest.mark.parametrize("make", ["global", "not-zip", "storage-out-of-range", "missing-storage", "odd-bytes",
                                  "truncated-pickle"])
def test_anything_but_plain_tensors_is_refused(tmp_path, make):
    path = tmp_path / "bad.pt"
    if make == "not-zip":
        path.write_bytes(b"\x80\x04not a checkpoint")
    else:
        torch.save({"w": torch.ones(4)}, path)
        with zipfile.ZipFile(path) as z:
            items = {n: z.read(n) for n in z.namelist()}
        pkl = next(n for n in items if n.endswith("/data.pkl"))
        storage = next(n for n in items if "/data/" in n)
        if make == "global":
            items[pkl] = pickle.dumps({"w": _Evil()})
        elif make == "storage-out-of-range":
            items[storage] = items[storage][:8]
        elif make == "odd-bytes":
            items[storage] = items[storage][:7]             # not a whole number of float32s
        elif make == "truncated-pickle":
            items[pkl] = items[pkl][: len(items[pkl]) // 2]
        else:
            del items[storage]
        with zipfile.ZipFile(path, "w") as z:
            for n, data in items.items():
                z.writestr(n, data)
    with pytest.raises(CheckpointError):
        read_checkpoint(path)


def test_what_the_uavs_fork_server_preloads_pulls_in_no_scipy():
    """scipy.spatial and scipy.stats were preloaded for every UAV though none used them:
    1.3 s of the 4.2 s every run's start waits for."""
    code = ("import importlib, sys\nfrom agents.server import PRELOAD\nfor m in PRELOAD:\n    importlib.import_module(m)\n"
            "from agents import attacks\nattacks.alie_z(30, 9)\nprint(sorted(k for k in sys.modules if k.startswith('scipy'))[:3])")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "[]", (p.stdout, p.stderr[-2000:])
