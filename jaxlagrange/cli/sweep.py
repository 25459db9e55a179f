"""``jaxlagrange sweep``: one system for several values of one parameter, with ``jl.sweep``; the final states."""

from __future__ import annotations

import inspect
import time

import numpy as np

from .._plot import _coord_names
from ._load import build, check_param_name, convert, signature, split_param
from ._load import resolve_system as resolve
from ._options import CLIError, initial_state, output, save_every, size_message
from ._output import metadata, say, warn, write
from .run import FAILED


def register(sub, common) -> None:
    p = sub.add_parser(
        "sweep",
        parents=[common],
        help="run one system for several values of one parameter",
        description="Run SYSTEM once per value of one parameter given as --param NAME=V1,V2,... (the other --param"
        " options are fixed), with jl.sweep, and print the final states.",
    )
    p.add_argument(
        "--out", type=output("npz"), metavar="FILE.npz", help="write the swept trajectories (q of shape (P, S, n))"
    )
    p.set_defaults(func=main)


def _split(args, source):
    """``(fixed, name, values)``: the ``--param`` values kept fixed, and the one parameter given several values."""
    known, var_kw = signature(source.factory)
    fixed, swept, tuples = {}, None, []
    for item in args.param or []:
        name, text = split_param(item)
        check_param_name(name, source, known, var_kw)
        default = known.get(name, inspect.Parameter.empty)
        values = [v for v in text.split(",") if v.strip()]
        if len(values) > 1 and not isinstance(default, (tuple, list)):  # a tuple parameter takes its commas
            if swept is not None:
                raise CLIError(f"sweep one parameter at a time: both {swept[0]} and {name} have several values")
            if isinstance(default, (bool, int)) and not isinstance(default, float):
                raise CLIError(f"cannot sweep {name}: it is an integer parameter and changes the system's shape")
            swept = (name, [float(convert(name, v, 0.0)) for v in values])
        else:
            if len(values) > 1:
                tuples.append(name)
            fixed[name] = convert(name, text, default)
    if swept is None:
        if tuples:
            raise CLIError(
                f"cannot sweep {tuples[0]}: it is a tuple parameter, so {tuples[0]}=V1,V2,... is one value of it; "
                "only scalar parameters can be swept"
            )
        raise CLIError("sweep needs one parameter with several values: --param NAME=V1,V2,...")
    return fixed, *swept


def main(args) -> int:
    import jax

    import jaxlagrange as jl

    source = resolve(args.system)
    every = save_every(args)
    fixed, name, values = _split(args, source)
    dtype = np.float32 if args.float32 else np.float64
    base = build(source, fixed)
    q0, qdot0 = (x.astype(dtype) for x in initial_state(base, args))
    for v in values:  # build each once with concrete values, so that a bad value is a clear error
        build(source, {**fixed, name: v})

    def model(value):
        return source.factory(**fixed, **{name: value})

    tic = time.perf_counter()
    try:
        traj = jl.sweep(
            model, np.asarray(values, dtype), q0, qdot0, dt=args.dt, steps=args.steps, t0=args.t0,
            method=args.method, save_every=every,
        )  # fmt: skip
    except ValueError as e:
        if "max_output_bytes" in str(e):
            raise CLIError(size_message(str(e))) from None
        raise
    traj = jax.tree_util.tree_map(np.asarray, traj)
    elapsed = time.perf_counter() - tic

    names = _coord_names(base, base.n)
    say(
        f"{base.name or source.name}: sweep of {name} over {len(values)} values, {args.steps} steps of dt={args.dt:g}"
        f" with {args.method} ({len(values) * args.steps / elapsed:.3g} steps/s, compilation included)",
        f"final states at t = {float(traj.t[-1]):g}:",
        f"{name:>12}  " + "  ".join(f"{c:>12}" for c in names) + "  " + "  ".join(f"{c + 'dot':>12}" for c in names),
    )
    ok, at = np.asarray(traj.ok), np.asarray(traj.failed_at)
    for i, v in enumerate(values):
        row = "  ".join(f"{x:12.6g}" for x in traj.q[i, -1]) + "  " + "  ".join(f"{x:12.6g}" for x in traj.qdot[i, -1])
        note = "" if ok[i] else f"  FAILED at t = {traj.t[at[i]]:g}"
        say(f"{v:12.6g}  {row}{note}")
    if args.out:
        meta = metadata(source, base, args, every, swept=name, values=np.asarray(values, dtype))
        write(args.out, lambda: jl.save_trajectory(args.out, traj, **meta))
    if not ok.all():
        warn(f"{int(np.sum(~ok))} of {len(values)} runs failed (marked FAILED); exit status {FAILED}")
        return FAILED
    return 0
