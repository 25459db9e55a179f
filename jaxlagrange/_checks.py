"""Every input check of the package, in one place: ``simulate``, ``sweep``, ``fit``, ``lyapunov_exponent`` and
``flow_jacobian`` all call these.

Structural checks (types, shapes, counts) always run: they only need shapes, and ``jax.eval_shape`` gives those
without running anything. Value checks (finite, mass matrix, constraint residual) need concrete values, so they run
only when every value involved is concrete: the inputs, the problem's array leaves and any tracer a Lagrangian
closes over. A closure over a traced parameter (``lambda q, v, t: R**2 * ...`` inside ``jax.grad``) cannot be seen
from outside, so the computed quantities themselves are inspected: when they come back as tracers, the value
checks are skipped, never crashed on.
"""

from __future__ import annotations

import functools
import math
import os

import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np

from ._calls import call_forces
from ._constraints import constraint_terms, constraint_tolerance, stacked_terms
from ._dynamics import mass
from ._facts import remembered, structure_key
from ._problem import Problem
from ._pytree import combine, is_tracer, partition


def check_steps(steps, name: str = "steps") -> int:
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {steps!r}")
    return int(steps)


def check_dt(dt, dtype=None) -> None:
    """``dt`` positive and finite, also after rounding to ``dtype`` (a float32 ``dt`` of 1e-50 is 0)."""
    if is_tracer(dt):
        return
    dt_val = np.asarray(dt)
    if dt_val.shape != () or not np.issubdtype(dt_val.dtype, np.number) or np.iscomplexobj(dt_val):
        raise ValueError(f"dt must be a positive, finite real scalar, got {dt!r}")
    if not np.isfinite(dt_val) or not dt_val > 0:
        raise ValueError(f"dt must be a positive, finite scalar, got {dt!r}")
    if dtype is not None:
        with np.errstate(over="ignore", under="ignore"):
            cast = np.asarray(dt_val, dtype=dtype)
        if not np.isfinite(cast) or not cast > 0:
            raise ValueError(f"dt = {dt!r} rounds to {cast!r} in {np.dtype(dtype).name}: choose a dt that it can hold")


def check_time(t0, name: str = "t0") -> None:
    if is_tracer(t0):
        return
    t_val = np.asarray(t0) if isinstance(t0, (int, float, complex, np.number, np.ndarray, jax.Array)) else None
    real = t_val is not None and (np.issubdtype(t_val.dtype, np.floating) or np.issubdtype(t_val.dtype, np.integer))
    if not real or t_val.shape != () or isinstance(t0, bool) or not np.isfinite(t_val):
        raise ValueError(f"{name} must be a finite real scalar, got {t0!r}")


# Step counters and failure indices are int32 in the loop (``t = t0 + k dt``); past this they would wrap.
MAX_STEPS = 2**31 - 2


def check_time_grid(t0, dt, steps: int, dtype) -> None:
    """The times ``t0 + k dt`` must advance by about ``dt`` in ``dtype``: where ``|t|`` is so large that its
    spacing exceeds ``dt / 2`` (``t0 = 1e20``, ``dt = 0.1``: ``t0 + dt`` rounds to ``t0``), the steps would see
    times off by more than half a step (a long float32 run's times, off by a few percent of ``dt``, pass). And
    ``steps`` must fit the loop's int32 step counter."""
    if steps > MAX_STEPS:
        raise ValueError(f"steps = {steps} is more than the {MAX_STEPS} steps one simulate call counts (int32)")
    if is_tracer(t0, dt):
        return
    t0, dt = np.asarray(t0, dtype), np.asarray(dt, dtype)
    with np.errstate(over="ignore"):
        end = t0 + np.asarray(steps, dtype) * dt
        spacing = np.spacing(np.maximum(np.abs(t0), np.abs(end)))
    if not np.isfinite(end) or spacing > 0.5 * dt:
        raise ValueError(
            f"t0 = {float(t0):g} is too large for dt = {float(dt):g} in {np.dtype(dtype).name}: the time "
            f"{float(t0):g} + k·dt is rounded to multiples of {float(spacing):.3g}, so the times would not advance "
            "by dt; shift the time origin (t0 near 0) or use a larger dt"
        )


def check_newton_options(name: str, tol, max_steps) -> tuple[float | None, int]:
    """``(tol, max_steps)`` of a Newton solve (``equilibria``, ``velocities``): ``tol`` ``None`` (the default) or
    positive and finite, ``max_steps`` an integer ``≥ 1``."""
    if tol is not None:
        t = np.asarray(tol)
        real = np.issubdtype(t.dtype, np.floating) or np.issubdtype(t.dtype, np.integer)
        if t.shape != () or not real or not np.isfinite(t) or t <= 0:
            raise ValueError(f"{name}: tol must be a positive, finite number (or None for the default), got {tol!r}")
        tol = float(t)
    if not isinstance(max_steps, (int, np.integer)) or isinstance(max_steps, bool) or max_steps < 1:
        raise ValueError(f"{name}: max_steps must be an integer >= 1, got {max_steps!r}")
    return tol, int(max_steps)


def check_save_every(save_every, steps: int) -> int:
    if (
        not isinstance(save_every, (int, np.integer))
        or isinstance(save_every, bool)
        or save_every < 1
        or steps % save_every
    ):
        raise ValueError(f"save_every must be a positive integer that divides steps={steps}, got {save_every!r}")
    return int(save_every)


def input_width(forces) -> int | None:
    """The width ``k`` of the input row that forces ``Q(q, q̇, t, u)`` declare (their ``input_width``: a robot's
    ``ActuatedJointForces`` has one per actuated joint), or ``None`` when they declare none."""
    width = getattr(forces, "input_width", None)
    return None if width is None else int(width)


# Operations through which an output element still is the input column of the same index (the row itself):
# ``u.astype(...)``, ``-u``, ``2 * u`` keep it, so that ``u[0]`` after them still reads column 0 alone.
_ROW_KEEPING = {"convert_element_type", "neg", "copy", "copy_p", "mul", "div", "add", "sub"}


def _columns_read(jaxpr, k: int) -> frozenset:
    """The columns of the input row ``u`` (``jaxpr``'s fourth argument) that its outputs can depend on: a walk of
    the program that follows ``u`` through static slices (``u[0]``, ``u[:2]``), and through every other operation
    as a dependence on all the columns its operands depend on (a matrix product, a gather, a call: all of them),
    so it never misses a column the forces read."""
    every = frozenset(range(k))
    row = jaxpr.invars[3]
    cols: dict = {}  # variable -> frozenset of columns; the row itself (and its elementwise images) is ``row``
    rows = {row}

    def of(v) -> frozenset:
        if isinstance(v, jax.extend.core.Literal):
            return frozenset()
        return every if v in rows else cols.get(v, frozenset())

    for eqn in jaxpr.eqns:
        name, ins = eqn.primitive.name, eqn.invars
        row_in = [v for v in ins if not isinstance(v, jax.extend.core.Literal) and v in rows]
        if name == "slice" and row_in and len(eqn.params["start_indices"]) == 1:
            (start,), (stop,) = eqn.params["start_indices"], eqn.params["limit_indices"]
            stride = (eqn.params.get("strides") or (1,))[0]
            out = frozenset(range(start, stop, stride))
        elif (
            name in _ROW_KEEPING
            and len(row_in) == 1
            and eqn.outvars[0].aval.shape == (k,)
            and all(v is row_in[0] or not of(v) and getattr(v.aval, "shape", ()) == () for v in ins)
        ):
            rows.update(eqn.outvars)
            continue
        else:
            out = frozenset().union(*(of(v) for v in ins))
        for o in eqn.outvars:
            cols[o] = out
    return frozenset().union(*(of(v) for v in jaxpr.outvars))


def _trial(f, q, qdot, t, u) -> frozenset:
    """The columns of ``u`` that ``f(q, q̇, t, u)`` reads (``_columns_read``), from a trace on arguments shaped like
    these (``jax.make_jaxpr``: nothing runs); raises what the trace raises."""
    shapes = (jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in (q, qdot, t, u))
    return _columns_read(jax.make_jaxpr(f)(*shapes).jaxpr, int(jnp.shape(u)[-1]))


def check_input_width(forces, q, qdot, t, u, *, name: str = "controls") -> None:
    """Refuse an input row ``u (k,)`` that forces ``Q(q, q̇, t, u)`` cannot take, before anything runs: a width other
    than the one they declare (``input_width``), one their trial trace fails on, or one with columns they never
    read (``Q = B u[:1]`` given two columns). Without the first, JAX broadcasts a ``(1,)`` row onto every actuated
    joint; without the second, a too-wide row ends in a raw broadcasting error from inside the forces; without the
    third, an extra column is silently ignored. ``name`` is the argument that gave ``u`` (``controls``, ``u_eq``);
    ``simulate``, ``sweep``, ``state_space`` and ``fit`` all call this."""
    k = int(jnp.shape(u)[-1])
    width = input_width(forces)
    if width is not None and k != width:
        raise ValueError(
            f"{name} has {k} input column(s), but the forces take {width} (one per actuated joint: "
            f"Robot.with_actuators names them); give {name} a last axis of {width}"
        )
    try:
        # remembered once it traces: a structure that fails is traced (and refused) on every call
        read = remembered("input_width", structure_key(forces, q, qdot, t, u), lambda: _trial(forces, q, qdot, t, u))
    except (TypeError, ValueError, IndexError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise ValueError(
            f"{name}: the forces Q(q, qdot, t, u) failed on an input row of {k} column(s): "
            f"{type(e).__name__}: {first}; give {name} the width the forces index"
        ) from None
    # a force that reads no column at all is left alone (an input accepted and ignored on purpose)
    if read and len(read) < k:
        unread = sorted(set(range(k)) - read)
        raise ValueError(
            f"{name} has {k} input column(s), but the forces Q(q, qdot, t, u) never read column(s) {unread}: "
            f"drop them from {name} (its last axis is the forces' input row)"
        )


def check_states(q0, qdot0, *, names=("q0", "qdot0")):
    """``q0``/``q̇0`` as arrays of their common floating dtype, shape ``(..., n)`` with ``n ≥ 1``; returns
    ``(q0, qdot0, dtype)``. Non-finite concrete values are refused."""
    try:
        q0, qdot0 = jnp.asarray(q0), jnp.asarray(qdot0)
    except TypeError as e:
        raise ValueError(f"{names[0]} and {names[1]} must be arrays of numbers: {e}") from None
    dtype = jnp.result_type(q0, qdot0)
    if jnp.issubdtype(dtype, jnp.complexfloating):
        raise ValueError(f"{names[0]} and {names[1]} must be real, got dtype {dtype}")
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    q0, qdot0 = q0.astype(dtype), qdot0.astype(dtype)
    if q0.ndim < 1:
        raise ValueError(f"{names[0]} must have shape (..., n), got a scalar; use shape (1,) for one coordinate")
    if q0.shape != qdot0.shape:
        raise ValueError(f"{names[0]} and {names[1]} must have the same shape, got {q0.shape} and {qdot0.shape}")
    if q0.shape[-1] == 0:
        raise ValueError(f"{names[0]} has no coordinates (shape {q0.shape}): need n >= 1")
    if 0 in q0.shape:
        raise ValueError(f"{names[0]} has an empty batch (shape {q0.shape})")
    if not is_tracer(q0, qdot0):
        for name, x in zip(names, (q0, qdot0)):
            bad = ~np.all(np.isfinite(np.asarray(x)), axis=-1)
            if bad.any():
                raise ValueError(f"{name} contains non-finite values (NaN or inf){_where(bad)}")
    return q0, qdot0, dtype


def memory_limit() -> int:
    """The default cap on a run's output: half the physical memory (``jl.simulate(max_output_bytes=...)``)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30


def _size(n_bytes: float) -> str:
    for unit, k in (("TB", 4), ("GB", 3), ("MB", 2), ("kB", 1)):
        if n_bytes >= 1000**k:
            return f"{n_bytes / 1000**k:.3g} {unit}"
    return f"{int(n_bytes)} B"


def check_output_size(batch: int, saves: int, n: int, m: int, dtype, limit, save_every: int) -> None:
    """Refuse, before anything is traced, a run whose saved output (``q``, ``q̇``, multipliers) cannot fit."""
    if limit is None:
        limit = memory_limit()
    elif not isinstance(limit, (int, float, np.integer, np.floating)) or isinstance(limit, bool) or not limit > 0:
        raise ValueError(f"max_output_bytes must be a positive number of bytes (or None), got {limit!r}")
    itemsize = np.dtype(dtype).itemsize
    need = batch * saves * (2 * n + m) * itemsize
    if need > limit:
        per_save = batch * (2 * n + m) * itemsize
        fit = max(1, int(limit // max(per_save, 1)))
        raise ValueError(
            f"the output would take {_size(need)} ({batch} trajector{'y' if batch == 1 else 'ies'} × {saves} saved "
            f"states × {2 * n + m} "
            f"values × {itemsize} bytes), more than the limit of {_size(limit)}: save fewer states with "
            f"save_every (at most {fit} saves fit, e.g. save_every={save_every * math.ceil(saves / fit)} or a "
            "divisor of steps near it), or raise max_output_bytes"
        )


@functools.partial(jax.jit, static_argnames=("static", "part"))
def _part(data, q, qdot, t, *, static, part):
    """One part of the problem at one state, as ``check_structure`` traces it: jitted, so that the trace is cached
    for the same problem and shapes (tracing ``L`` anew cost each ``simulate`` call about 1 ms per part)."""
    problem = combine(data, static)
    if part == "lagrangian":
        return problem.lagrangian(q, qdot, t)
    if part == "forces":
        return call_forces(problem.forces, q, qdot, t)
    if part == "constraints":
        return jnp.asarray(problem.constraints(q, t))
    return jnp.asarray(problem.velocity_constraints(q, qdot, t))


def check_structure(problem: Problem, q, qdot, t) -> int:
    """Shapes of ``L``, ``C``, ``Q``, ``D`` at one state ``(n,)``; returns the number of constraint rows ``m``.
    Remembered per structure once it passes (``_problem.remembered``): the traces cost about 1 ms a call."""
    return remembered("structure", structure_key(problem, q, qdot, t), lambda: _check_structure(problem, q, qdot, t))


def _check_structure(problem: Problem, q, qdot, t) -> int:
    n = q.shape[-1]
    data, static = partition(problem)

    def shape_of(name, part):
        try:
            out = _part.trace(data, q, qdot, t, static=static, part=part).out_info
        except (TypeError, IndexError, AttributeError) as e:
            raise ValueError(f"{name} failed on a state of shape ({n},): {type(e).__name__}: {e}") from None
        if not isinstance(out, jax.ShapeDtypeStruct):
            raise ValueError(f"{name} must return one array, got {type(out).__name__}")
        return out

    out = shape_of("the Lagrangian L(q, qdot, t)", "lagrangian")
    if out.shape != ():
        raise ValueError(f"the Lagrangian must return a scalar, but L(q, qdot, t) returned shape {out.shape}")
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(
            f"the Lagrangian must return a real floating-point scalar, but L(q, qdot, t) returned dtype {out.dtype}"
        )
    if problem.forces is not None:
        f = shape_of("forces Q(q, qdot, t)", "forces")
        if f.shape != (n,):
            raise ValueError(f"forces Q(q, qdot, t) must return shape ({n},), got {f.shape}")
    m = 0
    if problem.constraints is not None:
        c = shape_of("constraints C(q, t)", "constraints")
        if len(c.shape) != 1 or c.shape[0] < 1:
            raise ValueError(f"constraints C(q, t) must return shape (m,) with m >= 1, got {c.shape}")
        m += c.shape[0]
    if problem.velocity_constraints is not None:
        d = shape_of("velocity_constraints D(q, qdot, t)", "velocity_constraints")
        if len(d.shape) != 1 or d.shape[0] < 1:
            raise ValueError(f"velocity_constraints D(q, qdot, t) must return shape (k,) with k >= 1, got {d.shape}")
        m += d.shape[0]
    if m >= n:
        raise ValueError(f"{m} constraints on {n} coordinates leave no freedom: need m < n")
    return m


# Up to this size the spectra are first bounded by a plain-jnp LDLᵀ (``_certified``), and LAPACK (on the host)
# runs only for the states the bound cannot clear: the batched eigvalsh and svd were most of a check's 3–4 ms at
# batch 4096. Beyond, the bound is too loose to clear anything.
_CERTIFY_MAX = 6
# The cleared states have λ_min/λ_max above this: far above the checks' tolerances (~1e-13 relative) and above
# the rounding of the bound itself (~1e-16 relative).
_CERTIFY_MIN = 1e-8


def _certified(G):
    """Per matrix of ``G (..., k, k)`` (symmetric): whether ``λ_min / λ_max ≥ _CERTIFY_MIN`` is proved with every
    eigenvalue positive. With the pivots ``D_j`` of ``G = U D Uᵀ`` all positive, ``G`` is positive definite, and
    ``λ_min ≥ det G / λ_max^{k−1}`` with ``det G = Π D_j`` and ``λ_max ≤ ‖G‖_F`` bound the ratio from below by
    ``Π D_j / ‖G‖_F^k``."""
    k = G.shape[-1]
    U = [[None] * k for _ in range(k)]
    D = []
    for j in range(k):
        d = G[..., j, j] - sum((U[j][i] ** 2 * D[i] for i in range(j)), jnp.zeros_like(G[..., j, j]))
        D.append(d)
        for r in range(j + 1, k):
            e = G[..., r, j] - sum((U[r][i] * U[j][i] * D[i] for i in range(j)), jnp.zeros_like(d))
            U[r][j] = e / d
    positive = functools.reduce(jnp.logical_and, [d > 0 for d in D])
    frob = jnp.sqrt(jnp.sum(G * G, axis=(-1, -2)))
    ratio = functools.reduce(jnp.multiply, [d / frob for d in D])
    return positive & (ratio >= _CERTIFY_MIN)


def initial_quantities(problem: Problem, q, qdot, t) -> dict:
    """What the value checks look at, for states ``(B, n)``: the mass matrix ``M`` (symmetrized), its finiteness
    and its eigenvalues, and for constraints their values, velocity-level residuals, their Jacobian ``A`` and its
    singular values. For ``n ≤ _CERTIFY_MAX`` the spectra are computed only where ``_certified`` cannot clear the
    state (``"eig_ok"``/``"sv_ok"``; ``spectra`` fills them in on the host)."""
    n = q.shape[-1]
    M = jax.vmap(lambda a, b: mass(problem, a, b, t))(q, qdot)
    Ms = 0.5 * (M + jnp.swapaxes(M, -1, -2))
    out = {"M": Ms, "finite_M": jnp.all(jnp.isfinite(M), axis=(-1, -2))}
    small = n <= _CERTIFY_MAX
    if small:
        out["eig_ok"] = _certified(Ms)
    else:
        out["eig"] = jnp.linalg.eigvalsh(Ms)
    if problem.constraints is not None:
        out["c"] = jax.vmap(lambda a, b: constraint_terms(problem.constraints, a, b, t)[0])(q, qdot)
    if problem.velocity_constraints is not None:
        # the multiplier equations take D affine in q̇ (D = A(q, t) q̇ + a(q, t)): its ∂²D/∂q̇² must vanish
        D = problem.velocity_constraints
        Dvv = jax.vmap(lambda a, b: jax.jacfwd(jax.jacfwd(lambda v: jnp.asarray(D(a, v, t)).astype(q.dtype)))(b))
        out["D_vv"] = jnp.max(jnp.abs(Dvv(q, qdot)), axis=(-1, -2, -3))
    if problem.constrained:
        A, d, _ = jax.vmap(lambda a, b: stacked_terms(problem, a, b, t))(q, qdot)
        out.update(A=A, cdot=d, Jscale=jnp.max(jnp.abs(A), axis=(-1, -2)))
        if small:
            out["sv_ok"] = _certified(A @ jnp.swapaxes(A, -1, -2))
        else:
            out["sv"] = jnp.linalg.svd(A, compute_uv=False)
    return out


def spectra(res: dict) -> dict:
    """``res`` (NumPy) with ``"eig"`` and ``"sv"`` for every state: LAPACK on the states not cleared, and for the
    cleared ones a stand-in spectrum (all ones) that passes every check, as their true spectrum does."""
    res = dict(res)
    for key, ok_key, mat, fn in (
        ("eig", "eig_ok", "M", np.linalg.eigvalsh),
        ("sv", "sv_ok", "A", functools.partial(np.linalg.svd, compute_uv=False)),
    ):
        if ok_key not in res:
            continue
        X, ok = res[mat], res[ok_key]
        finite = np.all(np.isfinite(X), axis=(-1, -2))
        vals = np.ones(X.shape[:-2] + (X.shape[-1] if key == "eig" else min(X.shape[-2:]),), X.dtype)
        todo = ~ok & finite
        if todo.any():
            vals[todo] = fn(X[todo])
        vals[~finite] = np.nan
        res[key] = vals
    return res


@functools.partial(jax.jit, static_argnames=("static",))
def _initial_quantities(data, q, qdot, t, *, static):
    return initial_quantities(combine(data, static), q, qdot, t)


def _where(bad) -> str:
    idx = np.flatnonzero(bad)
    return "" if bad.size == 1 else f" (batch element {idx[0]}, {idx.size} of {bad.size} affected)"


def check_initial_state(problem: Problem, q, qdot, t) -> None:
    """Raise ``ValueError`` naming the problem for a bad initial state ``q, qdot`` of shape ``(B, n)``."""
    check_structure(problem, q[0], qdot[0], t)
    check_state(problem, q, qdot, t)


def check_state(problem: Problem, q, qdot, t, *, surface: bool = True) -> None:
    """The value checks at states ``(B, n)``: the mass matrix is one the problem's solver can take, the constraints
    are independent, and (with ``surface``) the states lie on the constraint surface. Skipped where traced."""
    if is_tracer(q, qdot, t):
        return
    # the forces enter none of the checked quantities: without them a force that closes over traced values (the
    # inputs of a loss under grad) leaves the checks concrete, and no unused check is compiled into the caller
    data, static = partition(problem.replace(forces=None, fast_math=False, staged=False))
    res = _initial_quantities(data, q, qdot, t, static=static)
    if is_tracer(res):  # the problem closes over traced values: nothing concrete to check
        return
    res = spectra(jax.tree_util.tree_map(np.asarray, res))
    check_quantities(problem, res, np.asarray(q), np.asarray(qdot), q.shape[-1], surface=surface)


def check_quantities(problem: Problem, res: dict, qn, vn, n: int, *, surface: bool = True) -> None:
    """The value checks on ``initial_quantities`` (NumPy arrays, leading axis the batch)."""
    if not res["finite_M"].all():
        raise ValueError(f"the mass matrix ∂²L/∂q̇² is not finite at the initial state{_where(~res['finite_M'])}")
    eig = res["eig"]
    scale = np.maximum(np.max(np.abs(eig), axis=-1), np.finfo(eig.dtype).tiny)
    tol = 100 * n * np.finfo(eig.dtype).eps
    # the least-squares solve takes any symmetric M, singular included (what "pinv" is for)
    sing = (np.min(np.abs(eig), axis=-1) <= tol * scale) & (problem.solver != "pinv")
    if sing.any():
        small = eig[sing][0][np.argmin(np.abs(eig[sing][0]))]
        raise ValueError(
            f"the mass matrix ∂²L/∂q̇² is singular at the initial state (eigenvalue {small:.3g}){_where(sing)}: "
            "some coordinate has no kinetic term, or coordinates are degenerate"
            + "; solver='pinv' gives least-squares accelerations"
        )
    if problem.solver == "cholesky":
        notpd = eig[..., 0] < -tol * scale
        if notpd.any():
            kind = "negative definite" if np.all(eig[notpd][0] < 0) else "indefinite"
            raise ValueError(
                f"the mass matrix ∂²L/∂q̇² is {kind} at the initial state (smallest eigenvalue "
                f"{eig[notpd][0, 0]:.3g}){_where(notpd)}: the default solver='cholesky' needs it positive "
                "definite; use solver='lu' for any invertible mass matrix"
            )
    if not problem.constrained:
        return
    if "D_vv" in res:
        curved = res["D_vv"] * np.maximum(1.0, np.max(np.abs(vn), axis=-1))
        curved = curved > 1e3 * np.finfo(vn.dtype).eps * np.maximum(1.0, res["Jscale"])
        if curved.any():
            raise ValueError(
                "the velocity constraints D(q, qdot, t) must be affine in qdot, D = A(q, t) qdot + a(q, t), but "
                f"∂²D/∂qdot² ≠ 0 at the initial state (max |∂²D/∂qdot²| = {res['D_vv'][curved][0]:.3g})"
                f"{_where(curved)}: write them as linear in the velocities"
            )
    sv = res["sv"]
    rank_tol = max(sv.shape[-1], n) * np.finfo(sv.dtype).eps * 1e3
    deficient = sv[..., -1] <= rank_tol * np.maximum(sv[..., 0], np.finfo(sv.dtype).tiny)
    if deficient.any():
        raise ValueError(
            "the constraints are not independent at the initial state: the Jacobian ∂C/∂q has rank < "
            f"{sv.shape[-1]} (singular values {np.array2string(sv[deficient][0], precision=3)}){_where(deficient)}"
        )
    if not surface:
        return
    ctol = constraint_tolerance(qn.dtype)
    off = np.max(np.abs(res["c"]), axis=-1) if "c" in res else np.zeros(qn.shape[0])
    bad = off > ctol * np.maximum(1.0, np.max(np.abs(qn), axis=-1))
    if bad.any():
        raise ValueError(
            f"the initial state is off the constraint surface: max |C(q0, t0)| = {off.max():.3g} > tolerance "
            f"{ctol:.1g}{_where(bad)}. Use jl.project(L, C, q0, qdot0, t0) to move it onto C = 0."
        )
    offv = np.max(np.abs(res["cdot"]), axis=-1)
    vscale = np.maximum(1.0, res["Jscale"] * np.max(np.abs(vn), axis=-1))
    badv = offv > ctol * vscale
    if badv.any():
        raise ValueError(
            "the initial velocity violates the constraints: max |dC/dt| = |J qdot0 + ∂C/∂t| (or |D|) = "
            f"{offv.max():.3g} > tolerance{_where(badv)}. Use jl.project(L, C, q0, qdot0, t0) to fix it."
        )
