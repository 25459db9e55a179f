"""Events: where a trajectory meets a surface ``g(q, q̇, t) = 0``, and what happens there (an impact, a switch).

An event is data with a guard: ``jl.Event(guard, reset=… | restitution=…, direction, terminal)``. The guard says
where, the reset (or Newton's restitution law) what. ``simulate(events=…)`` and ``poincare_section`` share the one
crossing locator of this module (a section is an event that records and does not reset).

**Where.** A fixed step from ``(q, q̇)`` at ``t`` of length ``τ`` is a smooth map ``Φ_τ`` (RK4's step is a
polynomial in ``τ``). A step of length ``h`` whose guard changes sign in the asked direction, ``g(Φ₀) g(Φ_h) < 0``,
holds an event at the root ``τ*`` of ``G(τ) = g(Φ_τ(q, q̇, t), t + τ)`` in ``(0, h]``: found by Newton's method from
the secant guess, safeguarded by the sign-change bracket (``locate``). The event state is the integrator's own
step of length ``τ*``: no interpolant, the event lies on the guard to rounding and on the integrator's own discrete
trajectory.

**The derivative of the event time** is written once, in ``locate``: the Newton iterate is a constant
(``stop_gradient``) ``τ̄``, and one more Newton step is taken with derivatives on,
``τ = τ̄ − G(τ̄)/G'(τ̄)`` (``G'`` held constant). Its value is ``τ̄`` to rounding (``G(τ̄) ≈ 0``) and its derivative
with respect to anything ``G`` depends on (the state, a parameter the guard or the dynamics close over) is the
implicit-function derivative ``dτ = −∂G/G'``: the exact derivative of the discrete map, the saltation term
included, in forward and reverse mode alike.

**What.** ``reset(q, q̇, t) -> (q⁺, q̇⁺)``, any map; or ``restitution=e``, Newton's impact law along
``n = ∂g/∂q`` in the metric of the mass matrix ``M = ∂²L/∂q̇∂q̇``:

    ``q̇⁺ = q̇⁻ − (1 + e) (n·q̇⁻) / (nᵀ M⁻¹ n) · M⁻¹ n``,  so that  ``n·q̇⁺ = −e n·q̇⁻``,

the impulsive form of the seed's multiplier equations (an impulse ``Λ n`` with ``M Δq̇ = Λ n``); ``e = 1`` keeps
the energy, ``e = 0`` is perfectly plastic. ``M⁻¹ n`` is the project's plain-``jnp`` solve (``_linalg``: no LAPACK
call inside the loop).

Then the rest of the step, ``h − τ*``, is integrated from the reset state, and searched again: up to
``MAX_PER_STEP`` events per step, in time order; a step that needs more is a Zeno sequence (impacts piling up),
flagged in the record and finished without further events.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._dynamics import mass
from ._linalg import solve as linear_solve
from ._motion import solve as accelerations
from ._pytree import is_tracer

__all__ = ["Event", "EventRecord", "MAX_EVENTS", "MAX_PER_STEP", "locate"]

#: the default ``max_events``: slots of the event record per trajectory
MAX_EVENTS = 32
#: events handled within one step; a step that needs more is flagged as Zeno (``EventRecord.zeno``)
MAX_PER_STEP = 8
# Safeguarded Newton iterations (then the implicit-function step, a sixth): from the secant guess a smooth guard
# reaches rounding in 3–4; a step that leaves the bracket bisects instead. 5 rather than 8: the elbow stop's run
# went from 4.2× to 3.3× the run without events (bench_events.py --quick, at loads 7 and 4), every test unchanged.
_NEWTON_ITERS = 5


def _as_direction(direction, name: str = "direction") -> int:
    """``direction`` as a Python int in (−1, 0, 1): accepts NumPy and concrete JAX scalars."""
    if is_tracer(direction) or isinstance(direction, bool):
        raise ValueError(f"{name} must be -1, 0 or 1 (a concrete integer), got {direction!r}")
    try:
        d = np.asarray(direction)
    except Exception:  # noqa: BLE001 - any unconvertible object gets the same one-line refusal
        raise ValueError(f"{name} must be -1, 0 or 1, got {direction!r}") from None
    if d.shape != () or d.dtype.kind not in "iuf" or float(d) not in (-1.0, 0.0, 1.0):
        raise ValueError(f"{name} must be -1, 0 or 1, got {direction!r}")
    return int(d)


@dataclasses.dataclass(frozen=True, eq=False)
class Event:
    """An event: a crossing of ``guard(q, q̇, t) = 0``, and the map applied there.

    Args:
      guard: ``g(q, qdot, t) -> ()``, a real scalar. It may close over traced values (parameters to fit).
      reset: ``(q, qdot, t) -> (q_plus, qdot_plus)``, each ``(n,)``: any map at the event (a velocity reversal, a
        walker's leg swap).
      restitution: ``e`` in ``[0, 1]``: Newton's law along ``n = ∂g/∂q`` in the metric of ``M``,
        ``q̇⁺ = q̇⁻ − (1 + e)(n·q̇⁻)/(nᵀM⁻¹n) M⁻¹n`` (a float or a traced value, to fit). Give exactly one of
        ``reset`` and ``restitution``.
      direction: ``-1`` (default) a crossing from ``g > 0`` to ``g ≤ 0`` (a ball reaching the floor), ``+1`` the
        reverse, ``0`` both.
      terminal: stop the trajectory at the event: the states saved after it hold the post-reset state, and
        ``Trajectory.events.stopped`` is ``True``.

    An ``Event`` is an immutable pytree: array leaves of ``guard``/``reset`` (a ``jax.tree_util.Partial``, a
    ``jl.System``-like pytree) and ``restitution`` are data, so a new value recompiles nothing. A fresh ``lambda``
    is a new function to the compile cache: define guards once, outside loops.
    """

    guard: Callable
    reset: Callable | None = dataclasses.field(default=None, kw_only=True)
    restitution: Any = dataclasses.field(default=None, kw_only=True)
    direction: int = dataclasses.field(default=-1, kw_only=True)
    terminal: bool = dataclasses.field(default=False, kw_only=True)

    def __post_init__(self):
        if not callable(self.guard):
            raise TypeError(
                f"Event: guard must be callable as guard(q, qdot, t) -> (), got {type(self.guard).__name__}"
            )
        if (self.reset is None) == (self.restitution is None):
            raise ValueError(
                "Event: give exactly one of reset=(q, qdot, t) -> (q_plus, qdot_plus) and restitution=e "
                f"(got {'both' if self.reset is not None else 'neither'})"
            )
        if self.reset is not None and not callable(self.reset):
            raise TypeError(f"Event: reset must be callable as reset(q, qdot, t), got {type(self.reset).__name__}")
        if self.restitution is not None and not is_tracer(self.restitution):
            try:
                e = np.asarray(self.restitution)
            except Exception:  # noqa: BLE001
                e = np.asarray(np.nan)
            if e.shape != () or e.dtype.kind not in "iuf" or not 0.0 <= float(e) <= 1.0:
                raise ValueError(f"Event: restitution must be a real number in [0, 1], got {self.restitution!r}")
        object.__setattr__(self, "direction", _as_direction(self.direction, "Event: direction"))
        if not isinstance(self.terminal, (bool, np.bool_)):
            raise TypeError(f"Event: terminal must be True or False, got {self.terminal!r}")
        object.__setattr__(self, "terminal", bool(self.terminal))


def _flatten(ev: Event):
    return (ev.guard, ev.reset, ev.restitution), (ev.direction, ev.terminal)


def _unflatten(aux, children) -> Event:
    # no __init__: JAX unflattens with placeholders and tracers, which the checks must not see
    ev = object.__new__(Event)
    for name, value in zip(("guard", "reset", "restitution"), children):
        object.__setattr__(ev, name, value)
    object.__setattr__(ev, "direction", aux[0])
    object.__setattr__(ev, "terminal", aux[1])
    return ev


jax.tree_util.register_pytree_node(Event, _flatten, _unflatten)


class EventRecord(NamedTuple):
    """The events of a run, ``Trajectory.events``; ``...`` is the batch shape, ``K = max_events``.

    t: ``(..., K)`` event times. q: ``(..., K, n)`` the positions after the reset. qdot: ``(..., K, n)`` the
      velocities after the reset. qdot_before: ``(..., K, n)`` before it. Unused slots are NaN.
    which: ``(..., K)`` int, the index in ``events`` of the event that fired; ``-1`` in unused slots.
    count: ``(...)`` int, the events that fired (it may exceed ``K``: only the first ``K`` are kept).
    overflow: ``(...)`` bool, ``count > K``. zeno: ``(...)`` bool, a step needed more than ``MAX_PER_STEP`` events
      (impacts piling up); that step was finished without further events.
    stopped: ``(...)`` bool, a terminal event fired: the run stopped at ``t[count − 1]`` and the later saved states
      are the post-reset state.
    """

    t: Any
    q: Any
    qdot: Any
    qdot_before: Any
    which: Any
    count: Any
    overflow: Any
    zeno: Any
    stopped: Any


def as_events(events) -> tuple[Event, ...] | None:
    """``events`` as a non-empty tuple of ``Event`` (a single ``Event`` is accepted), ``None`` for none."""
    if events is None:
        return None
    if isinstance(events, Event):
        return (events,)
    if not isinstance(events, Sequence) or isinstance(events, str):
        raise TypeError(f"events must be a list of jl.Event, got {type(events).__name__}")
    events = tuple(events)
    for i, ev in enumerate(events):
        if not isinstance(ev, Event):
            raise TypeError(f"events[{i}] must be a jl.Event(guard, reset=... or restitution=...), got {ev!r}")
    return events or None


def _trial(name: str, fn, q, qdot, t):
    """``jax.eval_shape(fn, q, qdot, t)``, a failure turned into a one-line ``ValueError`` naming ``name``."""
    try:
        return jax.eval_shape(fn, q, qdot, t)
    except (TypeError, IndexError, ValueError, AttributeError) as e:
        raise ValueError(
            f"{name}(q, qdot, t) failed on a state of shape ({q.shape[-1]},): {type(e).__name__}: {e}"
        ) from None


def check_events(events: tuple[Event, ...], q, qdot, t) -> None:
    """Trace every guard and reset once on one state (``jax.eval_shape``, nothing runs) and refuse wrong shapes or
    signatures, naming the event."""
    n = q.shape[-1]
    for i, ev in enumerate(events):
        g = _trial(f"events[{i}].guard", ev.guard, q, qdot, t)
        if not isinstance(g, jax.ShapeDtypeStruct) or g.shape != () or not jnp.issubdtype(g.dtype, jnp.floating):
            raise ValueError(
                f"events[{i}].guard(q, qdot, t) must return a real (floating) scalar, got "
                f"{getattr(g, 'shape', g)} {getattr(g, 'dtype', '')}".rstrip()
            )
        if ev.reset is None:
            continue
        out = _trial(f"events[{i}].reset", ev.reset, q, qdot, t)
        ok = (
            isinstance(out, (tuple, list))
            and len(out) == 2
            and all(isinstance(o, jax.ShapeDtypeStruct) and o.shape == (n,) for o in out)
        )
        if not ok:
            raise ValueError(
                f"events[{i}].reset(q, qdot, t) must return (q_plus, qdot_plus), each of shape ({n},), got "
                f"{jax.tree_util.tree_map(lambda o: o.shape, out)}"
            )


def crossed(direction: int, g0, g1):
    """Whether the guard went from ``g0`` to ``g1`` across zero in ``direction`` (``g0 = 0`` never counts: a state
    left on the guard by a reset does not fire again at once)."""
    down = (g0 > 0) & (g1 <= 0)
    up = (g0 < 0) & (g1 >= 0)
    return down if direction == -1 else up if direction == 1 else down | up


def locate(G: Callable, args, g0, g1, iters: int = _NEWTON_ITERS):
    """``θ ∈ [0, 1]`` with ``G(θ, args) = 0``, given ``G(0) = g0`` and ``G(1) = g1`` of opposite signs (or
    ``g1 = 0``): the one crossing locator of ``simulate(events=…)`` and ``poincare_section``.

    Safeguarded Newton from the secant guess (a step that leaves the bracket is replaced by bisection), on constant
    (``stop_gradient``) ``args``; then the implicit-function step (module docstring) on the live ``args``: the
    result's derivative is ``dθ = −∂G/∂args · d args / G'`` at the root."""
    g0, g1 = jax.lax.stop_gradient(g0), jax.lax.stop_gradient(g1)
    fixed = jax.lax.stop_gradient(args)

    def value_slope(theta, args):
        return jax.jvp(lambda th: G(th, args), (theta,), (jnp.ones_like(theta),))

    def body(_, c):
        theta, lo, hi = c
        gv, d = value_slope(theta, fixed)
        # keep [lo, hi] around the sign change: lo on g0's side
        same = (gv > 0) == (g0 > 0)
        lo, hi = jnp.where(same, theta, lo), jnp.where(same, hi, theta)
        newton = theta - gv / jnp.where(d != 0, d, 1.0)
        # inclusive: at convergence the Newton step is below rounding and lands on the bracket end just set
        inside = (newton >= lo) & (newton <= hi) & (d != 0)
        theta = jnp.where(gv == 0, theta, jnp.where(inside, newton, 0.5 * (lo + hi)))
        return theta, lo, hi

    denom = g0 - g1
    theta0 = jnp.clip(jnp.where(denom != 0, g0 / jnp.where(denom != 0, denom, 1.0), 1.0), 0.0, 1.0)
    zero, one = jnp.zeros_like(theta0), jnp.ones_like(theta0)
    theta = jax.lax.stop_gradient(jax.lax.fori_loop(0, iters, body, (theta0, zero, one))[0])
    gv, d = value_slope(theta, args)
    d = jax.lax.stop_gradient(d)
    # the one place the event time gets its derivative: one Newton step with derivatives on (value θ to rounding)
    return theta - gv / jnp.where(d != 0, d, 1.0)


def impact(problem, ev: Event, q, qdot, t):
    """``(q⁺, q̇⁺)`` of ``ev`` at ``(q, q̇, t)``: its ``reset``, or Newton's restitution law in the metric of M."""
    if ev.reset is not None:
        qp, vp = ev.reset(q, qdot, t)
        return jnp.asarray(qp, q.dtype), jnp.asarray(vp, q.dtype)
    n = jax.grad(ev.guard, argnums=0)(q, qdot, t)
    Minv_n = linear_solve(mass(problem, q, qdot, t), n, problem.solver)
    e = jnp.asarray(ev.restitution, q.dtype)
    return q, qdot - (1 + e) * (n @ qdot) / (n @ Minv_n) * Minv_n


def empty_record(B: int, K: int, n: int, dtype):
    """The carried record of ``B`` trajectories: ``(t, q, q̇⁺, q̇⁻, which, count, zeno, stopped)``."""
    nan = jnp.asarray(jnp.nan, dtype)
    return (
        jnp.full((B, K), nan),
        jnp.full((B, K, n), nan),
        jnp.full((B, K, n), nan),
        jnp.full((B, K, n), nan),
        jnp.full((B, K), -1, jnp.int32),
        jnp.zeros((B,), jnp.int32),
        jnp.zeros((B,), bool),
        jnp.zeros((B,), bool),
    )


def finish_record(rec, B: int, batch: tuple) -> EventRecord:
    """The carried record of the first ``B`` (unpadded) trajectories, shaped by the batch."""
    T, Q, Vp, Vm, W, count, zeno, stopped = (x[:B] for x in rec)
    K, n = Q.shape[1], Q.shape[2]
    return EventRecord(
        T.reshape(*batch, K),
        Q.reshape(*batch, K, n),
        Vp.reshape(*batch, K, n),
        Vm.reshape(*batch, K, n),
        W.reshape(*batch, K),
        count.reshape(batch),
        (count > K).reshape(batch),
        zeno.reshape(batch),
        stopped.reshape(batch),
    )


def _vec(x):
    """A state side as an ``(n,)`` array: on the entry route it is a tuple of scalars (one per coordinate)."""
    return jnp.stack(x) if isinstance(x, tuple) else x


def _like(x, template):
    return tuple(x[i] for i in range(len(template))) if isinstance(template, tuple) else x


def guards(events, x, t):
    """``(E,)``: every guard at the state ``x = (q, q̇)`` (either layout)."""
    q, v = _vec(x[0]), _vec(x[1])
    return jnp.stack([jnp.asarray(ev.guard(q, v, t), q.dtype) for ev in events])


def fired(events, g0, g1):
    """``(E,)`` bool: which guards crossed in their own direction from ``g0`` to ``g1``."""
    return jnp.stack([crossed(ev.direction, g0[i], g1[i]) for i, ev in enumerate(events)])


def on_guard(g0):
    """Guards that a state sits on to rounding (``|g| ≤ 64 ε``): a run that starts there (a walker's stride, just
    after an impact) leaves them in its first step without firing them."""
    return jnp.abs(g0) <= 64 * jnp.finfo(g0.dtype).eps


class _Probe(NamedTuple):
    """What one trajectory's rest of a step shows before any search: the step's end ``x1``, the guards at both ends
    ``g0``, ``g1``, their rates ``slopes = G_j'(0)``, which guards ``fire`` in it, and which ``leak`` (back across
    their guard after their own event without firing)."""

    x1: Any
    g0: Any
    g1: Any
    slopes: Any
    fire: Any
    leak: Any


def _probe(problem, events, flow: Callable, x, tc, h, last) -> _Probe:
    """One trajectory from ``x`` at ``tc`` with ``h`` of the step left (``last``: the event that put the state where
    it is, ``-1``: none): the step to its end and whether a guard fires in it (``_next_event``'s first half).

    Right after an event ``j`` the state sits on its guard to rounding, ``G_j(0) ≈ 0`` of either sign, so the
    sign test cannot see a short hop that comes back within the step (a bouncing ball near the end of its Zeno
    sequence). For that guard the test is on the deflated ``H(θ) = (G(θ) − G(0))/θ`` (``H(0) = G'(0)``), which
    has the return as its only root: it fires when ``H(0)`` leaves on the start side and ``H(1)`` is back across.
    A return that does not fire so (a plastic impact, ``G'(0) = 0``, pushed back into the guard: sticking) leaks,
    flagged as Zeno."""
    x1 = flow(x, tc, h)
    g0, g1 = guards(events, x, tc), guards(events, x1, tc + h)
    # G_j'(0) = h (∇g_j · ẋ + ∂g_j/∂t), ẋ = (q̇, q̈): an RK4 step of length τ has the vector field as its rate at
    # τ = 0, so one evaluation of q̈ stands in for a jvp through a whole step (a fifth of the search's program)
    qddot = accelerations(problem, x[0], x[1], tc)[0]  # the integrator's own q̈
    rate = (x[1], qddot, jnp.ones_like(tc))
    slopes = h * jax.jvp(lambda q, v, t: guards(events, (q, v), t), (x[0], x[1], tc), rate)[1]
    fires, leaks = [], []
    for j, ev in enumerate(events):
        after = last == j
        back = g1[j] - g0[j]
        fires.append(jnp.where(after, crossed(ev.direction, slopes[j], back), crossed(ev.direction, g0[j], g1[j])))
        across = (back < 0) if ev.direction == -1 else (back > 0) if ev.direction == 1 else jnp.zeros((), bool)
        leaks.append(after & ~fires[-1] & across)
    return _Probe(x1, g0, g1, slopes, jnp.stack(fires), jnp.any(jnp.stack(leaks)))


def _without_event(p: _Probe, tc, h, last, row):
    """``_next_event``'s result where no guard fires: the rest of the step, ``p.x1``, and a leak flagged as Zeno."""
    T, Q, Vp, Vm, W, count, zeno, stopped = row
    return p.x1, tc + h, jnp.zeros_like(h), jnp.ones((), bool), last, (T, Q, Vp, Vm, W, count, zeno | p.leak, stopped)


def _next_event(problem, events, flow: Callable, x, tc, h, last, row, p: _Probe):
    """One trajectory: from ``x`` at ``tc`` with ``h`` of the step left and its probe ``p`` (``_probe``), the step
    to the first event in it (its reset applied and recorded in ``row``), or the rest of the step when none.
    Returns ``(x, tc, h, done, last, row)``. For the guard of the event just handled the search is on the deflated
    ``H`` (``_probe``), whose only root is the return."""
    terminal = jnp.asarray([ev.terminal for ev in events])
    T, Q, Vp, Vm, W, count, zeno, stopped = row
    K = T.shape[0]
    g0, g1 = p.g0, p.g1

    def G(theta, args, j):
        x, tc, h = args
        return guards(events[j : j + 1], flow(x, tc, theta * h), tc + theta * h)[0]

    def F(theta, args, j, after):
        # after the guard's own event: H(θ) = (G(θ) − G(0))/θ, the root at θ = 0 removed (H(0) = G'(0));
        # otherwise G itself
        x, tc, h, G0, slope = args
        value = G(theta, (x, tc, h), j)
        safe = jnp.where(theta > 0, theta, 1.0)
        return jnp.where(after, jnp.where(theta > 0, (value - G0) / safe, slope), value)

    thetas = []
    for j in range(len(events)):
        after = last == j
        slope = p.slopes[j]
        lo, hi = jnp.where(after, slope, g0[j]), jnp.where(after, g1[j] - g0[j], g1[j])
        theta = locate(functools.partial(F, j=j, after=after), (x, tc, h, g0[j], slope), lo, hi)
        thetas.append(jnp.where(p.fire[j], theta, 2.0))
    thetas = jnp.stack(thetas)
    j = jnp.argmin(thetas)
    hit = jnp.any(p.fire)
    tau = jnp.where(hit, thetas[j] * h, h)
    xe = flow(x, tc, tau)
    qe, ve = _vec(xe[0]), _vec(xe[1])
    te = tc + tau
    impacts = [functools.partial(impact, problem, ev) for ev in events]
    qp, vp = impacts[0](qe, ve, te) if len(events) == 1 else jax.lax.switch(j, impacts, qe, ve, te)
    slot = jnp.minimum(count, K - 1)
    write = hit & (count < K)

    def put(A, value):
        return A.at[slot].set(jnp.where(write, value, A[slot]))

    row = (
        put(T, te),
        put(Q, qp),
        put(Vp, vp),
        put(Vm, ve),
        put(W, j.astype(W.dtype)),
        count + hit.astype(count.dtype),
        zeno | (~hit & p.leak),
        stopped | (hit & terminal[j]),
    )
    x_next = jax.tree_util.tree_map(lambda a, b: jnp.where(hit, a, b), (_like(qp, xe[0]), _like(vp, xe[1])), p.x1)
    done = ~hit | terminal[j]
    h_next = jnp.where(hit, h - tau, jnp.zeros_like(h))
    return x_next, jnp.where(hit, te, tc + h), h_next, done, jnp.where(hit, j, last).astype(last.dtype), row


def cut_at_events(problem_of: Callable, events, step: Callable, x, t, h, u, u_axis, rec, fire):
    """The batch's step of length ``h`` from ``x`` at ``t``, cut at the events of the trajectories that ``fire``.

    ``problem_of(u)`` is the problem with the input row ``u`` bound (``u_axis``: how ``u`` maps over the batch),
    ``step(problem, x, t, τ)`` the integrator's step of length ``τ``, ``rec`` the carried record. Each pass finds
    every trajectory's next event in the rest of its step (``_next_event``); a pass runs only while some trajectory
    has step left (one batch-level ``cond``), at most ``MAX_PER_STEP`` passes. A trajectory with step left after
    them is Zeno: flagged, its step finished without events. Returns the state at ``t + h`` (or at a terminal
    event) of the firing trajectories (the others: ``x``) and the record."""
    B = fire.shape[0]
    carry = (x, jnp.full((B,), t), jnp.full((B,), h), ~fire, jnp.full((B,), -1, jnp.int32), rec)

    def probe(x, tc, h, last, ui):
        prob = problem_of(ui)
        # on (n,) arrays whatever the carry's layout (one (B,) column per coordinate on the entry route)
        return _probe(prob, events, functools.partial(step, prob), (_vec(x[0]), _vec(x[1])), tc, h, last)

    def one(search, x, tc, h, done, last, row, p, ui):
        if search:
            prob = problem_of(ui)
            xv = (_vec(x[0]), _vec(x[1]))
            new = _next_event(prob, events, functools.partial(step, prob), xv, tc, h, last, row, p)
        else:
            new = _without_event(p, tc, h, last, row)
        new = ((_like(new[0][0], x[0]), _like(new[0][1], x[1])), *new[1:])
        return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), (x, tc, h, done, last, row), new)

    def sweep(c):
        x, tc, h, done, last, row = c
        p = jax.vmap(probe, in_axes=(0, 0, 0, 0, u_axis))(x, tc, h, last, u)

        def advance(search):
            return lambda: jax.vmap(functools.partial(one, search), in_axes=(0, 0, 0, 0, 0, 0, 0, u_axis))(*c, p, u)

        # the search (the locator's Newton steps, the impact) only in a pass where some trajectory fires: the
        # pass after an event, which integrates the rest of the step, mostly finds none
        fires = jnp.any(p.fire, axis=-1) & ~done
        return jax.lax.cond(jnp.any(fires), advance(True), advance(False))

    def body(c, _):
        return jax.lax.cond(jnp.any(~c[3]), sweep, lambda c: c, c), None

    x, tc, h_left, done, _, rec = jax.lax.scan(body, carry, None, length=MAX_PER_STEP)[0]

    def finish(x):
        def rest(x, tc, h, done, ui):
            xn = step(problem_of(ui), (_vec(x[0]), _vec(x[1])), tc, h)
            xn = (_like(xn[0], x[0]), _like(xn[1], x[1]))
            return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), x, xn)

        return jax.vmap(rest, in_axes=(0, 0, 0, 0, u_axis))(x, tc, h_left, done, u)

    x = jax.lax.cond(jnp.any(~done), finish, lambda x: x, x)
    T, Q, Vp, Vm, W, count, zeno, stopped = rec
    return x, (T, Q, Vp, Vm, W, count, zeno | ~done, stopped)


def refuse_events(integrator, problem) -> None:
    """Events run on the explicit one-step methods only (RK4), on unconstrained problems (see the docs)."""
    from ._integrators import RK4  # the integrators package imports nothing of this module

    if not isinstance(integrator, RK4):
        raise ValueError(
            f"events= need method='rk4': {type(integrator).__name__} is a variational integrator, whose discrete "
            "flow would need a discrete-time impact (Fetecau, Marsden, Ortiz & West 2003), not provided"
        )
    if problem.constraints is not None or problem.velocity_constraints is not None:
        raise ValueError(
            "events= with constraints are not supported: the impact law would need the constrained impulse; "
            "write the system in independent coordinates"
        )


def check_max_events(max_events, B: int, n: int, dtype, limit) -> int:
    """``max_events`` as an int ``>= 1`` whose record (``B × K × (3n + 1)`` values) fits in ``limit`` bytes."""
    from ._checks import memory_limit

    if isinstance(max_events, bool) or not isinstance(max_events, (int, np.integer)) or max_events < 1:
        raise ValueError(f"max_events must be an integer >= 1, got {max_events!r}")
    K = int(max_events)
    need = B * K * (3 * n + 2) * np.dtype(dtype).itemsize
    limit = memory_limit() if limit is None else limit
    if need > limit:
        raise ValueError(
            f"max_events={K} would take {need / 2**30:.3g} GiB for the event record of {B} trajector"
            f"{'y' if B == 1 else 'ies'}, more than the limit of {limit / 2**30:.3g} GiB: pass a smaller max_events"
        )
    return K


# compacted passes per step before the dense fallback
_PASSES = 2


def _capacity(B: int) -> int:
    # the trajectories handled per pass: a step where a few of a large batch fire pays for C of them, not B
    return min(B, max(8, B // 128))


def cut_compacted(problem_of: Callable, events, step: Callable, x, t, h, u, u_axis, rec, fire):
    """``cut_at_events`` on the firing trajectories only: gathered ``C`` at a time (``jnp.nonzero`` with a fixed
    size), cut, and scattered back, in at most ``_PASSES`` passes, each under a batch-level ``cond`` on any being
    left; the trajectories still left after them (a step in which more fire) run the dense ``cut_at_events``.
    Measured on the double pendulum with an elbow stop (``benchmarks/bench_events.py --quick``, load 7–12): the
    search on the whole batch cost 74× the run without events, ⌈B/C⌉ compacted passes 7.9×, two passes and the
    dense fallback 4.2×.

    Each pass's ``cond`` returns its ``C`` rows, and the scatter into the state and the record is outside it, in
    the passes' own loop body: scattered inside the branch, the whole record (``B × K × (3n + 2)`` values) was
    copied on every firing step (at 4096 × 1000 steps, ``K = 32``: 1.11 s against 0.64 s without the record)."""
    B = fire.shape[0]
    C = _capacity(B)
    if _PASSES * C >= B:
        # the passes would cover the whole batch: the dense search alone does the same work, and compiling both
        # paths doubled the program (the compass gait's stride map, batch 9: 41 300 against 21 900 StableHLO lines)
        return cut_at_events(problem_of, events, step, x, t, h, u, u_axis, rec, fire)

    def take(tree, idx):
        return jax.tree_util.tree_map(lambda a: a[jnp.minimum(idx, B - 1)], tree)

    def put(tree, idx, values):
        return jax.tree_util.tree_map(lambda a, v: a.at[idx].set(v, mode="drop"), tree, values)

    def body(c, _):
        x, rec, todo = c

        def one_pass(idx):
            ui = u if u_axis is None else take(u, idx)
            return cut_at_events(problem_of, events, step, take(x, idx), t, h, ui, u_axis, take(rec, idx), idx < B)

        def skip(idx):
            return take(x, idx), take(rec, idx)  # dropped by the scatter: every slot is empty

        idx = jnp.nonzero(todo, size=C, fill_value=B)[0]  # B: an empty slot, dropped by the scatter
        xs, rs = jax.lax.cond(jnp.any(todo), one_pass, skip, idx)
        return (put(x, idx, xs), put(rec, idx, rs), todo.at[idx].set(False, mode="drop")), None

    x, rec, todo = jax.lax.scan(body, (x, rec, fire), None, length=_PASSES)[0]

    def dense(c):
        return cut_at_events(problem_of, events, step, c[0], t, h, u, u_axis, c[1], todo)

    # more than _PASSES · C fired in this step: the rest on the whole batch, in one dense pass
    return jax.lax.cond(jnp.any(todo), dense, lambda c: c, (x, rec))
