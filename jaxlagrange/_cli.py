"""The ``jaxlagrange`` command: list the catalog, run a system, sweep a parameter.

    jaxlagrange list
    jaxlagrange run double_pendulum --plot dp.png --animate dp.gif
    jaxlagrange run my_system.py:make --param g=3.7 --batch 64 --steps 20000 --out run.npz
    jaxlagrange sweep plane_pendulum --param l=0.5,1,2 --steps 5000

Every subcommand is a function ``_cmd_<name>(args) -> int`` registered in ``build_parser``; a new one (``fit``)
adds a subparser that reuses the ``_system_options`` parent and ``_resolve_system``. Bad input ends in one line on
stderr and exit status 2, never a traceback: errors raised here (``CLIError``) and the library's ``ValueError``s
both go that way.
"""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import inspect
import math
import os
import sys
import time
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
        import systems
    except ImportError as e:
        raise CLIError(f"the system catalog (package 'systems') cannot be imported: {e}") from None
    catalog = getattr(systems, "catalog", None)
    if catalog is None:
        # Seen with an editable install made before systems/ had an __init__.py: a namespace package is found.
        where = ", ".join(getattr(systems, "__path__", [])) or "?"
        raise CLIError(f"the package 'systems' found at {where} has no catalog(); reinstall jaxlagrange")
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
