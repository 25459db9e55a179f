"""How a run is compiled: the one place where the engine picks its route, from the workload.

``simulate`` describes its workload (``Workload``: batch size, steps, the size of ``L``'s program, whether ``L`` or
the forces call ``sin``/``cos``, and the transform it is traced under) and ``decide`` returns the ``Route``. Every
rule below was measured by ``benchmarks/workloads.py`` (the table in ``benchmarks/RESULTS.md``), on a 2-core
XLA:CPU, float64:

================================  ==================================================================================
choice                            rule (and why)
================================  ==================================================================================
backend (``_backends``): how      the route names it: ``"entries"`` → ``entries.ENTRIES`` (``M``, ``f``, solves and
``M q̈ = f`` is evaluated          projections on scalar entries); ``"arrays"`` → ``arrays.ARRAYS`` (autodiff of ``L``
                                  on arrays), except for a Lagrangian that carries its own terms (the attribute
                                  ``euler_lagrange_terms``: a ``jl.multibody`` tree), ``tree.TREE`` (those terms in
                                  place of autodiff, the same ones at a cost that grows with the tree), and
                                  ``tree.ARTICULATED`` where it also carries ``forward_dynamics`` (unconstrained
                                  ``q̈`` by the articulated-body algorithm; see ``tree_backend``). Such a
                                  Lagrangian is not traced for the entry route: nothing for it to fuse.
``route``: ``"entries"`` or       ``"entries"`` (``_entries``: scalar entries, one fused loop) when ``n ≤ 6`` and the
``"arrays"``                      straight-line program stays within ``_ENTRIES_BUDGET`` scalar operations, except
                                  under reverse mode for fewer than ``_FAST_MIN_BATCH`` trajectories whose ``L`` or
                                  forces look up an array by a traced index (``lookup``); else ``"arrays"``. A
                                  lookup's transpose is slow on entries: the swing-up gradient (one trajectory, a
                                  torque looked up by ``t`` in 50 knots, 300 steps) ran 19.7 ms on entries against
                                  2.6 ms on arrays. Forward, entries win with a lookup too (3000 steps: 8.3 against
                                  17 ms, compile 2.2 against 1.4-1.7 CPU-s, side by side; ``jacfwd`` in two
                                  parameters, 1000 steps: 3.1 against 3.9 ms, compile 3.6-3.9 against 2.8-3.0).
                                  Without a lookup entries win under ``grad`` too (a smooth torque, 1000 steps:
                                  3.2 against 11.4 ms, compile 2.3 against 4.7 CPU-s). From 16 trajectories on,
                                  entries with the polynomials (at 4096, 6× faster than arrays under ``grad``).
``fast_math`` (``None``)          on when the backend is a CPU, the dtype has the polynomial path, ``L`` or the
                                  forces call ``sin``/``cos``, the route is ``"entries"``, the run is not under an
                                  outer ``vmap`` (its redo ``cond`` becomes a ``select`` that runs both paths),
                                  and the batch has at least ``_FAST_MIN_BATCH`` trajectories per device: below,
                                  the per-step redo ``cond`` and the staged ``cond`` s cost more than the
                                  polynomials save (one trajectory: a 1000-step forward run 5.4 against 3.5 ms,
                                  compile 2.4 against 0.9 CPU-s; its gradient with a torque 15.8 against 3.2 ms). From
                                  64 trajectories on the polynomials run 1.3-3.8× faster and compile 1.3-7.9 CPU-s
                                  longer than XLA's ``sin``/``cos`` (their derivatives, the exact redo path and the
                                  staged units are all compiled): the table takes the speed.
``columns`` and ``staged``        with ``fast_math`` on a method that works entrywise: the batch is carried as one
                                  ``(B,)`` array per coordinate and each evaluation of ``q̈`` is its own compiled unit
                                  (``_motion._staged``); they pay only with the polynomials (see ``_simulate``).
``checkpoint`` (``None``)         reverse mode recomputes each step next to its transpose (``jax.checkpoint`` on the
                                  step) in segments of ``√steps`` steps (nested, checkpointed scans), which bound
                                  the memory by ``O(√steps)`` states; when the carried states of the whole run fit
                                  in ``_FLAT_BYTES``, ``L`` or the forces look up an array by a traced index or the
                                  batch has ``_FAST_MIN_BATCH`` trajectories or more (and no holonomic constraints),
                                  one state per step in one flat scan (64 trajectories, 1000 steps: 42.7 against
                                  64.8 ms; forward runs: flat while the states fit). Measured at
                                  load 1.5, one trajectory of the double pendulum under ``grad``, 1000 steps: √
                                  segments 2.2 against 3.3 ms flat (``q0``), 2.7 against 6.5-7.2 ms (a parameter of
                                  ``L``); 300 and 500 steps: 0.53-0.64 against 0.75-0.78 and 1.1-1.4 against
                                  1.3-1.6 ms; the chain of 8, 1000 steps: 103 against 140 ms. Measured on the
                                  swing-up gradient (one trajectory, 300 steps): per-step recompute 2.6 ms, √
                                  segments 3.5 ms, storing every step's intermediates (``checkpoint=False``) 3.2 ms
                                  (compile 4.4, 5.2 and 4.5 CPU-s); one trajectory of the double pendulum, 1000
                                  steps: flat and √ within 10 % (3.2-4.3 against 3.5-4.0 ms), compile 2.3-2.9
                                  against 2.6-3.8 CPU-s. The projecting Cartesian pendulum, one trajectory: √
                                  segments 1.6 against 2.3-2.4 ms flat at 1000 steps and 0.48 against 0.72 ms at
                                  300 (side by side), compile +0.2-0.3 CPU-s; the same at 3000 steps (9.3-9.7 ms
                                  both) and for 64 trajectories (22 ms both).
``tree_backend``: a kinematic     ``"unrolled"`` (``multibody/_recursive``: Newton–Euler on scalar entries, the
tree's ``M q̈ = f``                constant geometry folded at trace time) while coordinates × links ≤
                                  ``_UNROLLED_BUDGET``, else ``"loops"`` (``multibody/_tree``: CRBA and RNEA as
                                  scans and masked products over array data, a program that does not grow with the
                                  tree), and for unconstrained ``q̈`` of a tree of ``_ARTICULATED_MIN_N``
                                  coordinates or more, a free base included, ``"articulated"`` (the
                                  articulated-body algorithm on the loops, O(N) per state; a free base's 7 × 7
                                  block solved between the scans), which ``simulate`` takes from
                                  ``_ARTICULATED_MIN_BATCH`` trajectories per device on (``Route.articulated``):
                                  the Talos (n = 51) 267 against 606 µs per state forming and solving M at batch
                                  4096, 103 against 300–375 at 64, but 1314 against 416–690 at one state (load
                                  5–8). Measured side by side (batch 4096, one
                                  device, load 4–10, so ± a factor 2): the double pendulum (2 × 3) unrolled 0.17
                                  against 3.6 µs per state, compile 1.0 against 5.0 s; the UR5 (6 × 11) unrolled
                                  0.7 against 4–10 µs, but its 200-step ``simulate`` compiled 2 min 11 s unrolled
                                  against 12 s on the loops, and the unrolled rollout gradient did not finish in
                                  the time the loops took (98 s); the Solo 12 (19 × 18) and a chain of 64 compile
                                  in 9–13 s on the loops (minutes unrolled). So the unrolled route is kept for the
                                  smallest trees only. The articulated-body threshold, chains of N joints at
                                  batch 1024 (load 2): CRBA + Cholesky against ABA 11.8 against 13.0 µs at N = 16,
                                  37 against 34 at N = 32, 335 against 114 at N = 64. A free base pays off
                                  sooner (``_ARTICULATED_MIN_N_FREE``): forming ``M`` adds its 7 × 7 block to the
                                  solve, and its unit quaternion is solved in closed form after either
                                  (``_backends/tree``); the Solo 12 (n = 19) at batch 4096, two devices, side by
                                  side (load 0.9-1.4): 6.75-6.91 against 8.62-8.66 µs per state, against 5.25
                                  against 6.37 µs the other way round for the fixed-base chain of 16.
RK4's stages                      traced once each (the stages of a small or fused ``q̈`` fuse into one program),
(``Backend.stages_in_loop``)      except on a tree whose terms run loops over the links (``tree.LOOPS``,
                                  ``tree.ARTICULATED``): there the four stages are one ``lax.scan`` body, a quarter
                                  of the step's program. Measured side by side (``bench_multibody.py``, load
                                  1.3-1.7): the UR5's 200-step ``simulate`` compiled 5.2 against 2.3 s (24.7 against
                                  16.1 ms), its rollout gradient 42.9 against 15.3 s (82.9 against 65.0 ms); the
                                  Solo 12's 11.7 against 6.2 s (50.6 against 67.4 ms) and 77.6 against 42.7 s (395
                                  against 347 ms); the UR5 wrist's ``jl.fit`` Jacobian 16.5 against 6.5 s.
================================  ==================================================================================

A ``Route`` is static (hashable): it keys the compile cache of ``simulate``'s jitted loop. So is a backend: the
problem carries it (``Problem.backend``) and everything downstream calls it, never asking which one it is. Adding a
backend is one module in ``_backends`` and its row here (``backend`` below).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._backends import Backend, arrays, entries, tree

__all__ = [
    "Route",
    "Workload",
    "backend",
    "decide",
    "entries_fit",
    "fits_entries_size",
    "for_problem",
    "measured",
    "segments",
    "tree_backend",
]

# The scalar-entry route is used when ``n ≤ _ENTRIES_MAX`` and the straight-line program stays small: its size is
# about ``K n (n + 3) / 2`` scalar operations for a Lagrangian of ``K`` scalar operations, and XLA's compile time
# grows faster than linearly in it. Beyond, the array route, whose trace and compile time grow slowly with ``n``.
_ENTRIES_MAX = 6
_ENTRIES_BUDGET = 400
# A kinematic tree's Newton–Euler terms are unrolled on scalar entries (``multibody/_recursive``) while
# coordinates × links stays within this budget, and evaluated by loops over the links (``multibody/_tree``) beyond.
_UNROLLED_BUDGET = 16
# Unconstrained motion of a tree with at least this many coordinates (a free base included) takes the articulated-body
# algorithm (O(N) per state) instead of forming M and solving (O(N³)).
_ARTICULATED_MIN_N = 32
# ... or this many with a free base (the table)
_ARTICULATED_MIN_N_FREE = 16
# ... and only for at least this many trajectories per device: ABA's two scans per state pay at a batch, not alone
# (the Talos, one device, load 8: 1314 against 416–690 µs at one state, 103 against 300–375 at 64, 267 against 606
# at 4096; the crossover between 1 and 64 not measured closer).
_ARTICULATED_MIN_BATCH = 16
# Fewer trajectories than this (per device) run on XLA's own sin/cos without the staged struct-of-arrays loop.
_FAST_MIN_BATCH = 16
# Reverse mode keeps one carried state per step (a flat scan of checkpointed steps) while they fit in this many
# bytes; beyond, √steps segments.
_FLAT_BYTES = 4 * 2**20


@dataclasses.dataclass(frozen=True)
class Workload:
    """What the route depends on: ``batch`` trajectories (per device) of ``steps`` steps, saved every
    ``save_every``; ``n`` coordinates; ``state_bytes`` of one trajectory's carried state; ``size``: the scalar
    operations of ``L`` (``None``: not traced, as for ``n > _ENTRIES_MAX``); ``trig``: ``L`` or the forces call
    ``sin``/``cos``; ``lookup``: they index an array by a traced value (``gather``, ``dynamic_slice``: a table looked
    up by ``t``); ``fast_dtype``: the state's dtype has the polynomial path on this backend (a CPU);
    ``reverse``: traced under ``grad``/``vjp``; ``batched``: traced under an outer ``vmap``; ``entrywise``: the
    method can carry a batch as one array per coordinate; ``constrained``: the run has holonomic constraints."""

    batch: int
    steps: int
    save_every: int
    n: int
    state_bytes: int
    size: int | None = None
    trig: bool = False
    lookup: bool = False
    fast_dtype: bool = True
    reverse: bool = False
    batched: bool = False
    entrywise: bool = True
    constrained: bool = False


@dataclasses.dataclass(frozen=True)
class Route:
    """The decisions (see the module table). ``block``/``chunk``: the √-segments of reverse mode (``block`` saves
    per checkpointed block, or ``chunk`` steps per checkpointed chunk between two saves, ``None``: not used);
    ``remat``: each step recomputed next to its transpose."""

    route: str
    fast_math: bool
    columns: bool
    staged: bool
    block: int | None
    chunk: int | None
    remat: bool
    articulated: bool = True


def fits_entries_size(n: int) -> bool:
    """Whether ``n`` coordinates may take the scalar-entry route at all (then ``L``'s program is measured)."""
    return n <= _ENTRIES_MAX


def entries_fit(n: int, size: int | None) -> bool:
    """Whether the scalar-entry program of a Lagrangian of ``size`` scalar operations in ``n`` coordinates is small
    enough to compile (module table)."""
    return n <= _ENTRIES_MAX and size is not None and size * n * (n + 3) // 2 <= _ENTRIES_BUDGET


# The backend of each route by name (the module table's first row); a Lagrangian's own terms take the array route's
# place (``tree.of``).
_BACKENDS = {"entries": entries.ENTRIES, "arrays": arrays.ARRAYS}


def backend(route: str, L, articulated: bool = True) -> Backend | None:
    """The backend of ``route`` (``"entries"`` or ``"arrays"``) for the Lagrangian ``L`` (module table): on the
    array route a Lagrangian that carries its own terms takes the tree backend (its articulated-body ``q̈`` where it
    carries one, unless ``articulated`` is off: fewer trajectories per device than ``_ARTICULATED_MIN_BATCH``);
    ``"auto"``: ``None``, undecided."""
    if route == "auto":
        return None
    if route not in _BACKENDS:
        raise ValueError(f"unknown route {route!r}: use 'auto' or one of {', '.join(map(repr, _BACKENDS))}")
    own = tree.of(L, articulated) if route == "arrays" else None
    return _BACKENDS[route] if own is None else own


def measured(n: int, L) -> bool:
    """Whether ``L``'s program (in ``n`` coordinates) is traced and measured for the entry route at all: not beyond
    ``_ENTRIES_MAX``, and not for a Lagrangian that carries its own terms (the tree backend)."""
    return fits_entries_size(n) and tree.of(L) is None


def for_problem(L, n: int, size: int | None, trig: bool, fast_math: bool) -> tuple[Backend, bool]:
    """``(backend, fast_math)`` of a problem decided on its own (``Problem.routed``, outside ``simulate``): the entry
    route when ``entries_fit(n, size)``, else the array route; the polynomials only on the entry route and only
    for a program that calls ``sin``/``cos``."""
    route = "entries" if entries_fit(n, size) else "arrays"
    return backend(route, L), bool(fast_math) and route == "entries" and trig


def decide(w: Workload, *, fast_math: bool | None = None, checkpoint=None, route: str | None = None) -> Route:
    """The ``Route`` of a workload; ``fast_math`` and ``checkpoint`` are ``simulate``'s arguments (``None``: the
    table decides), ``route`` forces ``"entries"`` or ``"arrays"`` (benchmarks and tests)."""
    if route is None:
        # asked for, the polynomials bring their route along (they exist on the entry route only)
        one = w.lookup and w.reverse and w.batch < _FAST_MIN_BATCH and fast_math is not True
        route = "entries" if entries_fit(w.n, w.size) and not one else "arrays"
    if fast_math is None:
        fast_math = w.fast_dtype and not w.batched and w.batch >= _FAST_MIN_BATCH
    fast_math = bool(fast_math) and route == "entries" and w.trig
    columns = fast_math and w.entrywise
    block, chunk, remat = _checkpoint_plan(w, checkpoint)
    return Route(route, fast_math, columns, columns, block, chunk, remat, w.batch >= _ARTICULATED_MIN_BATCH)


def _checkpoint_plan(w: Workload, checkpoint) -> tuple[int | None, int | None, bool]:
    if checkpoint is False or (isinstance(checkpoint, (int, np.integer)) and not isinstance(checkpoint, bool)
                               and checkpoint == 0):
        return None, None, False
    if checkpoint is None:
        fits = w.steps * w.batch * w.state_bytes <= _FLAT_BYTES
        if fits and (not w.reverse or ((w.lookup or w.batch >= _FAST_MIN_BATCH) and not w.constrained)):
            return None, None, True
        checkpoint = True
    if checkpoint is True:
        c = max(1, math.isqrt(w.steps))
    elif isinstance(checkpoint, (int, np.integer)) and checkpoint >= 1:
        c = int(checkpoint)
    else:
        raise ValueError(
            f"checkpoint must be None, a bool or a positive int segment length in steps, got {checkpoint!r}"
        )
    block, chunk = segments(w.steps, w.save_every, c)
    return block, chunk, True


def segments(steps: int, save_every: int, c: int) -> tuple[int | None, int | None]:
    """``(block, chunk)`` for segments of ``c`` steps: when saves are closer than ``c`` steps, blocks of
    ``c // save_every`` saves are checkpointed; otherwise the steps between saves run in checkpointed chunks of
    ``c``. Either way reverse mode keeps the saved outputs, about ``steps / c`` carried states and one segment's
    intermediates: ``O(√steps)`` states beyond the outputs for ``c = √steps``."""
    if save_every > c:
        return None, near_divisor(save_every, c)
    return near_divisor(steps // save_every, max(1, c // save_every)), None


def near_divisor(n: int, target: int) -> int:
    """A divisor of ``n`` within a factor 2 of ``target`` (the closest), else ``target``: with a divisor there is
    no remainder loop, so the step is compiled once instead of twice."""
    divisors = [d for d in range(max(1, target // 2), min(n, 2 * target) + 1) if n % d == 0]
    if not divisors:
        return target
    return min(divisors, key=lambda d: abs(math.log(d / target)))


def tree_backend(tree, *, unrolled: bool, loops: bool, forward: bool = False) -> str | None:
    """How a kinematic tree's ``M q̈ = f`` is evaluated (module table): ``"unrolled"`` (Newton–Euler on scalar
    entries, folded at trace time), ``"loops"`` (scans over array data: the program does not grow with the tree)
    or ``None`` (neither covers the tree: autodiff of ``L``). ``unrolled``/``loops``: whether each covers it.
    ``forward``: asked for unconstrained ``q̈`` alone, where ``"articulated"`` (the articulated-body algorithm on
    the loops) may be the answer."""
    smallest = _ARTICULATED_MIN_N_FREE if "free" in tree.kinds else _ARTICULATED_MIN_N
    if forward and loops and tree.n >= smallest:
        return "articulated"
    if unrolled and tree.n * len(tree.links) <= _UNROLLED_BUDGET:
        return "unrolled"
    return "loops" if loops else None
