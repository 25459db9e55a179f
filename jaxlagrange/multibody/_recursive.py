"""The Euler–Lagrange terms of a kinematic tree by the recursive Newton–Euler algorithm, on scalar entries.

``Tree.lagrangian`` is the source of truth: ``L = T − V`` (``_model``), and ``M q̈ = f`` with ``M = ∂²L/∂q̇²``,
``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇``. Autodiff of ``L`` gives both, but it differentiates the whole forward kinematics
once per tangent: forming ``M`` takes ``n`` tangents through an O(N) program and ``f`` two more, and XLA:CPU
recomputes the shared kinematics inside each consumer (measured: the xArm 7's ``(M, f)`` cost several times the
sum of its parts). For a tree, Newton–Euler gives the same quantities from one pass out and one pass back:

- the inverse dynamics ``τ(q̈) = M q̈ − f`` (every link's angular velocity ``ω``, angular acceleration ``α`` and
  origin acceleration ``a`` outward, in the link's own frame, gravity as the root's acceleration ``−g``; then the
  links' forces ``F = m a + α × h + ω × (ω × h)`` and moments ``N = I α + ω × (I ω) + h × a`` about their origins,
  ``h = m c``, inward; the joint's ``τ = axis · N`` (angle) or ``axis · F`` (length));
- so ``f = −τ(0)`` (velocities and gravity, no acceleration), and column ``k`` of ``M`` is ``τ(e_k)`` without
  velocities or gravity (the unit-acceleration form of the composite-rigid-body algorithm: on scalar entries the
  zeros of ``e_k`` fold away at trace time, so column ``k`` costs only the subtree of joint ``k`` and its path to
  the root).

``tests/test_multibody.py`` checks both against autodiff of ``Tree.lagrangian``. Free joints (quaternion
coordinates with their regularizing term) are left to autodiff: ``supported`` says which trees this covers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._spatial import (
    axis_rotation_entries,
    constant_matrix,
    constant_vector,
    matvec,
    rmatvec,
    vadd,
    vcross,
    vdot,
    vscale,
)

_ZERO3 = (0.0, 0.0, 0.0)


def supported(tree) -> bool:
    """Whether the tree's joints are all revolute, continuous, prismatic or fixed (no free joint)."""
    return all(kind in ("root", "revolute", "continuous", "prismatic", "fixed") for kind in tree.kinds)


def _turning(tree) -> list:
    """The coordinates of the joints that turn (revolute, continuous), in coordinate order."""
    return [tree.starts[i] for i in range(1, len(tree.links)) if tree.kinds[i] in ("revolute", "continuous")]


def _trig(tree, q) -> dict:
    """``{k: (cos q_k, sin q_k)}`` for the coordinates of the joints that turn."""
    return {k: (jnp.cos(q[k]), jnp.sin(q[k])) for k in _turning(tree)}


def _geometry(tree, trig):
    """Per link: ``(Ro, po, a, kind, k, Rj)``, the joint's constant origin, axis, kind, coordinate and the joint
    rotation ``Rj`` (rows of entries from ``trig``; ``None`` unless the joint turns)."""
    out = [None]
    for i in range(1, len(tree.links)):
        kind, k = tree.kinds[i], tree.starts[i]
        a = constant_vector(tree.axes[i])
        Rj = axis_rotation_entries(a, *trig[k]) if kind in ("revolute", "continuous") else None
        out.append((constant_matrix(tree.origins[i][0]), constant_vector(tree.origins[i][1]), a, kind, k, Rj))
    return out


def _inverse_dynamics(tree, geometry, theta, q, qdot, qddot, root_acc):
    """``τ`` (a list of ``n`` entries, Python ``0.0`` where structurally zero) for joint rates ``qdot`` and
    accelerations ``qddot`` given as entries (Python floats fold away), the root accelerating at ``root_acc``."""
    nlinks = len(tree.links)
    motion = [None] * nlinks
    motion[0] = (_ZERO3, _ZERO3, root_acc)
    for i in range(1, nlinks):
        w, al, ac = motion[tree.parents[i]]
        Ro, po, a, kind, k, Rj = geometry[i]
        # through the constant origin: a rigid offset po, then the rotation Ro
        ac = rmatvec(Ro, vadd(ac, vadd(vcross(al, po), vcross(w, vcross(w, po)))))
        w, al = rmatvec(Ro, w), rmatvec(Ro, al)
        if Rj is not None:
            w, al, ac = rmatvec(Rj, w), rmatvec(Rj, al), rmatvec(Rj, ac)
            rate = vscale(qdot[k], a)
            # α = Rjᵀα' + ω' × a q̇ + a q̈ (the axis turns with the frame it is fixed in); then ω = Rjᵀω' + a q̇
            al = vadd(al, vadd(vcross(w, rate), vscale(qddot[k], a)))
            w = vadd(w, rate)
        elif kind == "prismatic":
            d, rate = vscale(q[k], a), vscale(qdot[k], a)
            # the origin slides by d = a q along the axis: a += α × d + ω × (ω × d) + 2 ω × a q̇ + a q̈
            ac = vadd(ac, vadd(vadd(vcross(al, d), vcross(w, vcross(w, d))),
                               vadd(vscale(2.0, vcross(w, rate)), vscale(qddot[k], a))))
        motion[i] = (w, al, ac)

    force = [(_ZERO3, _ZERO3) for _ in range(nlinks)]
    for j, i in enumerate(tree.bodies):
        th = theta[j]
        w, al, ac = motion[i]
        m, h = th[0], (th[1], th[2], th[3])
        I = ((th[4], th[5], th[7]), (th[5], th[6], th[8]), (th[7], th[8], th[9]))
        F = vadd(vscale(m, ac), vadd(vcross(al, h), vcross(w, vcross(w, h))))
        N = vadd(matvec(I, al), vadd(vcross(w, matvec(I, w)), vcross(h, ac)))
        force[i] = (F, N)
    tau = [0.0] * tree.n
    for i in range(nlinks - 1, 0, -1):  # depth-first order: every child comes after its parent
        F, N = force[i]
        Ro, po, a, kind, k, Rj = geometry[i]
        if kind in ("revolute", "continuous"):
            tau[k] = vdot(a, N)
        elif kind == "prismatic":
            tau[k] = vdot(a, F)
            N = vadd(N, vcross(vscale(q[k], a), F))  # moments moved from the slid origin back to the joint frame
        if Rj is not None:
            F, N = matvec(Rj, F), matvec(Rj, N)
        F, N = matvec(Ro, F), matvec(Ro, N)
        N = vadd(N, vcross(po, F))
        Fp, Np = force[tree.parents[i]]
        force[tree.parents[i]] = (vadd(Fp, F), vadd(Np, N))
    return tau


# Up to this many scalar operations (about: links × columns) go into one compiled unit; a larger tree is split into
# units of columns of M (below). Measured on chains of N revolute joints, batch 1024: one unit compiled in 5 s at
# N = 8, 37 s at N = 16 and over 25 minutes at N = 32 (LLVM's time grows faster than linearly in a unit's size).
_UNIT_COLUMNS_LINKS = 64


@jax.custom_batching.custom_vmap
def _runtime_true(x):
    """``True`` (``x == x`` or ``x != x``, whatever ``x`` holds, NaN included), computed from the runtime value ``x``
    so that XLA does not fold it; under ``vmap`` one unbatched value for the whole batch (the rule below), so that
    a conditional on it stays a conditional."""
    return _true_of(x)


def _true_of(x):
    return jnp.all(x == x) | jnp.any(x != x)


@_runtime_true.def_vmap
def _runtime_true_vmap(axis_size, in_batched, x):
    return _true_of(x), False


def _predicate(q):
    """A runtime ``True`` made from ``q``: ``t`` will not do, because a constant ``t`` (``accelerations(robot)(q, v,
    0.0)`` under ``jit``) is traced too and XLA folds a conditional on it away; nor two branches that both compute
    the entries (XLA merges identical branches)."""
    return _runtime_true(jax.lax.stop_gradient(q))


def _materialized(predicate, fn):
    """``fn()`` (a tuple of arrays) as the body of a ``lax.cond`` on the runtime ``predicate`` (always true; the
    other branch, NaN, never runs): its outputs are materialized, and the shared values inside it computed once
    (see ``euler_lagrange_terms``)."""

    def refuse():
        return jax.tree_util.tree_map(lambda x: jnp.full(x.shape, jnp.nan, x.dtype), jax.eval_shape(fn))

    return jax.lax.cond(predicate, fn, refuse)


def euler_lagrange_terms(tree, theta, gravity, q, qdot):
    """``(M, f)`` with ``M q̈ = f`` the tree's Euler–Lagrange equations without forces, as arrays (module
    docstring); ``theta`` the moving links' standard parameters in ``tree.bodies`` order.

    The entries are computed inside ``lax.cond`` s on a runtime predicate (``_predicate``) and stacked outside.
    Why: XLA:CPU fuses the whole straight-line program into the fusion that stacks its outputs, and there the
    shared values are recomputed for every path to every output (the xArm 7's ``f`` alone: 4.3 ms per state
    stacked, 1 µs returned as separate values). A conditional's outputs are materialized, so each entry is computed
    once (``_motion._staged`` does the same for a whole evaluation of ``q̈``; ``lax.optimization_barrier`` does
    not, XLA:CPU removes it before fusion). The predicate must be a runtime value for XLA to keep the conditional,
    and one value for a whole batch under ``vmap`` (else the conditional becomes a ``select``): a runtime ``True``
    made from ``q`` with a ``custom_vmap`` rule (``_predicate``).
    A small tree is one conditional; a large one (``_UNIT_COLUMNS_LINKS``) computes the sines and cosines once,
    then ``f`` and groups of columns of ``M`` in conditionals of their own, so that no compiled unit grows with
    ``N²``.
    """
    dtype = jnp.result_type(q)
    n = tree.n
    zeros = [0.0] * n
    theta = tuple(jnp.asarray(x, dtype=dtype) for x in theta)
    g = jnp.asarray(gravity, dtype=dtype)
    runtime = _predicate(q)
    per_unit = max(1, _UNIT_COLUMNS_LINKS // len(tree.links))

    def bias(trig):
        geometry = _geometry(tree, trig)
        return _inverse_dynamics(tree, geometry, theta, q, [qdot[k] for k in range(n)], zeros, (-g[0], -g[1], -g[2]))

    def columns(trig, ks):
        """Column ``k`` of ``M`` for ``k`` in ``ks``, its rows ``j ≤ k`` (the upper triangle, mirrored below)."""
        geometry = _geometry(tree, trig)
        out = []
        for k in ks:
            col = _inverse_dynamics(tree, geometry, theta, q, zeros, [float(j == k) for j in range(n)], _ZERO3)
            out.extend(col[: k + 1])
        return out

    def scalars(xs):
        return tuple(jnp.asarray(x, dtype=dtype) for x in xs)

    if per_unit >= n:
        def one():
            trig = _trig(tree, q)
            return scalars([*bias(trig), *columns(trig, range(n))])

        out = _materialized(runtime, one)
        f, upper = out[:n], out[n:]
    else:
        keys = _turning(tree)
        cs = _materialized(runtime, lambda: scalars(x for k in keys for x in (jnp.cos(q[k]), jnp.sin(q[k]))))
        trig = {k: (cs[2 * j], cs[2 * j + 1]) for j, k in enumerate(keys)}
        f = _materialized(runtime, lambda: scalars(bias(trig)))
        upper = []
        for start in range(0, n, per_unit):
            ks = range(start, min(n, start + per_unit))
            upper.extend(_materialized(runtime, lambda ks=ks: scalars(columns(trig, ks))))
    rows = [[None] * n for _ in range(n)]
    it = iter(upper)
    for k in range(n):
        for j in range(k + 1):
            rows[j][k] = rows[k][j] = next(it)
    return jnp.stack([jnp.stack(row) for row in rows]), -jnp.stack(f)
