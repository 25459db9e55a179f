"""Where systems and data come from: the catalog (``jaxlagrange.systems``), a user's ``file.py:factory``, the
factory's parameters as typed on the command line, and ``.npz`` data files for ``fit``.

A user's file is code the command runs: whatever it raises (``sys.exit`` included), at import, when its factory is
called, or later inside the library while its Lagrangian is traced, is reported as one line naming the file and
line (``user_frame``), never as a traceback.
"""

from __future__ import annotations

import difflib
import importlib.util
import inspect
import os
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._options import CLIError

_USER_FILES: set[str] = set()  # absolute paths of the system files loaded, for user_frame


@dataclass
class Source:
    """Where a system comes from: ``name`` for display, its ``factory``, and the spec the user typed."""

    name: str
    factory: Any
    spec: str


def catalog() -> dict:
    # The catalog is a subpackage: a systems.py in the working folder is never imported by mistake.
    from jaxlagrange import systems

    return systems.catalog()


def _load_user_file(spec: str) -> Source:
    path, _, attr = spec.rpartition(":") if ":" in spec and not spec.endswith(".py") else (spec, "", "")
    attr = attr or "system"
    if not os.path.isfile(path):
        raise CLIError(f"cannot read system file {path!r}: no such file")
    _USER_FILES.add(os.path.abspath(path))
    module_name = "_jaxlagrange_user_" + "".join(c if c.isalnum() else "_" for c in os.path.abspath(path))
    try:
        module_spec = importlib.util.spec_from_file_location(module_name, path)
        if module_spec is None or module_spec.loader is None:
            raise ImportError("not a Python file")
        module = importlib.util.module_from_spec(module_spec)
        module_spec.loader.exec_module(module)
    except (Exception, SystemExit) as e:  # any failure inside a user's file is reported as a bad argument
        raise CLIError(f"cannot load system file {path!r}: {_what(e)}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        found = sorted(k for k, v in vars(module).items() if callable(v) and not k.startswith("_"))
        hint = f"; callables there: {', '.join(found)}" if found else ""
        raise CLIError(f"{path!r} has no factory function {attr!r} (write {path}:FACTORY){hint}")
    name = os.path.splitext(os.path.basename(path))[0] + (f":{attr}" if attr != "system" else "")
    return Source(name, factory, spec)


def _what(e: BaseException) -> str:
    """An exception in one line: its type and the first line of its message (JAX's run to paragraphs)."""
    if isinstance(e, SystemExit):
        return f"it called sys.exit({e.code!r})"
    lines = [line.strip() for line in str(e).splitlines() if line.strip()]
    return f"{type(e).__name__}: {lines[0]}" if lines else type(e).__name__


def user_frame(e: BaseException) -> str | None:
    """``"file.py:LINE"`` of the innermost frame of a loaded user file in the traceback of ``e`` (or of the
    exceptions it was raised from), or ``None`` when the error did not pass through a user's file."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        found = None
        for frame, line in traceback.walk_tb(e.__traceback__):
            if os.path.abspath(frame.f_code.co_filename) in _USER_FILES:
                found = f"{frame.f_code.co_filename}:{line}"
        if found:
            return found
        e = e.__cause__ or e.__context__
    return None


def user_error(e: BaseException) -> str | None:
    """The one-line message for an error raised in a user's file, or ``None`` when it is not one."""
    where = user_frame(e)
    return None if where is None else f"error in {where}: {_what(e)}"


def resolve_system(spec: str) -> Source:
    """A catalog name, or ``path/to/file.py:factory`` (``:factory`` defaults to ``system``)."""
    if spec.endswith(".py") or ".py:" in spec or os.sep in spec:
        return _load_user_file(spec)
    cat = catalog()
    if spec not in cat:
        close = difflib.get_close_matches(spec, list(cat), n=3, cutoff=0.5)
        hint = f"; did you mean {either(close)}?" if close else "; 'jaxlagrange list' shows them"
        raise CLIError(f"unknown system {spec!r}{hint}")
    return Source(spec, cat[spec], spec)


def either(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]


def signature(factory) -> tuple[dict[str, Any], bool]:
    """The factory's keyword parameters with their defaults, and whether it takes ``**kwargs``."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError) as e:
        raise CLIError(f"cannot read the parameters of the factory {factory!r}: {e}") from None
    params, var_kw = {}, False
    for p in parameters:
        if p.kind is p.VAR_KEYWORD:
            var_kw = True
        elif p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            params[p.name] = p.default
    return params, var_kw


def convert(name: str, text: str, default: Any):
    """``text`` as the type of the parameter's default (int, bool, str, tuple; float otherwise)."""
    text = text.strip()
    if isinstance(default, (tuple, list)) or (default is None and "," in text):
        items = [v for v in text.split(",") if v.strip()]
        as_int = bool(default) and all(isinstance(d, int) and not isinstance(d, bool) for d in default)
        return tuple(convert(name, v, 0 if as_int else 0.0) for v in items)
    if default is None and text.lower() == "none":
        return None
    try:
        if isinstance(default, bool):
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(default, int):
            return int(text)
        if isinstance(default, str):
            return text
        return float(text)
    except ValueError:
        kind = type(default).__name__ if default is not inspect.Parameter.empty and default is not None else "float"
        raise CLIError(f"parameter {name}={text!r} is not a valid {kind}") from None


def split_param(item: str) -> tuple[str, str]:
    name, eq, value = item.partition("=")
    if not eq or not name.strip() or not value.strip():
        raise CLIError(f"--param needs NAME=VALUE, got {item!r}")
    return name.strip(), value


def check_param_name(name: str, source: Source, known: dict, var_kw: bool) -> None:
    if name in known or var_kw:
        return
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
    hint = f"; did you mean {either(close)}?" if close else ""
    have = ", ".join(known) or "none"
    raise CLIError(f"unknown parameter {name!r} for {source.name} (parameters: {have}){hint}")


def parse_params(items: list[str] | None, source: Source) -> dict[str, Any]:
    known, var_kw = signature(source.factory)
    out = {}
    for item in items or []:
        name, value = split_param(item)
        check_param_name(name, source, known, var_kw)
        out[name] = convert(name, value, known.get(name, inspect.Parameter.empty))
    return out


def build(source: Source, params: dict):
    """``source.factory(**params)``, which must be a ``jl.System`` with a dict of ``params``."""
    import jaxlagrange as jl

    try:
        system = source.factory(**params)
    except (Exception, SystemExit) as e:  # the factory is user code, or a catalog factory refusing a value
        shown = ", ".join(f"{k}={v}" for k, v in params.items())
        why = _what(e) if isinstance(e, SystemExit) or not isinstance(e, (ValueError, TypeError)) else str(e)
        raise CLIError(f"cannot build {source.name}({shown}): {why}") from None
    if not isinstance(system, jl.System):
        raise CLIError(f"the factory for {source.name} returned {type(system).__name__}, not a jl.System")
    if not isinstance(system.params, dict):
        raise CLIError(
            f"the factory for {source.name} returned a jl.System whose params is a {type(system.params).__name__},"
            " not a dict of parameter values"
        )
    return system


# ----------------------------------------------------------------------------------------------------------------
# Data files for fit

# What fit reads from a data file's metadata, with the type each entry must have.
_META_TYPES = {"system": str, "dt": (int, float), "method": str, "params": dict, "coords": (list, tuple), "swept": str}


def load_data(path: str):
    """``(Trajectory, metadata)`` from ``path``: a file of ``run --out`` / ``jl.save_trajectory``, or any ``.npz``
    holding ``t (S,)`` and ``q (..., S, n)`` (``qdot`` optional: measured positions alone are enough). A missing,
    truncated or corrupted file, or metadata of the wrong types, is one ``CLIError``."""
    import jaxlagrange as jl

    from .._io import read_arrays, trajectory_from_arrays

    try:
        arrays = read_arrays(path, "data file")
        missing = [k for k in ("t", "q") if k not in arrays]
        if missing:
            have = ", ".join(sorted(arrays)) or "nothing"
            raise CLIError(
                f"{path!r} has no array {' or '.join(missing)} (it holds {have}): fit needs t (S,) and q (..., S, n),"
                " as written by 'jaxlagrange run --out'"
            )
        if {"t", "q", "qdot", "metadata"} <= set(arrays):
            traj, meta = trajectory_from_arrays(arrays, path)
        else:
            traj, meta = jl.Trajectory(arrays["t"], arrays["q"], arrays.get("qdot")), {}
    except ValueError as e:
        raise CLIError(str(e)) from None
    for key, kind in _META_TYPES.items():
        if key in meta and meta[key] is not None and not isinstance(meta[key], kind):
            raise CLIError(f"the metadata of {path!r} is damaged: {key!r} is a {type(meta[key]).__name__}")
    t, q = np.asarray(traj.t), np.asarray(traj.q)
    if t.ndim != 1 or t.size < 2:
        raise CLIError(f"t in {path!r} must have shape (S,) with S >= 2 observation times, got shape {t.shape}")
    real = [a for a in (t, q, traj.qdot) if a is not None]
    if not all(np.issubdtype(np.asarray(a).dtype, np.number) for a in real):
        raise CLIError(f"t and q in {path!r} must be numbers, got {t.dtype} and {q.dtype}")
    if any(np.iscomplexobj(a) for a in real):
        raise CLIError(f"t, q and qdot in {path!r} must be real numbers, not complex (take their real part first)")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise CLIError(f"the times t in {path!r} must be finite and strictly increasing")
    if q.ndim < 2 or q.shape[-2] != t.size:
        raise CLIError(f"q in {path!r} must have shape (..., S, n) with S = {t.size} (the length of t), got {q.shape}")
    if "swept" in meta:
        raise CLIError(
            f"{path!r} is a sweep over {meta['swept']}: its trajectories come from different parameter values, and"
            " fit needs trajectories of one system"
        )
    return traj, meta
