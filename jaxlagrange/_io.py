"""Trajectory files: ``.npz`` archives of plain arrays and strings, readable with ``allow_pickle=False``.

Layout of a file written by ``save_trajectory``:

- ``t (S,)``, ``q (..., S, n)``, ``qdot (..., S, n)``, and ``multipliers (..., S, m)`` only when constrained;
- ``ok (...)`` and ``failed_at (...)``, the run's failure report (``Trajectory.ok``), when the trajectory has one;
- ``metadata``: a JSON string holding every scalar, string, list or dict given as metadata;
- ``meta.<key>``: one array per array-valued metadata entry (kept as arrays so dtype and values survive exactly).

Any tool that reads ``.npz`` can open it: ``np.load(path)["q"]``, ``json.loads(str(np.load(path)["metadata"]))``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import zipfile
import zlib
from collections.abc import Callable
from typing import Any, BinaryIO

import numpy as np

from ._trajectory import Trajectory

_FIELDS = ("t", "q", "qdot", "multipliers", "ok", "failed_at")
_META_ARRAY = "meta."
FORMAT_VERSION = 1


def _jsonable(key: str, value: Any) -> Any:
    """Metadata value as plain JSON (numbers, strings, bools, None, lists, dicts with string keys)."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    if isinstance(value, np.generic) or (hasattr(value, "shape") and np.ndim(value) == 0):
        return np.asarray(value).item()
    if isinstance(value, dict):
        return {str(k): _jsonable(f"{key}.{k}", v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(key, v) for v in value]
    raise ValueError(
        f"metadata {key!r} has type {type(value).__name__}: use numbers, strings, bools, lists, dicts or arrays"
    )


def save_trajectory(path: str | os.PathLike, traj: Trajectory, **metadata: Any) -> None:
    """Write ``traj`` and ``metadata`` to the ``.npz`` file ``path`` (the name is used as given).

    Array-valued metadata (``ndim ≥ 1``) is stored as arrays ``meta.<key>``; everything else goes into one JSON
    string. The write is atomic: a temporary file in the same directory is renamed over ``path`` with
    ``os.replace``, so readers never see a half-written file.
    """
    if not isinstance(traj, Trajectory):
        raise ValueError(f"save_trajectory needs a jl.Trajectory, got {type(traj).__name__}")  # noqa: TRY004
    arrays: dict[str, np.ndarray] = {}
    for name in _FIELDS:
        value = getattr(traj, name)
        if value is not None:
            arrays[name] = np.asarray(value)
    plain: dict[str, Any] = {}
    for key, value in metadata.items():
        if not (hasattr(value, "shape") and hasattr(value, "dtype") and np.ndim(value) >= 1):
            plain[key] = _jsonable(key, value)
            continue
        arr = np.asarray(value)
        if arr.dtype == object:
            raise ValueError(f"metadata {key!r} is an object array, which cannot be read without pickle")
        arrays[_META_ARRAY + key] = arr
    arrays["metadata"] = np.asarray(json.dumps({"format": FORMAT_VERSION, "metadata": plain}, allow_nan=True))

    atomic_write(path, lambda f: np.savez(f, **arrays))


# Named temporary files of writes in progress (the mkstemp route only), so that a signal handler about to end the
# process can remove them: see discard_partial_writes.
_PENDING: set[str] = set()


def discard_partial_writes() -> None:
    """Remove the named temporary files of the writes in progress. For a signal handler that ends the process with
    ``os._exit`` (no ``finally`` runs): the anonymous ``O_TMPFILE`` route leaves nothing to remove."""
    for tmp in list(_PENDING):
        with contextlib.suppress(OSError):
            os.remove(tmp)


def check_writable(path: str | os.PathLike) -> None:
    """``ValueError`` unless a file can be written at ``path``: its folder exists and is writable, and ``path``
    itself is not a folder. Callers run it before any long work, so a typo costs nothing."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise ValueError(f"cannot write {path!r}: it is a folder")
    if not os.path.exists(directory):
        raise ValueError(f"cannot write {path!r}: the folder {os.path.dirname(path) or directory!r} does not exist")
    if not os.path.isdir(directory):
        raise ValueError(f"cannot write {path!r}: {os.path.dirname(path)!r} is not a folder")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise ValueError(f"cannot write {path!r}: no permission to create files in {directory!r}")


def _write_unnamed(directory: str, tmp: str, write: Callable[[BinaryIO], None]) -> bool:
    """Write through an ``O_TMPFILE`` file of ``directory`` (no name while written), then link it as ``tmp``.
    False, having written nothing visible, where the system offers no such file (not Linux, NFS, no /proc)."""
    if not (hasattr(os, "O_TMPFILE") and os.path.isdir("/proc/self/fd")):
        return False
    try:
        fd = os.open(directory, os.O_TMPFILE | os.O_WRONLY, 0o666)  # the umask applies, as for any new file
    except OSError:
        return False
    with os.fdopen(fd, "wb") as f:
        write(f)
        f.flush()
        _PENDING.add(tmp)
        try:
            os.link(f"/proc/self/fd/{fd}", tmp, follow_symlinks=True)
        except OSError:  # linking refused (a hardened /proc)
            _PENDING.discard(tmp)
            return False
    return True


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(f)`` on a temporary file in the directory of ``path``, then rename it over ``path``.

    Readers see the old file or the new one, never a partial one. On Linux the temporary file has no name while it
    is written (``O_TMPFILE``), so a process killed mid-write, even by SIGKILL, leaves nothing behind; the name
    ``.tmp-*`` exists only between ``link`` and ``rename``. Elsewhere it is a hidden ``.tmp-*`` file from the start.
    Either is removed on any exception, and by ``discard_partial_writes``. The new file gets the usual permissions
    (``0o666`` less the umask), not ``mkstemp``'s private ``0o600``.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    suffix = os.path.splitext(path)[1]
    tmp = os.path.join(directory, f".tmp-{secrets.token_hex(8)}{suffix}")
    try:
        if not _write_unnamed(directory, tmp, write):
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            _PENDING.add(tmp)
            with os.fdopen(fd, "wb") as f:
                write(f)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise
    finally:
        _PENDING.discard(tmp)


# A member may unpack to at most this many times its packed size once the archive is over _PLAIN_BYTES: np.savez
# (save_trajectory) stores arrays as they are, np.savez_compressed shrinks float data a few times, and only a
# crafted file (a 3 MB archive of 3.3 GB of zeros) goes beyond.
_MAX_RATIO = 100
_PLAIN_BYTES = 256 * 2**20


class _Refused(ValueError):
    """An archive refused by its headers (``_check_unpacked_size``): its message is already the whole story."""


def _check_unpacked_size(path: str, what: str) -> None:
    """Refuse an archive whose arrays would take more memory than is sensible, from the zip headers and each
    member's ``.npy`` header alone (nothing is unpacked): the sizes the headers declare, and the size each array's
    shape implies, which np.load would allocate before reading a byte of data."""
    from ._checks import memory_limit

    total = packed = 0
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            total, packed = total + info.file_size, packed + info.compress_size
            if not info.filename.endswith(".npy"):
                continue
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                read_header = (
                    np.lib.format.read_array_header_1_0 if version == (1, 0) else (np.lib.format.read_array_header_2_0)
                )
                shape, _, dtype = read_header(member)
            claimed = math.prod(shape) * dtype.itemsize
            if claimed > info.file_size:
                raise _Refused(
                    f"cannot read {what} {path!r}: truncated or corrupted ({info.filename} declares "
                    f"{claimed} bytes of data and holds {info.file_size})"
                )
    limit = memory_limit()
    if total > limit or (total > _PLAIN_BYTES and total > _MAX_RATIO * max(packed, 1)):
        raise _Refused(
            f"cannot read {what} {path!r}: its arrays unpack to {total / 2**20:.0f} MiB from {packed / 2**20:.1f} MiB"
            f" in the file (at most {_MAX_RATIO}× beyond {_PLAIN_BYTES // 2**20} MiB, and at most "
            f"{limit / 2**30:.1f} GiB, half the memory), which no trajectory written by jl.save_trajectory does"
        )


def read_arrays(path: str | os.PathLike, what: str = "trajectory file") -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` archive ``path``, read without pickle.

    Raises one ``ValueError`` naming the file (and ``what`` it was meant to be) when it is missing, not an ``.npz``
    archive, or truncated or corrupted: a zip, zlib or format error may surface only when a member is read, so all
    members are read here.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"cannot read {what} {path!r}: no such file")
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
    except OSError as e:
        raise ValueError(f"cannot read {what} {path!r}: {e.strerror}") from None
    if magic == b"\x93NUMPY":
        raise ValueError(f"{path!r} holds a single array (.npy), not an .npz archive")
    if not magic.startswith(b"PK"):
        raise ValueError(f"cannot read {what} {path!r}: not an .npz archive")  # np.load would blame pickled data
    try:
        _check_unpacked_size(path, what)
        with np.load(path, allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}
    except _Refused:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        reason = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ValueError(f"cannot read {what} {path!r}: truncated or corrupted ({reason})") from None


def load_trajectory(path: str | os.PathLike) -> tuple[Trajectory, dict[str, Any]]:
    """Read a file written by ``save_trajectory``: ``(Trajectory, metadata)``.

    The trajectory's fields are NumPy arrays with the dtypes that were saved; ``multipliers``, ``ok`` and
    ``failed_at`` are ``None`` when the file has none. Nothing is unpickled (``allow_pickle=False``). A missing,
    truncated or corrupted file, or one whose metadata is not a JSON object, raises a ``ValueError`` naming it.
    """
    path = os.fspath(path)
    return trajectory_from_arrays(read_arrays(path), path)


def trajectory_from_arrays(arrays: dict[str, np.ndarray], path: str) -> tuple[Trajectory, dict[str, Any]]:
    """``(Trajectory, metadata)`` from the arrays of a ``save_trajectory`` file (``read_arrays``)."""
    missing = [name for name in ("t", "q", "qdot", "metadata") if name not in arrays]
    if missing:
        raise ValueError(f"{path!r} is not a jaxlagrange trajectory file (missing {', '.join(missing)})")
    try:
        header = json.loads(str(arrays["metadata"]))
    except ValueError:
        raise ValueError(f"{path!r}: its metadata is not valid JSON") from None
    if not isinstance(header, dict) or not isinstance(header.get("metadata", {}), dict):
        raise ValueError(f"{path!r}: its metadata must be a JSON object {{'format': ..., 'metadata': {{...}}}}")
    metadata = dict(header.get("metadata", {}))
    for name, value in arrays.items():
        if name.startswith(_META_ARRAY):
            metadata[name[len(_META_ARRAY) :]] = value
    return Trajectory(**{name: arrays[name] for name in _FIELDS if name in arrays}), metadata
