"""``jaxlagrange fit``: parameters of a system from a trajectory file, with ``jl.fit``; a table, JSON, a figure."""

from __future__ import annotations

import inspect
import json
import os
import time
import warnings
from collections import namedtuple
from typing import Any

import numpy as np

from .._integrators import METHODS
from .._shooting import grid_indices as _grid_indices
from .._shooting import window_plan as _windows
from ._load import Source, build, check_param_name, convert, load_data, resolve_system, signature, split_param
from ._options import CLIError, ParamAction, distinct_files, output, positive_float, positive_int, progress_options
from ._output import STDERR, say, shown, strict_json, warn, write


def register(sub, common) -> None:
    import jaxlagrange as jl

    p = sub.add_parser(
        "fit",
        help="fit parameters of a system to a trajectory file",
        description="Fit the parameters named by --fit so that SYSTEM reproduces the trajectory in --data, with"
        " jl.fit (multiple shooting: windows of --window observation intervals, each integrated from its own"
        " observed state; Levenberg–Marquardt, Gauss–Newton, L-BFGS or Adam on the squared misfit). The table gives"
        " standard errors, 95% Student-t intervals and whether the data determine each parameter. The model is"
        " the factory called with the fitted values and the fixed --param values"
        " (the factory's defaults for the rest).",
    )
    p.add_argument("system", metavar="SYSTEM", help="a catalog name ('jaxlagrange list') or path/to/file.py:factory")
    p.add_argument(
        "--data", required=True, metavar="FILE.npz",
        help="the observations: a file from 'jaxlagrange run --out', or any .npz with t (S,) and q (..., S, n)"
        " (qdot optional)",
    )  # fmt: skip
    p.add_argument(
        "--fit", action="append", metavar="NAME[,NAME...]",
        help="the factory parameters to fit (repeatable); they start from --param NAME=VALUE or the defaults",
    )  # fmt: skip
    p.add_argument(
        "--param",
        action=ParamAction,
        metavar="NAME=VALUE",
        help="a parameter's value: fixed, or the start of a fitted one",
    )
    p.add_argument(
        "--dt", type=positive_float, default=None,
        help="integration step (default: the data file's step, else the smallest spacing of t)",
    )  # fmt: skip
    defaults = {k: v.default for k, v in inspect.signature(jl.fit).parameters.items()}
    p.add_argument("--steps", type=positive_int, default=None, help=f"optimizer steps (default {defaults['steps']})")
    p.add_argument(
        "--window", type=positive_int, default=10, metavar="W",
        help="observation intervals per shooting window (default 10; W >= the number of intervals: one window)",
    )  # fmt: skip
    p.add_argument(
        "--method", choices=sorted(METHODS), default=None, help="integrator (default: the data file's, else rk4)"
    )
    p.add_argument("--positive", action="store_true", help="fit the parameters as exp(u): they stay positive")
    p.add_argument(
        "--optimizer", choices=("auto", "levenberg_marquardt", "gauss_newton", "lbfgs", "adam"), default="auto",
        help="auto (default: Levenberg–Marquardt for up to 500 parameters, else L-BFGS), levenberg_marquardt, "
        "gauss_newton, lbfgs (with a line search), or adam (with a cosine schedule, for many parameters)",
    )  # fmt: skip
    p.add_argument(
        "--learning-rate", type=positive_float, default=None, metavar="LR",
        help=f"Adam's peak step size (default {defaults['learning_rate']:g})",
    )  # fmt: skip
    p.add_argument(
        "--out", type=output("json"), metavar="FILE.json",
        help="write the fitted and starting values, the loss history and the settings (strict JSON: an infinite "
        "or NaN number, such as the standard error of an undetermined parameter, is written as null)",
    )  # fmt: skip
    p.add_argument(
        "--plot", type=output("figure"), metavar="FILE.png",
        help="write the loss history and the observed vs refitted trajectory",
    )  # fmt: skip
    progress_options(p, True, "print the loss as it goes (default, on stderr)", "print only the result")
    p.set_defaults(func=main)


def _fit_dt(traj, meta: dict, given: float | None, path: str) -> float:
    """The integration step of the fit: ``--dt``, else the data file's own step (so a synthetic run is refitted
    with the discretization that made it), else the smallest spacing of ``t``; every observation time must lie on
    its grid (``jl.fit``'s own check, run here before any work)."""
    t = np.asarray(traj.t, dtype=float)
    file_dt = meta.get("dt")
    if given is not None:
        dt, what = float(given), "--dt"
    elif isinstance(file_dt, (int, float)) and not isinstance(file_dt, bool) and file_dt > 0:
        dt, what = float(file_dt), "the data file's step"
    else:
        dt, what = float(np.min(np.diff(t))), "the smallest spacing of t"
    try:
        _grid_indices(t, dt)
    except ValueError as e:
        raise CLIError(f"{path}: {e} (dt from {what}; pass --dt)") from None
    return dt


def _fit_start(name: str, text: str | None, default: Any):
    """The starting value of a fitted parameter: a float, or a float array for a tuple parameter."""
    if isinstance(default, (bool, str)):
        kind = "a switch" if isinstance(default, bool) else "a string parameter"
        raise CLIError(f"cannot fit {name}: it is {kind}")
    if isinstance(default, int):
        raise CLIError(f"cannot fit {name}: it is an integer parameter and sets the system's shape")
    if text is not None:
        value = convert(name, text, default)
    elif default is None or default is inspect.Parameter.empty:
        raise CLIError(f"{name} has no default value to start the fit from: give one with --param {name}=VALUE")
    else:
        value = default
    if isinstance(value, (tuple, list)):
        if not value or any(isinstance(v, (bool, str)) or not isinstance(v, (int, float)) for v in value):
            raise CLIError(f"cannot fit {name}={shown(value)}: a fitted parameter needs numbers")
        return np.asarray(value, dtype=float)
    if isinstance(value, (bool, str)) or value is None:
        raise CLIError(f"cannot fit {name}={value!r}: a fitted parameter needs a number")
    return float(value)


def _fit_parameters(args, source: Source):
    """``(names, start, fixed)`` from ``--fit`` and ``--param``: the fitted names in order, their starting values,
    and the other ``--param`` values, kept fixed."""
    known, var_kw = signature(source.factory)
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
        name, text = split_param(item)
        check_param_name(name, source, known, var_kw)
        texts[name] = text
    for name in names:
        check_param_name(name, source, known, var_kw)
    start = {name: _fit_start(name, texts.get(name), known.get(name, inspect.Parameter.empty)) for name in names}
    fixed = {
        name: convert(name, text, known.get(name, inspect.Parameter.empty))
        for name, text in texts.items()
        if name not in start
    }
    return names, start, fixed


def _fit_warnings(this: str, system, meta: dict, names, path: str) -> list[str]:
    """Mismatches between the data file and the model that are allowed but likely mistakes."""
    out = []
    made_by = meta.get("system")
    if made_by is not None and made_by != this:
        out.append(f"{path} was made by {made_by!r}; fitting {this!r} to it")
    coords = [str(c) for c in meta.get("coords") or []]
    if coords and system.coords and coords != list(system.coords):
        out.append(f"{path} has coordinates ({', '.join(coords)}), {this} has ({', '.join(system.coords)})")
    if made_by == this:
        for key, value in dict(meta.get("params") or {}).items():
            mine = system.params.get(key)
            if key in names or mine is None or not isinstance(value, (int, float)) or isinstance(value, bool):
                continue
            if np.ndim(mine) == 0 and not np.isclose(float(np.asarray(mine)), value, rtol=1e-12, atol=0.0):
                out.append(
                    f"the data were made with {key}={shown(value)} but the fit keeps {key}={shown(mine)} fixed"
                    f" (set it with --param {key}={shown(value)})"
                )
    return out


def _rollout(model, res, traj, dt: float, method: str) -> np.ndarray:
    """``q (S, n)`` at the observation times: the fitted model integrated in one run (``jl.fit``'s own grid, as a
    single window) from the first window's initial state of trajectory 0."""
    import jaxlagrange as jl

    t = np.asarray(traj.t, dtype=float)
    _, _, offsets, _, stride, n_saves = _windows(_grid_indices(t, dt), None)
    n = np.shape(traj.q)[-1]
    q0 = np.asarray(res.initial_states.q).reshape(-1, n)[0]
    v0 = np.asarray(res.initial_states.qdot).reshape(-1, n)[0]
    run = jl.simulate(
        model(res.params), q0, v0, dt=dt, steps=n_saves * stride, t0=t[0], method=method, save_every=stride
    )
    return np.asarray(run.q)[offsets[0]]


# what main fits: the system (source, instance at the start, name), the parameters (fitted, their start, fixed, kept),
# the data (trajectory, metadata, times, coordinates per state), jl.fit's options (lr: Adam's learning rate), and
# model(p) the system at p
_Job = namedtuple("_Job", "source base this names start fixed kept traj meta t n_data dt steps lr method model")


def main(args) -> int:
    # the stages: read the system and the data, fit (the warnings and the progress reported as they come), the
    # table of the fitted values, then --out and --plot
    distinct_files(args, "--data", "--out", "--plot")
    job = _job(args)
    res = _fit(job, args)
    fitted = {k: np.asarray(v, dtype=float) for k, v in res.params.items()}
    in_file = dict(job.meta.get("params") or {}) if job.meta.get("system") == job.this else {}
    _table(job.names, job.start, fitted, res, in_file)
    say(
        f"final loss {res.loss:.6g} after {res.steps} optimizer steps; wall time {res.wall_time:.2f} s"
        " (compilation included)",
        "as options: "
        + " ".join(f"--param {k}=" + ",".join(f"{x:.10g}" for x in np.atleast_1d(v)) for k, v in fitted.items()),
    )
    if args.out:
        _write_record(job, args, res, fitted)
    if args.plot:
        from .._plot import plot_fit

        q_fit = _rollout(job.model, res, job.traj, job.dt, job.method)
        q_obs = np.asarray(job.traj.q).reshape(-1, job.t.size, job.n_data)[0]
        deviation = np.max(np.abs(q_fit - q_obs))
        say(f"one run of the refitted model from the first state: max |q − q_observed| = {deviation:.3g}")
        title = f"{job.this}: fit of {', '.join(job.names)} to {os.path.basename(args.data)}"
        write(args.plot, lambda: plot_fit(job.base, job.traj, q_fit, res, args.plot, title=title))
    return 0


def _job(args) -> _Job:
    """The system, the data and jl.fit's options read from ``args`` and checked against each other, and one line
    on what is fitted to what."""
    import jaxlagrange as jl

    source = resolve_system(args.system)
    names, start, fixed = _fit_parameters(args, source)
    traj, meta = load_data(args.data)
    base = build(source, {**fixed, **start})  # concrete values first: a bad start is a clear error
    this = base.name or source.name
    n_data = np.shape(traj.q)[-1]
    if base.q0 is not None and base.n != n_data:
        raise CLIError(
            f"{args.data!r} has {n_data} coordinate{'s' if n_data != 1 else ''} per state, {this} has {base.n}"
        )
    dt = _fit_dt(traj, meta, args.dt, args.data)
    defaults = {k: p.default for k, p in inspect.signature(jl.fit).parameters.items()}
    steps = args.steps if args.steps is not None else defaults["steps"]
    if args.learning_rate is not None and args.optimizer != "adam":
        raise CLIError("--learning-rate sets Adam's step size: add --optimizer adam (L-BFGS needs none)")
    learning_rate = args.learning_rate if args.learning_rate is not None else defaults["learning_rate"]
    method = args.method or (meta.get("method") if meta.get("method") in METHODS else "rk4")
    for line in _fit_warnings(this, base, meta, names, args.data):
        warn(line)

    def model(p):
        return source.factory(**fixed, **p)

    kept = {k: v for k, v in base.params.items() if k not in names}
    t = np.asarray(traj.t)
    B = int(np.prod(np.shape(traj.q)[:-2]))
    say(
        f"{this}: fitting {', '.join(names)} to {t.size} observed states"
        + (f" × {B} trajectories" if B > 1 else "")
        + f" (t = {t[0]:g} → {t[-1]:g}{'' if traj.qdot is not None else ', positions only'})"
        + f" with {method}, dt = {dt:g}, windows of {min(args.window, t.size - 1)} intervals,"
        + f" {steps} {args.optimizer} steps"
    )
    if kept:
        say("fixed: " + " ".join(f"{k}={shown(v)}" for k, v in kept.items()))
    return _Job(source, base, this, names, start, fixed, kept, traj, meta, t, n_data, dt, steps, learning_rate, method,
                model)  # fmt: skip


def _fit(job: _Job, args):
    """``jl.fit`` on the job, warnings (and each step, with ``--progress``) printed as they come."""
    import jax

    import jaxlagrange as jl

    tic = time.perf_counter()
    width = len(str(job.steps))

    def report_warnings():  # the warnings recorded so far by the catch_warnings block below
        while caught:
            warn(str(caught.pop(0).message))

    def callback(step, loss, params):
        report_warnings()
        values = "  ".join(f"{k}={shown(np.asarray(v))}" for k, v in params.items())
        elapsed = time.perf_counter() - tic
        print(f"fit: step {step:>{width}}/{job.steps}  loss {loss:.6g}  {values}  ({elapsed:.1f} s)", file=STDERR)

    untraceable = (
        jax.errors.ConcretizationTypeError,
        jax.errors.TracerArrayConversionError,
        jax.errors.TracerIntegerConversionError,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        try:
            res = jl.fit(
                job.model, job.start, job.traj, dt=job.dt, optimizer=None if args.optimizer == "auto" else
                args.optimizer, steps=job.steps, method=job.method, window=args.window, positive=args.positive,
                learning_rate=job.lr, callback=callback if args.progress else None,
            )  # fmt: skip
        except (ValueError, *untraceable) as e:
            if not (isinstance(e, untraceable) or isinstance(e.__cause__, untraceable)):
                raise
            raise CLIError(
                f"cannot fit the parameters of {job.source.name}: its factory looks at their values (an 'if' or a"
                " float() on a parameter), which jl.fit cannot trace; check values only when they are concrete"
            ) from None
        report_warnings()
    return res


def _write_record(job: _Job, args, res, fitted: dict) -> None:
    """``--out``: the fit as strict JSON (fitted values, uncertainty, identifiability, convergence, options)."""
    import jaxlagrange as jl

    from .._io import _jsonable, atomic_write

    kept = job.kept
    record = {
        "format": 1, "system": job.this, "source": job.source.spec, "data": args.data,
        "fitted": {k: v.tolist() for k, v in fitted.items()},
        "start": {k: np.asarray(v).tolist() for k, v in job.start.items()},
        "fixed": _jsonable("fixed", {k: (list(v) if isinstance(v, tuple) else v) for k, v in kept.items()}),
        "loss": res.loss, "steps": res.steps, "wall_time": res.wall_time,
        "grad_norm": {k: np.asarray(v).tolist() for k, v in res.grad_norm.items()},
        "losses": np.asarray(res.losses, dtype=float).tolist(),
        "dt": job.dt, "method": job.method, "window": args.window, "positive": bool(args.positive),
        "optimizer": res.optimizer, **({"learning_rate": job.lr} if args.optimizer == "adam" else {}),
        "stderr": {k: np.asarray(v).tolist() for k, v in res.stderr.items()},
        "covariance": np.asarray(res.covariance).tolist(), "unidentified": list(res.unidentified),
        "interval95": {k: [np.asarray(b).tolist() for b in v] for k, v in res.interval(0.95).items()},
        "identifiability": {k: np.asarray(v).tolist() for k, v in res.identifiability.items()},
        "converged": bool(res.converged), "convergence": res.convergence._asdict(), "dof": res.dof,
        "version": jl.__version__,
    }  # fmt: skip
    text = json.dumps(strict_json(record), indent=2, allow_nan=False) + "\n"
    write(args.out, lambda: atomic_write(args.out, lambda f: f.write(text.encode())))


def _table(names, start, fitted, res, in_file: dict) -> None:
    """One row per fitted entry: start, fitted value, standard error, the 95 % Student-t interval, whether the data
    determine it (``determined``, ``weak``: relative standard error above 1 or at the noise level, ``undetermined``),
    the value in the data file, and the gradient norm."""
    rows = []
    ci = res.interval(0.95) if res.stderr is not None else None
    for name in names:
        s0, f1 = np.atleast_1d(start[name]), np.atleast_1d(fitted[name])
        g = np.atleast_1d(np.asarray(res.grad_norm[name]))
        err = np.atleast_1d(np.asarray(res.stderr[name], dtype=float)) if res.stderr is not None else None
        ref = np.atleast_1d(np.asarray(in_file[name], dtype=float)) if name in in_file else None
        lo, hi = (np.atleast_1d(np.asarray(b, dtype=float)) for b in ci[name]) if ci is not None else (None, None)
        status = np.atleast_1d(np.asarray(res.identifiability[name])) if res.identifiability is not None else None
        for i in range(f1.size):
            label = name if np.ndim(start[name]) == 0 else f"{name}[{i}]"
            file_value = f"{ref[i]:.8g}" if ref is not None and ref.size == f1.size else "-"
            pm = "-" if err is None else ("undetermined" if not np.isfinite(err[i]) else f"{err[i]:.2g}")
            interval = "-" if lo is None or not np.isfinite(err[i]) else f"[{lo[i]:.6g}, {hi[i]:.6g}]"
            state = "-" if status is None else str(status[i])
            rows.append(
                (
                    label,
                    f"{s0[i]:.8g}",
                    f"{f1[i]:.10g}",
                    pm,
                    interval,
                    state,
                    file_value,
                    f"{g[min(i, g.size - 1)]:.2g}",
                )
            )
    header = ("parameter", "start", "fitted", "± stderr", "95% interval", "status", "in data file", "|grad|")
    widths = [max(len(r[j]) for r in [header, *rows]) for j in range(len(header))]
    for r in [header, *rows]:
        say(f"{r[0]:<{widths[0]}}  " + "  ".join(f"{r[j]:>{widths[j]}}" for j in range(1, len(header))))
    c = res.convergence
    if c is not None:
        say(
            (
                f"converged: the Gauss–Newton step left is {c.offset:.2g} standard errors long"
                if c.offset <= c.gtol
                else f"converged: the Gauss–Newton step left changes no unknown by more than {c.step:.2g} relative"
            )
            if res.converged
            else f"NOT converged ({c.reason}; step left {c.offset:.2g} standard errors > {c.gtol:g}): the standard"
            " errors and intervals are computed away from an optimum"
        )
