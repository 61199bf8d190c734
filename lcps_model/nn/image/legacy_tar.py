"""Read a state dict saved in torch's legacy .tar format (torch 0.1), without running its pickles.

The torchvision model zoo's first ImageNet ResNet-18, ``resnet18-5c106cde.pth`` (the file the
official LCPS code loads), is in this format, which ``torch.load(weights_only=True)`` refuses. The
format is a tar archive of three members:

- ``storages``: a pickled count, then per storage a pickled ``(key, location, storage_type)`` and
  the raw data (int64 element count, then the little-endian elements), then a pickled list of
  storage views ``(key, storage_key, offset, count)``;
- ``tensors``: a pickled count, then per tensor a pickled ``(key, storage_key, tensor_type)`` and
  int32 ndim, 4 padding bytes, int64 sizes, int64 strides and the int64 storage offset;
- ``pickle``: the state dict (an ``OrderedDict``), each tensor a persistent id naming its key.

Only ``collections.OrderedDict`` and torch storage / tensor type names are accepted as pickle
globals, so a file holding anything else (a pickled module, code) is refused, never executed.
"""

from __future__ import annotations

import io
import pickle
import struct
import tarfile
from collections import OrderedDict
from pathlib import Path
from typing import Any, BinaryIO

import torch
from torch import Tensor

_DTYPES: dict[str, torch.dtype] = {
    "FloatStorage": torch.float32, "DoubleStorage": torch.float64, "HalfStorage": torch.float16,
    "LongStorage": torch.int64, "IntStorage": torch.int32, "ShortStorage": torch.int16,
    "CharStorage": torch.int8, "ByteStorage": torch.uint8,
}
_TENSOR_TYPES = {name.replace("Storage", "Tensor") for name in _DTYPES}
_MEMBERS = ("storages", "tensors", "pickle")


class _StorageType:
    """Stands in for ``torch.<X>Storage`` while unpickling: it carries the dtype only."""

    def __init__(self, name: str):
        self.name, self.dtype = name, _DTYPES[name]


class _Restricted(pickle.Unpickler):
    """Unpickler that resolves only ``OrderedDict`` and torch storage / tensor type names."""

    def __init__(self, file: BinaryIO, where: str, tensors: dict[str, Tensor] | None = None):
        super().__init__(file, encoding="utf-8")  # as torch.load reads Python 2 pickles
        self.where, self.tensors = where, tensors

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) == ("collections", "OrderedDict"):
            return OrderedDict
        if module == "torch" and name in _DTYPES:
            return _StorageType(name)
        if module == "torch" and name in _TENSOR_TYPES:
            return name
        raise pickle.UnpicklingError(f"{self.where}: the legacy .tar file refers to {module}.{name}; a state "
                                     "dict of tensors refers only to OrderedDict and torch storage types")

    def persistent_load(self, pid: Any) -> Any:
        if self.tensors is None or isinstance(pid, tuple) or str(pid) not in self.tensors:
            raise pickle.UnpicklingError(f"{self.where}: persistent id {pid!r} is not one of the file's tensors "
                                         "(a pickled module rather than a state dict?)")
        return self.tensors[str(pid)]


def _unpickle(f: BinaryIO, where: str) -> Any:
    return _Restricted(f, where).load()


def _storages(data: bytes, where: str) -> dict[str, Tensor]:
    f = io.BytesIO(data)
    storages: dict[str, Tensor] = {}
    for _ in range(int(_unpickle(f, where))):
        key, _location, storage_type = _unpickle(f, where)
        if not isinstance(storage_type, _StorageType):
            raise ValueError(f"{where}: storage {key!r} has no torch storage type")
        (count,) = struct.unpack("<q", f.read(8))
        size = count * torch.empty((), dtype=storage_type.dtype).element_size()
        raw = f.read(size)
        if len(raw) != size:
            raise ValueError(f"{where}: storage {key!r} is cut short ({len(raw)} of {size} bytes)")
        storages[str(key)] = torch.frombuffer(bytearray(raw), dtype=storage_type.dtype) if size else \
            torch.empty(0, dtype=storage_type.dtype)
    for view_key, root_key, offset, count in _unpickle(f, where):
        root = storages.get(str(root_key))
        if root is None or offset < 0 or offset + count > root.numel():
            raise ValueError(f"{where}: storage view {view_key!r} lies outside its storage {root_key!r}")
        storages[str(view_key)] = root[offset:offset + count]
    return storages


def _tensors(data: bytes, storages: dict[str, Tensor], where: str) -> dict[str, Tensor]:
    f = io.BytesIO(data)
    tensors: dict[str, Tensor] = {}
    for _ in range(int(_unpickle(f, where))):
        key, storage_key, _tensor_type = _unpickle(f, where)
        storage = storages.get(str(storage_key))
        if storage is None:
            raise ValueError(f"{where}: tensor {key!r} refers to a storage {storage_key!r} the file does not hold")
        (ndim,) = struct.unpack("<i", f.read(4))
        f.read(4)  # the format stored ndim in 8 bytes
        sizes = struct.unpack(f"<{ndim}q", f.read(8 * ndim))
        strides = struct.unpack(f"<{ndim}q", f.read(8 * ndim))
        (offset,) = struct.unpack("<q", f.read(8))
        extent = offset + sum((s - 1) * st for s, st in zip(sizes, strides)) + 1 if all(sizes) else 0
        if offset < 0 or extent > storage.numel():
            raise ValueError(f"{where}: tensor {key!r} of size {sizes} reaches past its storage")
        tensors[str(key)] = torch.as_strided(storage, sizes, strides, offset).clone()
    return tensors


def is_legacy_tar(path: str | Path) -> bool:
    """True when ``path`` is a tar archive holding torch's legacy members (storages, tensors, pickle)."""
    if not tarfile.is_tarfile(path):
        return False
    with tarfile.open(path, mode="r:") as tar:
        return set(_MEMBERS) <= set(tar.getnames())


def load_legacy_tar_state_dict(path: str | Path) -> dict[str, Tensor]:
    """The state dict of a legacy .tar torch file, read without executing its pickles.

    Args:
        path: a file written by torch 0.1's ``torch.save`` (``is_legacy_tar(path)``).

    Returns:
        ``{name: tensor}`` in the file's order, CPU tensors that own their memory.

    Raises:
        ValueError: when a member is missing, cut short, refers to a pickle global other than
            ``OrderedDict`` and torch storage types, or the object is not a ``{name: tensor}`` mapping.
    """
    where = str(path)
    try:
        with tarfile.open(path, mode="r:") as tar:
            members = {name: tar.extractfile(name) for name in _MEMBERS}
            data = {name: m.read() for name, m in members.items() if m is not None}
        if set(data) != set(_MEMBERS):
            raise ValueError(f"{where}: a legacy .tar torch file needs the members {_MEMBERS}")
        tensors = _tensors(data["tensors"], _storages(data["storages"], where), where)
        state = _Restricted(io.BytesIO(data["pickle"]), where, tensors).load()
    except (KeyError, struct.error, tarfile.TarError, pickle.UnpicklingError, EOFError) as exc:
        raise ValueError(f"{where}: not a readable legacy .tar torch file ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, Tensor) for k, v in state.items()):
        raise ValueError(f"{where}: the legacy .tar file holds a {type(state).__name__}, not a {{name: tensor}} "
                         "state dict")
    return dict(state)
