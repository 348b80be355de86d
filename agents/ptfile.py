"""A model checkpoint's contents read without torch: its tensors as numpy arrays.

A process that needs only a few of a checkpoint's numbers (the launcher, which gives the
regional servers the federated part's starting weights) would otherwise import torch for
them, about 2 s of a run's start here. The file is torch's zip format: ``data.pkl``
pickles the object, and each tensor's storage is a raw little-endian file beside it. Like
``torch.load(weights_only=True)``, the unpickler builds only plain containers and
tensors, and refuses anything else.
"""

from __future__ import annotations

import collections
import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

_DTYPES = {"HalfStorage": np.float16, "FloatStorage": np.float32, "DoubleStorage": np.float64,
           "LongStorage": np.int64, "IntStorage": np.int32, "ShortStorage": np.int16, "CharStorage": np.int8,
           "ByteStorage": np.uint8, "BoolStorage": np.bool_}


class CheckpointError(ValueError):
    """The file is not a checkpoint of plain tensors in torch's zip format."""


class _StorageType:
    def __init__(self, name: str) -> None:
        self.dtype = np.dtype(_DTYPES[name])


def _rebuild_tensor(storage, offset, size, stride, requires_grad=False, hooks=None, metadata=None):  # noqa: ARG001
    """torch._utils._rebuild_tensor_v2 for a numpy storage: the strided view, copied."""
    if not isinstance(storage, np.ndarray) or not all(isinstance(v, int) and v >= 0 for v in (offset, *size, *stride)) \
            or len(size) != len(stride):
        raise CheckpointError("a tensor with a malformed storage, offset, size or stride")
    last = offset + sum((n - 1) * s for n, s in zip(size, stride)) if all(size) else offset - 1
    if last >= storage.size:
        raise CheckpointError(f"a tensor reaches element {last} of a storage of {storage.size}")
    view = np.lib.stride_tricks.as_strided(storage[offset:], shape=tuple(size),
                                           strides=tuple(s * storage.itemsize for s in stride))
    return view.copy()


class _Unpickler(pickle.Unpickler):
    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(io.BytesIO(data))
        self.archive, self.prefix = archive, prefix

    def find_class(self, module: str, name: str):
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if module == "torch" and name in _DTYPES:
            return _StorageType(name)
        raise CheckpointError(f"{module}.{name}: not a plain tensor (only tensors and containers are read)")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage" and isinstance(pid[1], _StorageType)):
            raise CheckpointError(f"an unknown persistent id {str(pid)[:80]}")
        _, stype, key, _, numel = pid
        try:
            raw = self.archive.read(f"{self.prefix}data/{key}")
        except KeyError:
            raise CheckpointError(f"storage {key!r} is missing") from None
        arr = np.frombuffer(raw, dtype=stype.dtype.newbyteorder("<"))
        if arr.size != numel:
            raise CheckpointError(f"storage {key!r} holds {arr.size} elements, not {numel}")
        return arr


def read_checkpoint(path: str | Path) -> dict:
    """The object a checkpoint holds, each tensor a numpy array of its dtype.
    CheckpointError if the file is not a plain-tensor checkpoint in torch's zip format."""
    try:
        with zipfile.ZipFile(path) as z:
            pkl = [n for n in z.namelist() if n.count("/") == 1 and n.endswith("/data.pkl")]
            if len(pkl) != 1:
                raise CheckpointError(f"{path}: no single data.pkl (not torch's zip format)")
            prefix = pkl[0][: -len("data.pkl")]
            order = z.read(prefix + "byteorder").decode() if prefix + "byteorder" in z.namelist() else "little"
            if order != "little":
                raise CheckpointError(f"{path}: byte order {order!r} (only little-endian is read)")
            obj = _Unpickler(z.read(pkl[0]), z, prefix).load()
    except CheckpointError:
        raise
    except (zipfile.BadZipFile, pickle.UnpicklingError, EOFError, TypeError, AttributeError, ValueError, KeyError,
            IndexError) as exc:        # a storage of an odd byte count, a truncated pickle, ...
        raise CheckpointError(f"{path}: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: holds a {type(obj).__name__}, not a dict")
    return obj
