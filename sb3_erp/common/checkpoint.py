"""Checkpoints that survive a kill, and a clean stop on SIGINT / SIGTERM.

Two file kinds: SB3 model archives (``atomic_save``: best and final models, which users load
with ``MultiTaskPPO.load``) and run checkpoints (``write_checkpoint``: what
``MultiTaskPPO.save_checkpoint`` writes after every iteration). A checkpoint holds the same
attributes, parameters and run state as an SB3 archive, as one checksummed pickle: writing
one takes a few milliseconds where SB3's format (JSON with the repr of every array, one
``torch.save`` per state dict) takes about 15, which at one checkpoint per iteration was a tenth
of a run.
"""

from __future__ import annotations

import errno
import io
import os
import pickle
import struct
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import torch as th


class CheckpointError(ValueError):
    """A checkpoint or model file that cannot be used: missing, truncated, corrupt or foreign."""


def atomic_save(model: Any, path: str | Path) -> None:
    """Save ``model`` to ``path`` so that a kill at any moment leaves either the old file or the new.

    The model is serialised in memory, written to a temporary file beside ``path``, flushed to
    disk and renamed over ``path`` (``os.replace`` is atomic on POSIX and Windows).

    :param model: an SB3 model (``save`` accepts a file object).
    :param path: the checkpoint file.
    """
    buffer = io.BytesIO()
    model.save(buffer)
    _atomic_write(path, [buffer.getvalue()])


class DiskFullError(OSError):
    """A file could not be written for lack of space (or quota); the file it was to replace is intact."""


def _atomic_write(path: str | Path, chunks: Iterable[bytes]) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            for chunk in chunks:
                f.write(chunk)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            kept = "the previous one is intact" if path.exists() else "nothing was written"
            raise DiskFullError(exc.errno, f"no space left to write {path} ({kept}): free some space") from None
        raise


_MAGIC = b"sb3-erp ckpt"
CHECKPOINT_FORMAT = 1
# magic, format version, payload length, CRC-32 of the payload
_HEADER = struct.Struct("<12sIQI")


def write_checkpoint(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (as :func:`atomic_save`), with a header and a checksum.

    Plain pickle is tried first (several times faster than cloudpickle on numpy scalars);
    cloudpickle, which SB3 uses too, takes what plain pickle cannot, e.g. a schedule that is a
    closure (rl-zoo3's ``lin_`` schedules).

    :param path: the checkpoint file.
    :param state: picklable objects; torch tensors should be converted with :func:`to_arrays`.
    """
    try:
        payload = pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, AttributeError, TypeError):
        payload = cloudpickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
    header = _HEADER.pack(_MAGIC, CHECKPOINT_FORMAT, len(payload), zlib.crc32(payload))
    _atomic_write(path, [header, payload])


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read what :func:`write_checkpoint` wrote; :class:`CheckpointError` naming ``path`` if the
    file is missing, truncated, altered or not a checkpoint.

    Checkpoints hold pickles: read only files from a trusted source.

    :param path: the checkpoint file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    raw = path.read_bytes()
    if len(raw) < _HEADER.size or not raw.startswith(_MAGIC):
        raise CheckpointError(f"{path}: not an sb3-erp checkpoint (truncated or foreign file?)")
    _, version, length, crc = _HEADER.unpack_from(raw)
    if version != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {version}, this sb3-erp reads format {CHECKPOINT_FORMAT}")
    payload = memoryview(raw)[_HEADER.size :]
    if len(payload) != length:
        raise CheckpointError(f"{path}: truncated checkpoint ({len(payload)} of {length} bytes)")
    if zlib.crc32(payload) != crc:
        raise CheckpointError(f"{path}: corrupt checkpoint (CRC mismatch)")
    try:
        state = pickle.loads(payload)
    except Exception as exc:  # a damaged pickle can raise almost anything
        raise CheckpointError(f"{path}: checkpoint does not unpickle: {exc!r}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not an sb3-erp checkpoint (payload is a {type(state).__name__})")
    return state


def to_arrays(obj: Any) -> Any:
    """``obj`` with every torch tensor in its dicts, lists and tuples replaced by a numpy copy
    (numpy arrays pickle many times faster than tensors)."""
    if isinstance(obj, th.Tensor):
        return obj.detach().cpu().numpy().copy()
    if isinstance(obj, dict):
        return {key: to_arrays(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_arrays(value) for value in obj)
    return obj


def to_tensors(obj: Any) -> Any:
    """The inverse of :func:`to_arrays` for state dicts (which hold no numpy arrays of their own)."""
    if isinstance(obj, np.ndarray):
        return th.from_numpy(obj)
    if isinstance(obj, dict):
        return {key: to_tensors(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_tensors(value) for value in obj)
    return obj


def check_model_file(path: str | Path) -> None:
    """Raise :class:`CheckpointError` unless ``path`` is a complete SB3 model archive.

    SB3's loader would otherwise fail deep inside ``zipfile`` or ``torch.load`` (or, for a file
    cut inside a member, load partly): a zip's CRCs tell a truncated or altered file up front.

    :param path: the model or checkpoint file.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such model file")
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        with open(path, "rb") as f:
            if f.read(len(_MAGIC)) == _MAGIC:
                raise CheckpointError(
                    f"{path}: a run checkpoint, not a model archive: load it with MultiTaskPPO.load_checkpoint"
                ) from None
        raise CheckpointError(f"{path}: not a readable model archive (truncated or corrupt?): {exc}") from None
    if bad is not None:
        raise CheckpointError(f"{path}: corrupt member {bad!r} (CRC mismatch)")
    missing = {"data", "policy.pth", "policy.optimizer.pth"} - names
    if missing:
        raise CheckpointError(f"{path}: not an SB3 model archive, missing {sorted(missing)}")
