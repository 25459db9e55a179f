"""``jaxlagrange run``: integrate a system (or a batch around its initial state), print a summary, write files.

The summary says how many trajectories failed (``Trajectory.ok``) and when; the diagnostics cover the ones that
did not, everything computed is still written, and the exit status is 3.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .._diagnostics import conservation, constraint_values, energies, momenta_along, relative_energy_error
from .._plot import _coord_names
from .._progress import AbstractProgressMeter, NoProgressMeter, TqdmProgressMeter
from ._load import build, parse_params, resolve_system
from ._options import (
    CLIError,
    distinct_files,
    nonneg_float,
    nonneg_int,
    output,
    positive_int,
    progress_options,
    save_every,
    size_message,
)
from ._options import initial_state as initial_state_of
from ._output import STDERR, indices, metadata, say, shown, vector, warn, write

FAILED = 3  # exit status when some trajectories failed


def register(sub, common) -> None:
    p = sub.add_parser("run", parents=[common], help="integrate a system, print a summary, write files and pictures")
    p.add_argument(
        "--batch", type=positive_int, default=None, metavar="B",
        help="B initial conditions around the default (element 0 is the default itself)",
    )  # fmt: skip
    p.add_argument(
        "--spread", type=nonneg_float, default=0.01, metavar="S",
        help="half-width of the uniform noise on q0 and qdot0 for --batch (default 0.01)",
    )  # fmt: skip
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed for --batch (default 0)")
    p.add_argument("--project", action="store_true", help="project a given --q0/--qdot0 onto the constraints")
    p.add_argument("--out", type=output("npz"), metavar="FILE.npz", help="write the trajectory and its metadata")
    p.add_argument("--plot", type=output("figure"), metavar="FILE.png", help="write a summary figure (.png, .pdf, ...)")
    p.add_argument("--animate", type=output("gif"), metavar="FILE.gif", help="write an animation (GIF only)")
    p.add_argument("--frames", type=positive_int, default=100, help="frames in the animation (default 100)")
    progress_options(p, None, "show a progress bar (default: when stderr is a terminal)", "never show a progress bar")
    p.set_defaults(func=main)


@dataclasses.dataclass(frozen=True, eq=False)
class _Timed(AbstractProgressMeter):
    """A meter that keeps the handles it starts: their marks give the compilation time (the first chunk) and the
    speed after it."""

    inner: AbstractProgressMeter
    handles: list = dataclasses.field(default_factory=list)

    @property
    def chunks(self) -> int:
        return self.inner.chunks

    def start(self, total: int, description: str = ""):
        handle = self.inner.start(total, description)
        self.handles.append(handle)
        return handle


def _initial_states(system, args, dtype, every: int):
    """``(q0, q̇0)``: ``(n,)``, or ``(B, n)`` with ``--batch`` (element 0 unperturbed, the others with uniform noise
    of half-width ``--spread``), projected onto the constraints when there are any and the state was changed."""
    import jaxlagrange as jl

    q0, qdot0 = initial_state_of(system, args)
    constrained = system.constraints is not None
    given = args.q0 is not None or args.qdot0 is not None
    if args.batch is not None:
        # the run's output is at least as large as the noise: refused before drawing it (a --batch of 10¹² would
        # otherwise fail inside NumPy, with a traceback)
        from .._checks import check_output_size

        try:
            check_output_size(args.batch, args.steps // every + 1, q0.size, 0, dtype, None, every)
        except ValueError as e:
            raise CLIError(size_message(str(e))) from None
        rng = np.random.default_rng(args.seed)
        noise = args.spread * rng.uniform(-1.0, 1.0, (2, args.batch, q0.size))
        noise[:, 0] = 0.0
        q0, qdot0 = q0 + noise[0], qdot0 + noise[1]
    if constrained and (args.batch is not None or (given and args.project)):
        q0, qdot0 = jl.project(system, None, q0.astype(dtype), qdot0.astype(dtype), args.t0)
    return np.asarray(q0, dtype), np.asarray(qdot0, dtype)


def main(args) -> int:
    import jax

    import jaxlagrange as jl

    distinct_files(args, "--out", "--plot", "--animate")
    source = resolve_system(args.system)
    every = save_every(args)
    system = build(source, parse_params(args.param, source))
    dtype = np.float32 if args.float32 else np.float64
    q0, qdot0 = _initial_states(system, args, dtype, every)
    batch = args.batch or 1

    show = STDERR.isatty() if args.progress is None else args.progress
    chunks = TqdmProgressMeter.chunks
    meter = _Timed(TqdmProgressMeter(chunks=chunks, file=STDERR) if show else NoProgressMeter(chunks=chunks))
    tic = time.perf_counter()
    try:
        traj = jl.simulate(
            system, q0, qdot0, dt=args.dt, steps=args.steps, t0=args.t0, method=args.method, save_every=every,
            progress=meter,
        )  # fmt: skip
        traj = jax.tree_util.tree_map(np.asarray, traj)  # waits for the run
    except ValueError as e:
        if system.constraints is not None and "constraint surface" in str(e) and not args.project:
            raise CLIError(f"{e} On the command line: add --project.") from None
        if "max_output_bytes" in str(e):
            raise CLIError(size_message(str(e))) from None
        raise
    total = time.perf_counter() - tic

    say(f"{system.name or source.name}: " + " ".join(f"{k}={shown(v)}" for k, v in system.params.items()))
    marks = meter.handles[0].marks if meter.handles else []
    say(*summary(system, traj, args, batch, total, marks))
    if args.out:
        extra = dict(batch=batch, spread=args.spread if args.batch else 0.0, seed=args.seed)
        meta = metadata(source, system, args, every, **extra)
        write(args.out, lambda: jl.save_trajectory(args.out, traj, **meta))
    if args.plot:
        write(args.plot, lambda: jl.plot_trajectory(system, traj, args.plot))
    if args.animate:
        write(args.animate, lambda: f"{jl.animate(system, traj, args.animate, frames=args.frames)} frames")
    failed = int(np.sum(~np.asarray(traj.ok)))
    if failed:
        warn(f"{failed} of {batch} trajectories failed (see the summary); exit status {FAILED}")
        return FAILED
    return 0


def _failures(traj, batch: int) -> tuple[np.ndarray, list[str]]:
    """The mask of batch elements that stayed valid, ``(B,)``, and the summary lines about the others."""
    ok = np.asarray(traj.ok).reshape(-1)
    if ok.all():
        return ok, []
    at = np.asarray(traj.failed_at).reshape(-1)
    bad = np.flatnonzero(~ok)
    first = int(bad[np.argmin(at[bad])])
    t = np.asarray(traj.t)
    which = f": batch elements {indices(bad)}" if batch > 1 else ""
    return ok, [
        f"FAILED: {bad.size} of {batch} trajector{'ies' if batch > 1 else 'y'} stopped being finite or valid{which}",
        f"  first failure at t = {t[at[first]]:g} (saved state {at[first]} of {t.size}"
        + (f", batch element {first}" if batch > 1 else "")
        + "); the states from there on are not meaningful (a smaller --dt may help)",
    ]


def _events(ev, batch: int) -> list[str]:
    """The summary lines about the run's events (``Trajectory.events``): how many, when, and the flags."""
    if ev is None:
        return []
    count = np.asarray(ev.count).reshape(-1)
    t = np.asarray(ev.t).reshape(count.size, -1)
    seen = t[np.isfinite(t)]
    per = f" ({count.min()}–{count.max()} per trajectory)" if batch > 1 else ""
    line = f"events: {int(count.sum())}{per}"
    if seen.size:
        line += f", first at t = {seen.min():g}, last kept at t = {seen.max():g}"
    flags = [
        f"{name} in {int(np.sum(np.asarray(flag)))}"
        for name, flag in (("stopped (terminal)", ev.stopped), ("overflow", ev.overflow), ("Zeno", ev.zeno))
        if np.any(np.asarray(flag))
    ]
    return [line + (f"; {', '.join(flags)}" if flags else "")]


def summary(system, traj, args, batch: int, total: float, marks) -> list[str]:
    """The lines printed after a run: steps and time, failures, energy drift, constraint residual, conserved
    momenta and the final state, over the batch elements that stayed valid."""
    t = np.asarray(traj.t)
    lines = [
        f"integrated {args.steps} steps of dt={args.dt:g} with {args.method}"
        + (f", batch of {batch}" if batch > 1 else "")
        + f": t = {t[0]:g} → {t[-1]:g}, {t.size} saved states"
    ]
    if len(marks) >= 3 and marks[-1][1] > marks[1][1]:
        rate = batch * (marks[-1][0] - marks[1][0]) / (marks[-1][1] - marks[1][1])
        per = " (batch × steps / s)" if batch > 1 else ""
        lines.append(
            f"speed: {rate:.3g} steps/s{per} after compilation "
            f"(first chunk with compilation {marks[1][1]:.2f} s, total {total:.2f} s)"
        )
    else:
        lines.append(f"time: {total:.2f} s, compilation included (too short a run to measure a speed)")
    ok, failed = _failures(traj, batch)
    lines += failed
    lines += _events(traj.events, batch)
    if not ok.any():
        return lines
    S, n = np.shape(traj.q)[-2:]
    q, v = np.asarray(traj.q).reshape(-1, S, n)[ok], np.asarray(traj.qdot).reshape(-1, S, n)[ok]
    good = type(traj)(t, q, v)
    valid = int(ok.sum())
    over = f" (over the {valid} valid trajector{'ies' if valid > 1 else 'y'})" if failed else ""
    cons = conservation(system, q[0, 0], v[0, 0])
    E = energies(system, good)
    if cons.energy:
        err, relative = relative_energy_error(E)
        what = "max |E−E0|/|E0|" if relative else "max |E−E0|"
        lines.append(f"energy drift: {what} = {np.max(np.abs(err)):.3g}  (E0 = {E[0, 0]:.9g}){over}")
    else:
        lines.append(f"energy: not conserved ({cons.why_not}); E = {E[0, 0]:.6g} → {E[0, -1]:.6g}")
    if system.constraints is not None:
        C = constraint_values(system.constraints, good)
        lines.append(f"constraint residual: max |C| = {np.max(np.abs(C)):.3g}{over}")
    if cons.cyclic:
        names = _coord_names(system, n)
        p = momenta_along(system, good)
        lines.append("conserved momenta (cyclic coordinates):")
        for i in cons.cyclic:
            drift = np.max(np.abs(p[..., i] - p[:, :1, i]))
            lines.append(f"  p_{names[i]}: {p[0, 0, i]:.9g} → {p[0, -1, i]:.9g}  (max change {drift:.3g})")
    element = int(np.flatnonzero(ok)[0])
    which = f" (batch element {element})" if batch > 1 else ""
    lines.append(f"final state{which}: q = {vector(q[0, -1])}")
    lines.append(f"{' ' * (len('final state') + len(which))}  qdot = {vector(v[0, -1])}")
    return lines
