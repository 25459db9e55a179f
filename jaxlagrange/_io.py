"""Trajectory files: ``.npz`` archives of plain arrays and strings, readable with ``allow_pickle=False``.

Layout of a file written by ``save_trajectory``:

- ``t (S,)``, ``q (..., S, n)``, ``qdot (..., S, n)``, and ``multipliers (..., S, m)`` only when constrained;
- ``metadata``: a JSON string holding every scalar, string, list or dict given as metadata;
- ``meta.<key>``: one array per array-valued metadata entry (kept as arrays so dtype and values survive exactly).

Any tool that reads ``.npz`` can open it: ``np.load(path)["q"]``, ``json.loads(str(np.load(path)["metadata"]))``.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from typing import Any, BinaryIO

import numpy as np

from ._simulate import Trajectory

_FIELDS = ("t", "q", "qdot", "multipliers")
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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(f)`` on a temporary file in the directory of ``path``, then rename it over ``path``.

    Readers see the old file or the new one, never a partial one; on failure the temporary file is removed. The new
    file gets the usual permissions (``0o666`` less the umask), not ``mkstemp``'s private ``0o600``.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.splitext(path)[1], dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def load_trajectory(path: str | os.PathLike) -> tuple[Trajectory, dict[str, Any]]:
    """Read a file written by ``save_trajectory``: ``(Trajectory, metadata)``.

    The trajectory's fields are NumPy arrays with the dtypes that were saved; ``multipliers`` is ``None`` when the
    file has none. Nothing is unpickled (``allow_pickle=False``).
    """
    path = os.fspath(path)
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read trajectory file {path!r}: {e}") from None
    with archive:
        missing = [name for name in ("t", "q", "qdot", "metadata") if name not in archive.files]
        if missing:
            raise ValueError(f"{path!r} is not a jaxlagrange trajectory file (missing {', '.join(missing)})")
        fields = {name: archive[name] for name in _FIELDS if name in archive.files}
        header = json.loads(str(archive["metadata"]))
        metadata = dict(header.get("metadata", {}))
        for name in archive.files:
            if name.startswith(_META_ARRAY):
                metadata[name[len(_META_ARRAY) :]] = archive[name]
    return Trajectory(fields["t"], fields["q"], fields["qdot"], fields.get("multipliers")), metadata
