"""``jl.Trajectory``: saved states of a run (simulated or measured), with the run's failure report."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class Trajectory(NamedTuple):
    """A simulated (or measured) trajectory. ``S`` saved times, index 0 the initial state.

    t: ``(S,)``; q, qdot: ``(..., S, n)``; multipliers: ``(..., S, m)`` when constrained, else ``None``.
    ok: bool ``(...)``, the batch shape: ``True`` where the whole run stayed valid (finite states, solvable mass
      matrix, converged implicit steps, constraints held). failed_at: int ``(...)``: the saved index of the first
      saved state at or after the first failed step, ``-1`` where ``ok``. Both ``None`` for measured data.
    events: a ``jl.EventRecord`` of the run's events (``simulate(events=...)``), else ``None``.
    """

    t: Any
    q: Any
    qdot: Any
    multipliers: Any = None
    ok: Any = None
    failed_at: Any = None
    events: Any = None


class SimulationError(ValueError):
    """Raised by ``jl.raise_if_failed`` for a trajectory with failed batch elements."""


def raise_if_failed(traj: Trajectory) -> Trajectory:
    """Return ``traj`` if every batch element stayed valid; otherwise raise ``SimulationError`` naming the failed
    elements (batch indices) and the first time at which each went bad."""
    if traj.ok is None:
        return traj
    ok = np.asarray(traj.ok)
    if ok.all():
        return traj
    at = np.asarray(traj.failed_at)
    t = np.asarray(traj.t)
    if at.shape != ok.shape or not np.all((at[~ok] >= 0) & (at[~ok] < t.shape[0])):
        raise ValueError(
            f"raise_if_failed: failed_at must have the batch shape {ok.shape} of ok, with an index into the "
            f"{t.shape[0]} saved times where ok is False; got {at.tolist()}"
        )
    bad = np.argwhere(~ok) if ok.ndim else np.zeros((1, 0), int)
    q, v = np.asarray(traj.q), np.asarray(traj.qdot)
    shown = []
    for idx in bad[:5]:
        i = tuple(int(k) for k in idx)
        s = int(at[i]) if at.ndim else int(at)
        where = f"element {i[0] if len(i) == 1 else i}" if ok.ndim else "the trajectory"
        # the state saved there says which kind of failure it was: a finite one was stopped by a check (an
        # unconverged implicit step, a mass matrix no longer solvable, constraint drift, a runaway step)
        finite = bool(np.all(np.isfinite(q[i][s])) and np.all(np.isfinite(v[i][s])))
        why = "the state was still finite: a failed check" if finite else "the state went non-finite"
        shown.append(f"{where} by t = {t[s]:.6g} (saved index {s}; {why})")
    more = f", and {len(bad) - 5} more" if len(bad) > 5 else ""
    first = float(t[int(np.min(at[~ok]))])
    raise SimulationError(
        f"{len(bad)} of {max(ok.size, 1)} trajectories failed (non-finite state, singular mass matrix, "
        f"unconverged step or constraint drift), the first by t = {first:.6g}: {'; '.join(shown)}{more}. "
        "A smaller dt usually helps; the states up to the failure are kept in the trajectory."
    )
