"""The ``jaxlagrange`` command: list the catalog, run a system, sweep a parameter, fit parameters to data.

    jaxlagrange list
    jaxlagrange run double_pendulum --plot dp.png --animate dp.gif
    jaxlagrange run my_system.py:make --param g=3.7 --batch 64 --steps 20000 --out run.npz
    jaxlagrange sweep plane_pendulum --param l=0.5,1,2 --steps 5000
    jaxlagrange fit plane_pendulum --data run.npz --fit l --param l=1 --steps 300 --out fit.json --plot fit.png

Every subcommand is a function ``_cmd_<name>(args) -> int`` registered in ``build_parser``; ``run`` and ``sweep``
share the ``_system_options`` parent, and every command finds its system with ``_resolve_system``. Bad input ends
in one line on stderr and exit status 2, never a traceback: errors raised here (``CLIError``) and the library's
``ValueError``s both go that way.
"""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import inspect
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_DT = 1e-3
DEFAULT_STEPS = 10_000
MAX_SAVED = 1000  # default save_every keeps at most this many states (plus the initial one)
TARGET_CHUNKS = 40  # chunks of the integration between progress updates


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    # argparse prints usage and calls sys.exit(2); raise instead so main(argv) can return the status and print a
    # single line.
    def error(self, message):
        raise CLIError(f"{message} (see '{self.prog} --help')")


# ----------------------------------------------------------------------------------------------------------------
# Systems: the catalog or a user's file


@dataclass
class Source:
    """Where a system comes from: ``name`` for display, its ``factory``, and the spec the user typed."""

    name: str
    factory: Any
    spec: str


def _catalog() -> dict:
    try:
        from jaxlagrange import systems
    except ImportError as e:
        raise CLIError(f"the system catalog (jaxlagrange.systems) cannot be imported: {e}") from None
    catalog = getattr(systems, "catalog", None)
    if catalog is None:
        # Seen with an editable install made before systems/ had an __init__.py: a namespace package is found.
        where = ", ".join(getattr(systems, "__path__", [])) or "?"
        raise CLIError(f"the jaxlagrange.systems found at {where} has no catalog(); reinstall jaxlagrange")
    return catalog()


def _load_user_file(spec: str) -> Source:
    path, _, attr = spec.rpartition(":") if ":" in spec and not spec.endswith(".py") else (spec, "", "")
    attr = attr or "system"
    if not os.path.isfile(path):
        raise CLIError(f"cannot read system file {path!r}: no such file")
    module_name = "_jaxlagrange_user_" + "".join(c if c.isalnum() else "_" for c in os.path.abspath(path))
    try:
        module_spec = importlib.util.spec_from_file_location(module_name, path)
        if module_spec is None or module_spec.loader is None:
            raise ImportError("not a Python file")
        module = importlib.util.module_from_spec(module_spec)
        module_spec.loader.exec_module(module)
    except Exception as e:  # noqa: BLE001 - any failure inside a user's file is reported as a bad argument
        raise CLIError(f"cannot load system file {path!r}: {type(e).__name__}: {e}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        found = sorted(k for k, v in vars(module).items() if callable(v) and not k.startswith("_"))
        hint = f"; callables there: {', '.join(found)}" if found else ""
        raise CLIError(f"{path!r} has no factory function {attr!r} (write {path}:FACTORY){hint}")
    name = os.path.splitext(os.path.basename(path))[0] + (f":{attr}" if attr != "system" else "")
    return Source(name, factory, spec)


def _resolve_system(spec: str) -> Source:
    """A catalog name, or ``path/to/file.py:factory`` (``:factory`` defaults to ``system``)."""
    if spec.endswith(".py") or ".py:" in spec or os.sep in spec:
        return _load_user_file(spec)
    cat = _catalog()
    if spec not in cat:
        close = difflib.get_close_matches(spec, list(cat), n=3, cutoff=0.5)
        hint = f"; did you mean {_either(close)}?" if close else "; 'jaxlagrange list' shows them"
        raise CLIError(f"unknown system {spec!r}{hint}")
    return Source(spec, cat[spec], spec)


def _either(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]


def _signature(factory) -> tuple[dict[str, Any], bool]:
    """The factory's keyword parameters with their defaults, and whether it takes ``**kwargs``."""
    params, var_kw = {}, False
    for p in inspect.signature(factory).parameters.values():
        if p.kind is p.VAR_KEYWORD:
            var_kw = True
        elif p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            params[p.name] = p.default
    return params, var_kw


def _convert(name: str, text: str, default: Any):
    """``text`` as the type of the parameter's default (int, bool, str; float otherwise)."""
    text = text.strip()
    if isinstance(default, (tuple, list)) or (default is None and "," in text):
        items = [v for v in text.split(",") if v.strip()]
        as_int = bool(default) and all(isinstance(d, int) and not isinstance(d, bool) for d in default)
        return tuple(_convert(name, v, 0 if as_int else 0.0) for v in items)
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
        value = float(text)
    except ValueError:
        kind = type(default).__name__ if default is not inspect.Parameter.empty and default is not None else "float"
        raise CLIError(f"parameter {name}={text!r} is not a valid {kind}") from None
    return value


def _split_param(item: str) -> tuple[str, str]:
    name, eq, value = item.partition("=")
    if not eq or not name.strip() or not value.strip():
        raise CLIError(f"--param needs NAME=VALUE, got {item!r}")
    return name.strip(), value


def _check_param_name(name: str, source: Source, known: dict, var_kw: bool) -> None:
    if name in known or var_kw:
        return
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.5)
    hint = f"; did you mean {_either(close)}?" if close else ""
    have = ", ".join(known) or "none"
    raise CLIError(f"unknown parameter {name!r} for {source.name} (parameters: {have}){hint}")


def _parse_params(items: list[str] | None, source: Source) -> dict[str, Any]:
    known, var_kw = _signature(source.factory)
    out = {}
    for item in items or []:
        name, value = _split_param(item)
        _check_param_name(name, source, known, var_kw)
        out[name] = _convert(name, value, known.get(name, inspect.Parameter.empty))
    return out


def _build(source: Source, params: dict):
    import jaxlagrange as jl

    try:
        system = source.factory(**params)
    except (ValueError, TypeError) as e:
        shown = ", ".join(f"{k}={v}" for k, v in params.items())
        raise CLIError(f"cannot build {source.name}({shown}): {e}") from None
    if not isinstance(system, jl.System):
        raise CLIError(f"the factory for {source.name} returned {type(system).__name__}, not a jl.System")
    return system


def _vector(x) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in np.ravel(x)) + "]"


# ----------------------------------------------------------------------------------------------------------------
# Options shared by the commands that integrate


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be positive and finite, got {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def _nonneg_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid number {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be >= 0 and finite, got {text}")
    return value


def _system_options() -> argparse.ArgumentParser:
    p = _Parser(add_help=False)
    p.add_argument("system", metavar="SYSTEM", help="a catalog name ('jaxlagrange list') or path/to/file.py:factory")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="set a parameter of the system (repeatable)")
    p.add_argument("--q0", nargs="+", metavar="X", help="initial coordinates (n numbers, spaces or commas)")
    p.add_argument("--qdot0", nargs="+", metavar="V", help="initial velocities (n numbers)")
    p.add_argument("--dt", type=_positive_float, default=DEFAULT_DT, help=f"time step (default {DEFAULT_DT:g})")
    p.add_argument("--steps", type=_positive_int, default=DEFAULT_STEPS, help=f"steps (default {DEFAULT_STEPS})")
    p.add_argument("--t0", type=float, default=0.0, help="initial time (default 0)")
    p.add_argument("--method", choices=("rk4", "variational"), default="rk4", help="integrator (default rk4)")
    p.add_argument(
        "--save-every",
        type=_positive_int,
        default=None,
        metavar="K",
        help=f"keep every K-th state; must divide --steps (default: at most {MAX_SAVED} saved states)",
    )
    p.add_argument("--float32", action="store_true", help="compute in float32 (default float64)")
    return p


def _numbers(values: list[str] | None, option: str, n: int):
    if values is None:
        return None
    parts = [v for text in values for v in text.replace(",", " ").split()]
    try:
        out = np.array([float(v) for v in parts])
    except ValueError:
        raise CLIError(f"{option} needs {n} numbers, got {' '.join(values)!r}") from None
    if out.shape != (n,):
        raise CLIError(f"{option} needs {n} numbers (one per coordinate), got {out.size}")
    if not np.all(np.isfinite(out)):
        raise CLIError(f"{option} must be finite, got {' '.join(values)}")
    return out


def _default_save_every(steps: int) -> int:
    k = max(1, -(-steps // MAX_SAVED))
    while steps % k:
        k += 1
    return k


def _initial_state(system, args):
    """``(q0, q̇0)`` from the system's defaults and ``--q0/--qdot0``, ``(n,)`` each."""
    if system.q0 is None and args.q0 is None:
        raise CLIError(f"{system.name or args.system} has no default q0: pass --q0")
    n = int(np.shape(system.q0)[-1]) if system.q0 is not None else len(" ".join(args.q0).replace(",", " ").split())
    q0 = _numbers(args.q0, "--q0", n)
    qdot0 = _numbers(args.qdot0, "--qdot0", n)
    q0 = np.asarray(system.q0, dtype=float) if q0 is None else q0
    if qdot0 is None:
        qdot0 = np.zeros(n) if system.qdot0 is None else np.asarray(system.qdot0, dtype=float)
    return q0, qdot0


def _check_save_every(args) -> int:
    save_every = args.save_every if args.save_every is not None else _default_save_every(args.steps)
    if args.steps % save_every:
        raise CLIError(f"--save-every {save_every} must divide --steps {args.steps}")
    return save_every


# ----------------------------------------------------------------------------------------------------------------
# Chunked integration with a progress bar


class _Progress:
    """A plain stderr bar, redrawn in place after each chunk."""

    def __init__(self, total: int, enabled: bool, width: int = 30):
        self.total, self.enabled, self.width = total, enabled, width
        self.start = time.perf_counter()
        self.mark = None  # (time, done) after the first chunk: the ETA leaves compilation out

    def update(self, done: int, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        frac = done / self.total
        filled = int(self.width * frac)
        elapsed = now - self.start
        eta = ""
        if self.mark is None and done > 0:
            self.mark = (now, done)
        elif self.mark is not None and 0 < frac < 1 and now > self.mark[0]:
            eta = f"eta {(self.total - done) * (now - self.mark[0]) / (done - self.mark[1]):5.1f} s"
        bar = "#" * filled + "-" * (self.width - filled)
        sys.stderr.write(f"\r[{bar}] {frac:4.0%} {done}/{self.total} steps {elapsed:6.1f} s {eta}{note}   ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _chunk_saves(n_saves: int, work: int) -> int:
    """Saved states per chunk: about ``n_saves / TARGET_CHUNKS``, preferably a divisor of ``n_saves`` so that every
    chunk has the same shape and reuses one compiled function (otherwise a shorter last chunk compiles once more)."""
    if work < 2_000 or n_saves < 2:
        return n_saves
    target = max(1, n_saves // TARGET_CHUNKS)
    near = [c for c in range(max(1, target // 2), 2 * target + 1) if n_saves % c == 0]
    return min(near, key=lambda c: abs(c - target)) if near else target


@dataclass
class Timing:
    total: float
    first: float  # first chunk, compilation included
    steps_per_s: float  # batch × steps / s, measured after the first chunk when there is more than one
    compiled_once: bool


def integrate(system, q0, qdot0, *, dt, steps, t0, method, save_every, progress: bool | None = None):
    """``jl.simulate`` in chunks from the last state with ``t0`` advanced, so a progress bar can show real progress.

    Returns ``(Trajectory, Timing)``; the trajectory is the same as one ``simulate`` call's (up to rounding at the
    chunk joins: the variational integrator restarts its momentum from the saved ``(q, q̇)``).
    """
    import jaxlagrange as jl

    batch = int(np.prod(np.shape(q0)[:-1]))
    n_saves = steps // save_every
    per_chunk = _chunk_saves(n_saves, batch * steps)
    n_full, rest = divmod(n_saves, per_chunk)
    sizes = [per_chunk * save_every] * n_full + ([rest * save_every] if rest else [])
    bar = _Progress(steps, (sys.stderr.isatty() if progress is None else progress) and len(sizes) > 1)

    ts, qs, vs, lams = [], [], [], []
    q, v, t = q0, qdot0, float(t0)
    done, first, start = 0, 0.0, time.perf_counter()
    bar.update(0, " compiling")
    for i, size in enumerate(sizes):
        tic = time.perf_counter()
        traj = jl.simulate(system, q, v, dt=dt, steps=size, t0=t, method=method, save_every=save_every, check=i == 0)
        tr = [np.asarray(x) if x is not None else None for x in traj]  # blocks until the chunk is done
        if i == 0:
            first = time.perf_counter() - tic
        keep = slice(None) if i == 0 else slice(1, None)
        ts.append(tr[0][keep])
        qs.append(tr[1][..., keep, :])
        vs.append(tr[2][..., keep, :])
        if tr[3] is not None:
            lams.append(tr[3][..., keep, :])
        q, v = traj.q[..., -1, :], traj.qdot[..., -1, :]
        t = t0 + (done + size) * dt
        done += size
        bar.update(done)
    bar.close()
    total = time.perf_counter() - start
    later = total - first
    if len(sizes) > 1 and later > 0:
        rate = batch * (steps - sizes[0]) / later
    else:
        rate = batch * steps / total
    timing = Timing(total, first, rate, len(sizes) > 1)
    out = jl.Trajectory(
        np.concatenate(ts),
        np.concatenate(qs, axis=-2),
        np.concatenate(vs, axis=-2),
        np.concatenate(lams, axis=-2) if lams else None,
    )
    return out, timing


# ----------------------------------------------------------------------------------------------------------------
# Commands


def _shown(value) -> str:
    """A parameter value as one would type it after ``--param NAME=``: tuples as ``1,0.5,0.2``."""
    if isinstance(value, (tuple, list)) or (hasattr(value, "shape") and np.ndim(value) >= 1):
        return ",".join(_shown(v) for v in np.ravel(np.asarray(value)).tolist())
    if hasattr(value, "shape"):
        value = np.asarray(value).item()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _cmd_list(args) -> int:
    cat = _catalog()
    width = max((len(name) for name in cat), default=0)
    for name, factory in cat.items():
        params, _ = _signature(factory)
        used = {}
        try:
            system = factory()
            used = dict(system.params)
            coords = ", ".join(system.coords) or f"{system.n} coordinates"
            extra = f", {system.m} constraint{'s' if system.m != 1 else ''}" if system.constraints is not None else ""
        except (ValueError, TypeError) as e:
            coords, extra = f"(cannot build with defaults: {e})", ""
        shown = []
        for k, default in params.items():
            if default is inspect.Parameter.empty:
                shown.append(f"{k}=<required>")
            elif default is None:
                # None means "the factory picks": show what it picked when it says (System.params), else "auto".
                shown.append(f"{k}={_shown(used[k])}" if k in used else f"{k}=auto")
            else:
                shown.append(f"{k}={_shown(default)}")
        print(f"{name:<{width}}  q = ({coords}){extra}  {' '.join(shown)}".rstrip())
    return 0


def _setup(args):
    """Shared by run and sweep: where the system comes from, and a ``save_every`` that divides ``--steps``."""
    source = _resolve_system(args.system)
    save_every = _check_save_every(args)
    return source, save_every


def _summary(system, traj, timing, args, batch: int) -> list[str]:
    from ._diagnostics import conservation, constraint_values, energies, momenta_along, relative_energy_error

    lines = []
    t = np.asarray(traj.t)
    lines.append(
        f"integrated {args.steps} steps of dt={args.dt:g} with {args.method}"
        + (f", batch of {batch}" if batch > 1 else "")
        + f": t = {t[0]:g} → {t[-1]:g}, {t.size} saved states"
    )
    if timing.compiled_once:
        per = " (batch × steps / s)" if batch > 1 else ""
        lines.append(
            f"speed: {timing.steps_per_s:.3g} steps/s{per} after compilation "
            f"(first chunk with compilation {timing.first:.2f} s, total {timing.total:.2f} s)"
        )
    else:
        lines.append(f"time: {timing.total:.2f} s, compilation included (too short a run to measure a speed)")
    q_first, v_first = np.asarray(traj.q)[..., 0, :], np.asarray(traj.qdot)[..., 0, :]
    cons = conservation(system, q_first.reshape(-1, q_first.shape[-1])[0], v_first.reshape(-1, v_first.shape[-1])[0])
    E = energies(system, traj)
    if cons.energy:
        err, relative = relative_energy_error(E)
        what = "max |E−E0|/|E0|" if relative else "max |E−E0|"
        E0 = E[..., 0].ravel()
        lines.append(f"energy drift: {what} = {np.max(np.abs(err)):.3g}  (E0 = {E0[0]:.9g})")
    else:
        lines.append(f"energy: not conserved ({cons.why_not}); E = {E.ravel()[0]:.6g} → {E[..., -1].ravel()[0]:.6g}")
    if system.constraints is not None:
        C = constraint_values(system.constraints, traj)
        lines.append(f"constraint residual: max |C| = {np.max(np.abs(C)):.3g}")
    if cons.cyclic:
        names = _coord_names(system)
        p = momenta_along(system, traj)
        lines.append("conserved momenta (cyclic coordinates):")
        flat = p.reshape(-1, *p.shape[-2:])
        for i in cons.cyclic:
            drift = np.max(np.abs(flat[..., i] - flat[:, :1, i]))
            lines.append(f"  p_{names[i]}: {flat[0, 0, i]:.9g} → {flat[0, -1, i]:.9g}  (max change {drift:.3g})")
    q_last, v_last = np.asarray(traj.q)[..., -1, :], np.asarray(traj.qdot)[..., -1, :]
    which = " (batch element 0)" if batch > 1 else ""
    lines.append(f"final state{which}: q = {_vector(q_last.reshape(-1, q_last.shape[-1])[0])}")
    lines.append(
        f"{' ' * (len('final state') + len(which))}  qdot = {_vector(v_last.reshape(-1, v_last.shape[-1])[0])}"
    )
    return lines


def _coord_names(system) -> list[str]:
    coords = tuple(system.coords or ())
    return list(coords) if len(coords) == system.n else [f"q{i + 1}" for i in range(system.n)]


def _metadata(source: Source, system, args, save_every: int, **extra) -> dict:
    import jaxlagrange as jl

    return dict(
        system=system.name or source.name,
        source=source.spec,
        params=dict(system.params),
        coords=list(system.coords),
        dt=args.dt,
        steps=args.steps,
        t0=args.t0,
        method=args.method,
        save_every=save_every,
        dtype="float32" if args.float32 else "float64",
        version=jl.__version__,
        **extra,
    )


def _cmd_run(args) -> int:
    import jaxlagrange as jl

    if args.batch is not None and args.batch < 1:
        raise CLIError(f"--batch must be >= 1, got {args.batch}")
    source, save_every = _setup(args)
    system = _build(source, _parse_params(args.param, source))
    dtype = np.float32 if args.float32 else np.float64
    q0, qdot0 = _initial_state(system, args)
    constrained = system.constraints is not None
    if constrained and args.project and (args.q0 is not None or args.qdot0 is not None):
        q0, qdot0 = (np.asarray(x) for x in jl.project(system, None, q0.astype(dtype), qdot0.astype(dtype), args.t0))
    batch = args.batch or 1
    if args.batch is not None:
        # Element 0 is the unperturbed state; the others get uniform noise of half-width --spread on q and q̇.
        rng = np.random.default_rng(args.seed)
        noise = args.spread * rng.uniform(-1.0, 1.0, (2, batch, q0.size))
        noise[:, 0] = 0.0
        q0, qdot0 = q0 + noise[0], qdot0 + noise[1]
        if constrained:
            q0, qdot0 = (
                np.asarray(x) for x in jl.project(system, None, q0.astype(dtype), qdot0.astype(dtype), args.t0)
            )
    q0, qdot0 = q0.astype(dtype), qdot0.astype(dtype)

    try:
        traj, timing = integrate(
            system,
            q0,
            qdot0,
            dt=args.dt,
            steps=args.steps,
            t0=args.t0,
            method=args.method,
            save_every=save_every,
            progress=args.progress,
        )
    except ValueError as e:
        if constrained and "constraint surface" in str(e) and not args.project:
            raise CLIError(f"{e} On the command line: add --project.") from None
        raise
    print(f"{system.name or source.name}: " + " ".join(f"{k}={_shown(v)}" for k, v in system.params.items()))
    for line in _summary(system, traj, timing, args, batch):
        print(line)
    _write_outputs(
        args, source, system, traj, save_every, batch=batch, spread=args.spread if args.batch else 0.0, seed=args.seed
    )
    return 0


def _write_outputs(args, source, system, traj, save_every, **extra) -> None:
    from ._io import save_trajectory

    if args.out:
        save_trajectory(args.out, traj, **_metadata(source, system, args, save_every, **extra))
        print(f"wrote {args.out}")
    if getattr(args, "plot", None):
        from ._plot import plot_trajectory

        plot_trajectory(system, traj, args.plot)
        print(f"wrote {args.plot}")
    if getattr(args, "animate", None):
        from ._plot import animate

        n = animate(system, traj, args.animate, frames=args.frames)
        print(f"wrote {args.animate} ({n} frames)")


def _cmd_sweep(args) -> int:
    import jaxlagrange as jl

    source, save_every = _setup(args)
    known, var_kw = _signature(source.factory)
    fixed, swept = {}, None
    for item in args.param or []:
        name, text = _split_param(item)
        _check_param_name(name, source, known, var_kw)
        default = known.get(name, inspect.Parameter.empty)
        values = [v for v in text.split(",") if v.strip()]
        if len(values) > 1 and not isinstance(default, (tuple, list)):  # a tuple parameter takes its commas
            if swept is not None:
                raise CLIError(f"sweep one parameter at a time: both {swept[0]} and {name} have several values")
            if isinstance(default, (bool, int)) and not isinstance(default, float):
                raise CLIError(f"cannot sweep {name}: it is an integer parameter and changes the system's shape")
            swept = (name, [float(_convert(name, v, 0.0)) for v in values])
        else:
            fixed[name] = _convert(name, text, default)
    if swept is None:
        raise CLIError("sweep needs one parameter with several values: --param NAME=V1,V2,...")
    name, values = swept
    dtype = np.float32 if args.float32 else np.float64
    base = _build(source, fixed)
    q0, qdot0 = _initial_state(base, args)
    q0, qdot0 = q0.astype(dtype), qdot0.astype(dtype)
    values_arr = np.asarray(values, dtype=dtype)
    for v in values:  # build each once with concrete values, so a bad value is a clear error
        _build(source, {**fixed, name: v})

    def model(value):
        return source.factory(**fixed, **{name: value})

    import jax

    tic = time.perf_counter()
    traj = None
    sweep = getattr(jl, "sweep", None)
    if sweep is not None:
        try:
            traj = sweep(
                model,
                values_arr,
                q0,
                qdot0,
                dt=args.dt,
                steps=args.steps,
                t0=args.t0,
                method=args.method,
                save_every=save_every,
            )
            traj = jl.Trajectory(*(np.asarray(x) if x is not None else None for x in traj))
        except jax.errors.ConcretizationTypeError:
            # The factory looks at its parameter's value (a check such as `if l <= 0`), so it cannot be traced
            # under jl.sweep's vmap; fall back to one run per value below.
            traj = None
    if traj is None:
        # One simulate per value (it compiles once when the factory keeps its parameters as array data).
        parts = [
            jl.simulate(
                model(v), q0, qdot0, dt=args.dt, steps=args.steps, t0=args.t0, method=args.method, save_every=save_every
            )
            for v in values
        ]
        traj = jl.Trajectory(
            np.asarray(parts[0].t),
            np.stack([p.q for p in parts]),
            np.stack([p.qdot for p in parts]),
            None if parts[0].multipliers is None else np.stack([p.multipliers for p in parts]),
        )
    elapsed = time.perf_counter() - tic
    names = _coord_names(base)
    print(
        f"{base.name or source.name}: sweep of {name} over {len(values)} values, {args.steps} steps of dt={args.dt:g}"
        f" with {args.method} ({len(values) * args.steps / elapsed:.3g} steps/s, compilation included)"
    )
    header = (
        f"{name:>12}  " + "  ".join(f"{c:>12}" for c in names) + "  " + "  ".join(f"{c + 'dot':>12}" for c in names)
    )
    print(f"final states at t = {float(traj.t[-1]):g}:")
    print(header)
    for i, v in enumerate(values):
        row = "  ".join(f"{x:12.6g}" for x in traj.q[i, -1]) + "  " + "  ".join(f"{x:12.6g}" for x in traj.qdot[i, -1])
        print(f"{v:12.6g}  {row}")
    if args.out:
        from ._io import save_trajectory

        meta = _metadata(source, base, args, save_every, swept=name, values=values_arr)
        save_trajectory(args.out, traj, **meta)
        print(f"wrote {args.out}")
    return 0


# ----------------------------------------------------------------------------------------------------------------
# fit: parameters from a measured (or simulated) trajectory


def _load_data(path: str):
    """``(Trajectory, metadata)`` from ``path``: a file of ``run --out`` / ``jl.save_trajectory``, or any ``.npz``
    holding ``t (S,)`` and ``q (..., S, n)`` (``qdot`` optional: measured positions alone are enough)."""
    import jaxlagrange as jl

    if not os.path.isfile(path):
        raise CLIError(f"cannot read data file {path!r}: no such file")
    with open(path, "rb") as f:
        magic = f.read(6)
    if not (magic.startswith(b"PK") or magic == b"\x93NUMPY"):
        # np.load would blame pickled data for any other file
        raise CLIError(f"cannot read data file {path!r}: not an .npz archive")
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise CLIError(f"cannot read data file {path!r}: {e}") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise CLIError(f"{path!r} holds a single array, not an .npz archive with arrays t and q")
    with archive:
        files = set(archive.files)
        missing = [k for k in ("t", "q") if k not in files]
        if missing:
            have = ", ".join(sorted(files)) or "nothing"
            raise CLIError(
                f"{path!r} has no array {' or '.join(missing)} (it holds {have}): fit needs t (S,) and q (..., S, n),"
                " as written by 'jaxlagrange run --out'"
            )
        complete = {"t", "q", "qdot", "metadata"} <= files
        arrays = {k: archive[k] for k in ("t", "q", "qdot") if k in files}
    if complete:
        traj, meta = jl.load_trajectory(path)
    else:
        traj, meta = jl.Trajectory(arrays["t"], arrays["q"], arrays.get("qdot")), {}
    t, q = np.asarray(traj.t), np.asarray(traj.q)
    if t.ndim != 1 or t.size < 2:
        raise CLIError(f"t in {path!r} must have shape (S,) with S >= 2 observation times, got shape {t.shape}")
    if q.ndim < 2 or q.shape[-2] != t.size:
        raise CLIError(f"q in {path!r} must have shape (..., S, n) with S = {t.size} (the length of t), got {q.shape}")
    if "swept" in meta:
        raise CLIError(
            f"{path!r} is a sweep over {meta['swept']}: its trajectories come from different parameter values, and"
            " fit needs trajectories of one system"
        )
    return traj, meta


def _fit_dt(traj, meta: dict, given: float | None, path: str) -> float:
    """The integration step of the fit: ``--dt``, else the data file's own step (so a synthetic run is refitted
    with the discretization that made it), else the smallest spacing of ``t``. Every observation time must be
    ``t[0] + k·dt`` for an integer ``k``."""
    t = np.asarray(traj.t, dtype=float)
    if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise CLIError(f"the times t in {path!r} must be finite and strictly increasing")
    file_dt = meta.get("dt")
    if given is not None:
        dt, what = float(given), "--dt"
    elif isinstance(file_dt, (int, float)) and not isinstance(file_dt, bool) and file_dt > 0:
        dt, what = float(file_dt), "the data file's step"
    else:
        dt, what = float(np.min(np.diff(t))), "the smallest spacing of t"
    k = (t - t[0]) / dt
    off = np.abs(k - np.rint(k)) > 1e-6 * np.maximum(1.0, np.abs(k))
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise CLIError(
            f"the observation times in {path!r} are not on a grid of dt = {dt:g} ({what}): t[{i}] = {t[i]:g} is"
            f" {k[i]:.6g} steps after t[0]; pass --dt so that every interval is a whole number of steps"
        )
    return dt


def _fit_start(name: str, text: str | None, default: Any):
    """The starting value of a fitted parameter: a float, or a float array for a tuple parameter."""
    if isinstance(default, (bool, str)):
        kind = "a switch" if isinstance(default, bool) else "a string parameter"
        raise CLIError(f"cannot fit {name}: it is {kind}")
    if isinstance(default, int):
        raise CLIError(f"cannot fit {name}: it is an integer parameter and sets the system's shape")
    if text is not None:
        value = _convert(name, text, default)
    elif default is None or default is inspect.Parameter.empty:
        raise CLIError(f"{name} has no default value to start the fit from: give one with --param {name}=VALUE")
    else:
        value = default
    if isinstance(value, (tuple, list)):
        if not value or any(isinstance(v, (bool, str)) or not isinstance(v, (int, float)) for v in value):
            raise CLIError(f"cannot fit {name}={_shown(value)}: a fitted parameter needs numbers")
        return np.asarray(value, dtype=float)
    if isinstance(value, (bool, str)) or value is None:
        raise CLIError(f"cannot fit {name}={value!r}: a fitted parameter needs a number")
    return float(value)


def _fit_parameters(args, source: Source):
    """``(names, start, fixed)`` from ``--fit`` and ``--param``: the fitted names in order, their starting values,
    and the other ``--param`` values, kept fixed."""
    known, var_kw = _signature(source.factory)
    names = []
    for item in args.fit or []:
        for name in item.split(","):
            if name.strip() and name.strip() not in names:
                names.append(name.strip())
    if not names:
        numeric = [k for k, v in known.items() if isinstance(v, (float, tuple)) and not isinstance(v, bool)]
        raise CLIError(
            f"fit needs --fit NAME[,NAME...]: the parameters of {source.name} to fit"
            f" ({', '.join(numeric) or 'it has no float parameters'})"
        )
    texts = {}
    for item in args.param or []:
        name, text = _split_param(item)
        _check_param_name(name, source, known, var_kw)
        texts[name] = text
    for name in names:
        _check_param_name(name, source, known, var_kw)
    start = {name: _fit_start(name, texts.get(name), known.get(name, inspect.Parameter.empty)) for name in names}
    fixed = {
        name: _convert(name, text, known.get(name, inspect.Parameter.empty))
        for name, text in texts.items()
        if name not in start
    }
    return names, start, fixed


def _fit_warnings(source: Source, system, meta: dict, names, path: str) -> list[str]:
    """Mismatches between the data file and the model that are allowed but likely mistakes."""
    out = []
    made_by = meta.get("system")
    this = system.name or source.name
    if made_by is not None and made_by != this:
        out.append(f"{path} was made by {made_by!r}; fitting {this!r} to it")
    coords = list(meta.get("coords") or [])
    if coords and system.coords and coords != list(system.coords):
        out.append(f"{path} has coordinates ({', '.join(coords)}), {this} has ({', '.join(system.coords)})")
    if made_by == this:
        for key, value in dict(meta.get("params") or {}).items():
            mine = system.params.get(key)
            if key in names or mine is None or not isinstance(value, (int, float)) or isinstance(value, bool):
                continue
            if np.ndim(mine) == 0 and not np.isclose(float(np.asarray(mine)), value, rtol=1e-12, atol=0.0):
                out.append(
                    f"the data were made with {key}={_shown(value)} but the fit keeps {key}={_shown(mine)} fixed"
                    f" (set it with --param {key}={_shown(value)})"
                )
    return out


def _rollout(model, params, res, traj, dt: float, method: str):
    """The fitted model integrated in one run from the first window's initial state (trajectory 0) to the last
    observation: ``q (S, n)`` at the observation times."""
    import jaxlagrange as jl

    t = np.asarray(traj.t, dtype=float)
    n = np.shape(traj.q)[-1]
    k = np.rint((t - t[0]) / dt).astype(np.int64)
    stride = int(np.gcd.reduce(np.diff(k)))
    q0 = np.asarray(res.initial_states.q).reshape(-1, np.shape(res.initial_states.q)[-2], n)[0, 0]
    v0 = np.asarray(res.initial_states.qdot).reshape(-1, np.shape(res.initial_states.qdot)[-2], n)[0, 0]
    tr = jl.simulate(
        model(params), q0, v0, dt=dt, steps=int(k[-1]), t0=t[0], method=method, save_every=stride, check=False
    )
    return np.asarray(tr.q)[k // stride]


def _plot_fit(path: str, system, traj, q_fit, res, title: str, dpi: int = 110) -> None:
    """The loss history (log scale) beside the observed and refitted coordinates (trajectory 0), built as a
    ``Figure`` on the Agg canvas like ``_plot.plot_trajectory``, so pyplot's state is never touched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ._io import atomic_write
    from ._plot import _format

    t = np.asarray(traj.t, dtype=float)
    q = np.asarray(traj.q)
    S, n = q.shape[-2:]
    q_obs = q.reshape(-1, S, n)[0]
    names = _coord_names(system)
    rows = min(n, 4)
    fig = Figure(figsize=(12.0, 2.2 + 1.8 * rows), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, 2, width_ratios=(1.0, 1.3))
    ax = fig.add_subplot(grid[:, 0])
    losses = np.append(np.asarray(res.losses, dtype=float), res.loss)
    ax.semilogy(np.arange(losses.size), losses, color="C3")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("loss")
    ax.set_title(f"loss: {losses[0]:.3g} → {res.loss:.3g}")
    ax.grid(True, which="both", alpha=0.3)
    axes = []
    for i in range(rows):
        a = fig.add_subplot(grid[i, 1], sharex=axes[0] if axes else None)
        a.plot(t, q_obs[:, i], color="0.2", lw=3.0, alpha=0.35, label="observed")
        a.plot(t, q_fit[:, i], color="C0", lw=1.2, ls="--", label="refitted")
        a.set_ylabel(names[i])
        axes.append(a)
    for a in axes[:-1]:
        a.tick_params(labelbottom=False)
    axes[-1].set_xlabel("t")
    axes[0].legend(fontsize="small", loc="upper right")
    shown = f" (first {rows} of {n} coordinates)" if n > rows else ""
    batch = " of trajectory 0" if q.ndim > 2 and q.reshape(-1, S, n).shape[0] > 1 else ""
    axes[0].set_title(f"observed vs one run of the refitted model{batch}{shown}")
    fig.suptitle(title)
    atomic_write(path, lambda f: fig.savefig(f, format=_format(path), dpi=dpi))


def _cmd_fit(args) -> int:
    import jax

    import jaxlagrange as jl

    from ._io import _jsonable, atomic_write

    if args.out and os.path.splitext(args.out)[1].lower() == ".npz":
        raise CLIError("--out writes the fitted parameters as JSON: name the file FILE.json")
    source = _resolve_system(args.system)
    names, start, fixed = _fit_parameters(args, source)
    traj, meta = _load_data(args.data)
    base = _build(source, {**fixed, **start})  # concrete values first: a bad start is a clear error
    n_data = np.shape(traj.q)[-1]
    if base.q0 is not None and base.n != n_data:
        raise CLIError(
            f"{args.data!r} has {n_data} coordinate{'s' if n_data != 1 else ''} per state,"
            f" {base.name or source.name} has {base.n}"
        )
    dt = _fit_dt(traj, meta, args.dt, args.data)
    defaults = {k: p.default for k, p in inspect.signature(jl.fit).parameters.items()}
    steps = args.steps if args.steps is not None else defaults["steps"]
    if args.learning_rate is not None and args.optimizer != "adam":
        raise CLIError("--learning-rate sets Adam's step size: add --optimizer adam (L-BFGS needs none)")
    learning_rate = args.learning_rate if args.learning_rate is not None else defaults["learning_rate"]
    method = args.method or (meta.get("method") if meta.get("method") in ("rk4", "variational") else "rk4")
    this = base.name or source.name
    for line in _fit_warnings(source, base, meta, names, args.data):
        print(f"jaxlagrange: warning: {line}", file=sys.stderr)

    factory = source.factory

    def model(p):
        return factory(**fixed, **p)

    t = np.asarray(traj.t)
    B = int(np.prod(np.shape(traj.q)[:-2]))
    kept = {k: v for k, v in base.params.items() if k not in names}
    print(
        f"{this}: fitting {', '.join(names)} to {t.size} observed states"
        + (f" × {B} trajectories" if B > 1 else "")
        + f" (t = {t[0]:g} → {t[-1]:g}{'' if traj.qdot is not None else ', positions only'})"
        + f" with {method}, dt = {dt:g}, windows of {min(args.window, t.size - 1)} intervals,"
        + f" {steps} {args.optimizer} steps"
    )
    if kept:
        print("fixed: " + " ".join(f"{k}={_shown(v)}" for k, v in kept.items()))

    tic = time.perf_counter()
    width = len(str(steps))

    def report_warnings():  # the warnings recorded so far by the catch_warnings block below
        while caught:
            w = caught.pop(0)
            print(f"jaxlagrange: warning: {w.message}", file=sys.stderr, flush=True)

    def callback(step, loss, params):
        report_warnings()
        values = "  ".join(f"{k}={_shown(np.asarray(v))}" for k, v in params.items())
        print(
            f"fit: step {step:>{width}}/{steps}  loss {loss:.6g}  {values}  ({time.perf_counter() - tic:.1f} s)",
            file=sys.stderr,
            flush=True,
        )

    untraceable = (
        jax.errors.ConcretizationTypeError,
        jax.errors.TracerArrayConversionError,
        jax.errors.TracerIntegerConversionError,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        try:
            res = jl.fit(
                model,
                start,
                traj,
                dt=dt,
                optimizer=None if args.optimizer == "lbfgs" else "adam",
                steps=steps,
                method=method,
                window=args.window,
                positive=args.positive,
                learning_rate=learning_rate,
                callback=callback if args.progress else None,
            )
        except (ValueError, *untraceable) as e:
            if isinstance(e, untraceable) or isinstance(e.__cause__, untraceable):
                raise CLIError(
                    f"cannot fit the parameters of {source.name}: its factory looks at their values (an 'if' or a"
                    " float() on a parameter), which jl.fit cannot trace; check values only when they are concrete"
                ) from None
            raise CLIError(str(e).strip().splitlines()[0]) from None  # one line, as every other error
        report_warnings()

    fitted = {k: np.asarray(v, dtype=float) for k, v in res.params.items()}
    in_file = dict(meta.get("params") or {}) if meta.get("system") == this else {}
    rows = []
    for name in names:
        s0, f1 = np.atleast_1d(start[name]), np.atleast_1d(fitted[name])
        g = np.atleast_1d(np.asarray(res.grad_norm[name]))
        ref = np.atleast_1d(np.asarray(in_file[name], dtype=float)) if name in in_file else None
        for i in range(f1.size):
            label = name if np.ndim(start[name]) == 0 else f"{name}[{i}]"
            file_value = f"{ref[i]:.8g}" if ref is not None and ref.size == f1.size else "-"
            rows.append((label, f"{s0[i]:.8g}", f"{f1[i]:.10g}", file_value, f"{g[min(i, g.size - 1)]:.2g}"))
    header = ("parameter", "start", "fitted", "in data file", "|grad|")
    widths = [max(len(r[j]) for r in [header, *rows]) for j in range(5)]
    for r in [header, *rows]:
        print(f"{r[0]:<{widths[0]}}  " + "  ".join(f"{r[j]:>{widths[j]}}" for j in range(1, 5)))
    print(
        f"final loss {res.loss:.6g} after {res.steps} optimizer steps; wall time {res.wall_time:.2f} s"
        " (compilation included)"
    )
    options = " ".join(f"--param {k}=" + ",".join(f"{x:.10g}" for x in np.atleast_1d(v)) for k, v in fitted.items())
    print(f"as options: {options}")

    if args.out:
        record = {
            "format": 1,
            "system": this,
            "source": source.spec,
            "data": args.data,
            "fitted": {k: v.tolist() for k, v in fitted.items()},
            "start": {k: np.asarray(v).tolist() for k, v in start.items()},
            "fixed": _jsonable("fixed", {k: (list(v) if isinstance(v, tuple) else v) for k, v in kept.items()}),
            "loss": res.loss,
            "steps": res.steps,
            "wall_time": res.wall_time,
            "grad_norm": {k: np.asarray(v).tolist() for k, v in res.grad_norm.items()},
            "losses": np.asarray(res.losses, dtype=float).tolist(),
            "dt": dt,
            "method": method,
            "window": args.window,
            "positive": bool(args.positive),
            "optimizer": args.optimizer,
            **({"learning_rate": learning_rate} if args.optimizer == "adam" else {}),
            "version": jl.__version__,
        }
        text = json.dumps(record, indent=2, allow_nan=True) + "\n"
        atomic_write(args.out, lambda f: f.write(text.encode()))
        print(f"wrote {args.out}")
    if args.plot:
        q_fit = _rollout(model, res.params, res, traj, dt, method)
        q_obs = np.asarray(traj.q).reshape(-1, t.size, n_data)[0]
        dev = np.max(np.abs(q_fit - q_obs))
        print(f"one run of the refitted model from the first state: max |q − q_observed| = {dev:.3g}")
        title = f"{this}: fit of {', '.join(names)} to {os.path.basename(args.data)}"
        _plot_fit(args.plot, base, traj, q_fit, res, title)
        print(f"wrote {args.plot}")
    return 0


# ----------------------------------------------------------------------------------------------------------------
# Parser and entry point


def build_parser() -> argparse.ArgumentParser:
    import jaxlagrange as jl

    parser = _Parser(prog="jaxlagrange", description="Differentiable Lagrangian mechanics in JAX.")
    parser.add_argument("--version", action="version", version=f"jaxlagrange {jl.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("list", help="list the catalog systems with their coordinates and parameters")
    p.set_defaults(func=_cmd_list)

    common = _system_options()
    p = sub.add_parser("run", parents=[common], help="integrate a system, print a summary, write files and pictures")
    p.add_argument(
        "--batch",
        type=int,
        default=None,
        metavar="B",
        help="B initial conditions around the default (element 0 is the default itself)",
    )
    p.add_argument(
        "--spread",
        type=_nonneg_float,
        default=0.01,
        metavar="S",
        help="half-width of the uniform noise on q0 and qdot0 for --batch (default 0.01)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed for --batch (default 0)")
    p.add_argument("--project", action="store_true", help="project a given --q0/--qdot0 onto the constraints")
    p.add_argument("--out", metavar="FILE.npz", help="write the trajectory and its metadata")
    p.add_argument("--plot", metavar="FILE.png", help="write a summary figure")
    p.add_argument("--animate", metavar="FILE.gif", help="write an animation")
    p.add_argument("--frames", type=_positive_int, default=100, help="frames in the animation (default 100)")
    bar = p.add_mutually_exclusive_group()
    bar.add_argument(
        "--progress",
        dest="progress",
        action="store_true",
        default=None,
        help="show a progress bar (default: when stderr is a terminal)",
    )
    bar.add_argument("--no-progress", dest="progress", action="store_false", help="never show a progress bar")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "sweep",
        parents=[common],
        help="run one system for several values of one parameter",
        description="Run SYSTEM once per value of one parameter given as --param NAME=V1,V2,... (the other --param"
        " options are fixed), with jl.sweep, and print the final states.",
    )
    p.add_argument("--out", metavar="FILE.npz", help="write the swept trajectories (q of shape (P, S, n))")
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser(
        "fit",
        help="fit parameters of a system to a trajectory file",
        description="Fit the parameters named by --fit so that SYSTEM reproduces the trajectory in --data, with"
        " jl.fit (multiple shooting: windows of --window observation intervals, each integrated from its own"
        " observed state; L-BFGS or Adam on the mean squared misfit). The model is the factory called with the"
        " fitted values and the fixed --param values (the factory's defaults for the rest).",
    )
    p.add_argument("system", metavar="SYSTEM", help="a catalog name ('jaxlagrange list') or path/to/file.py:factory")
    p.add_argument(
        "--data",
        required=True,
        metavar="FILE.npz",
        help="the observations: a file from 'jaxlagrange run --out', or any .npz with t (S,) and q (..., S, n)"
        " (qdot optional)",
    )
    p.add_argument(
        "--fit",
        action="append",
        metavar="NAME[,NAME...]",
        help="the factory parameters to fit (repeatable); they start from --param NAME=VALUE or the defaults",
    )
    p.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="a parameter's value: fixed, or the start of a fitted one",
    )
    p.add_argument(
        "--dt",
        type=_positive_float,
        default=None,
        help="integration step (default: the data file's step, else the smallest spacing of t)",
    )
    fit_defaults = {k: v.default for k, v in inspect.signature(jl.fit).parameters.items()}
    p.add_argument(
        "--steps", type=_positive_int, default=None, help=f"optimizer steps (default {fit_defaults['steps']})"
    )
    p.add_argument(
        "--window",
        type=_positive_int,
        default=10,
        metavar="W",
        help="observation intervals per shooting window (default 10; W >= the number of intervals: one window)",
    )
    p.add_argument(
        "--method", choices=("rk4", "variational"), default=None, help="integrator (default: the data file's, else rk4)"
    )
    p.add_argument("--positive", action="store_true", help="fit the parameters as exp(u): they stay positive")
    p.add_argument(
        "--optimizer",
        choices=("lbfgs", "adam"),
        default="lbfgs",
        help="L-BFGS with a line search (default), or Adam with a cosine schedule (for many parameters)",
    )
    p.add_argument(
        "--learning-rate",
        type=_positive_float,
        default=None,
        metavar="LR",
        help=f"Adam's peak step size (default {fit_defaults['learning_rate']:g})",
    )
    p.add_argument(
        "--out", metavar="FILE.json", help="write the fitted and starting values, the loss history and the settings"
    )
    p.add_argument("--plot", metavar="FILE.png", help="write the loss history and the observed vs refitted trajectory")
    bar = p.add_mutually_exclusive_group()
    bar.add_argument(
        "--progress",
        dest="progress",
        action="store_true",
        default=True,
        help="print the loss as it goes (default, on stderr)",
    )
    bar.add_argument("--no-progress", dest="progress", action="store_false", help="print only the result")
    p.set_defaults(func=_cmd_fit)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        x64 = not getattr(args, "float32", False)
        import jax

        # The command is a program, not a library call: it computes in float64 unless asked not to. The scoped
        # context manager leaves the global configuration (and an in-process caller's setting) untouched.
        with jax.enable_x64(x64):
            return args.func(args)
    except (CLIError, ValueError) as e:
        print(f"jaxlagrange: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help and --version
        return e.code if isinstance(e.code, int) else 0
    except BrokenPipeError:
        # Output piped into a reader that stopped early (`| head`): finish quietly, as the Python docs advise.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        print("jaxlagrange: interrupted", file=sys.stderr)
        return 130
