"""Rigid bodies and joints in a kinematic tree, and the Lagrangian of the tree.

Notation: link ``i`` has the frame ``(R_i, p_i)`` in the world (``x_world = R_i x_link + p_i``), reached from its
parent's frame through the joint's constant origin ``(R_o, p_o)`` and the joint motion:

- revolute and continuous: ``R_i = R_parent R_o Rot(a, q_k)``, one angle;
- prismatic: ``p_i = p_parent + R_parent p_o + R_parent R_o a q_k``, one length;
- fixed: no coordinate;
- free (a floating base): ``q = (x, y, z, q_x, q_y, q_z, q_w)``, the position of the link frame in the parent
  frame and a unit quaternion (Pinocchio's storage order), held on ``|quat|² = 1`` by a holonomic constraint.

A link's inertia is carried as its 10 standard parameters about the link frame,
``θ = [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` (Pinocchio's ``toDynamicParameters`` order),
with ``c`` the centre of mass and ``I = I_c + m (cᵀc 1 − c cᵀ)`` the inertia about the link origin, both in the
link frame. With ``v = R_iᵀ ṗ_i`` and ``ω = vee(R_iᵀ Ṙ_i)`` (the link's velocity and angular velocity in its own
frame) the kinetic and potential energies are

    T = Σ_i ½ m v·v + v·(ω × m c) + ½ ω·I ω        (= Σ ½ (m v_c·v_c + ω·I_c ω))
    V = −Σ_i g·(m p_i + R_i m c)                   (= −Σ m g·p_c)

and ``L = T − V`` is linear in θ, so the inverse-dynamics regressor is one ``jacfwd`` (``_inertial``).

A quaternion's four rates carry only three angular velocities, so ``T`` alone is singular in them. The free joint
adds ``½ k (quat·quatdot)²`` with ``k = (4/3) tr I`` (linear in θ): it vanishes on the constraint surface together
with its Euler–Lagrange term ``k (d/dt quat·quatdot) quat`` (the constraint's second derivative), so the motion is
unchanged, and it makes the mass matrix positive definite with the scale of the rotational block.

Geometry (parents, joint kinds, origins, axes) is static: constants folded into the traced program. The inertial
parameters, gravity and damping are data (pytree leaves): a new value never recompiles.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._dynamics import el_terms
from .._problem import make_problem
from .._system import System
from . import _recursive
from ._spatial import (
    axis_rotation,
    axis_rotation_entries,
    constant_matrix,
    constant_vector,
    matmul,
    quaternion_matrix,
    rmatvec,
    rpy_matrix,
    sadd,
    smul,
    ssum,
    vadd,
    vcross,
    vdot,
    vscale,
)

KINDS = ("revolute", "continuous", "prismatic", "fixed", "free")
_NQ = {"revolute": 1, "continuous": 1, "prismatic": 1, "fixed": 0, "free": 7}


def inertial_parameters(mass, com=(0.0, 0.0, 0.0), inertia=((0.0, 0.0, 0.0),) * 3) -> jax.Array:
    """The 10 standard parameters ``[m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` of a body of ``mass``, centre
    of mass ``com`` and 3×3 ``inertia`` about the centre of mass (link frame); ``I`` is taken about the link origin,
    ``I = I_c + m (cᵀc 1 − c cᵀ)`` (parallel axes)."""
    m = jnp.asarray(mass, dtype=jnp.result_type(float))
    c = jnp.asarray(com, dtype=m.dtype)
    Ic = jnp.asarray(inertia, dtype=m.dtype)
    if c.shape != (3,) or Ic.shape != (3, 3):
        raise ValueError(f"com must have shape (3,) and inertia (3, 3), got {c.shape} and {Ic.shape}")
    I = Ic + m * (jnp.dot(c, c) * jnp.eye(3) - jnp.outer(c, c))
    return jnp.concatenate([m[None], m * c, jnp.stack([I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])])


def _inertia_matrix(th):
    """The 3×3 ``I`` (about the link origin) of a parameter vector ``θ``."""
    return jnp.stack(
        [jnp.stack([th[4], th[5], th[7]]), jnp.stack([th[5], th[6], th[8]]), jnp.stack([th[7], th[8], th[9]])]
    )


@dataclasses.dataclass(frozen=True)
class Link:
    """A rigid body: ``mass``, centre of mass ``com`` and 3×3 ``inertia`` about the centre of mass, in the link frame.
    A link without mass (a frame, a tool point) is ``Link(name)``."""

    name: str
    mass: float = 0.0
    com: Sequence[float] = (0.0, 0.0, 0.0)
    inertia: Any = ((0.0, 0.0, 0.0),) * 3


@dataclasses.dataclass(frozen=True)
class Joint:
    """A joint of ``kind`` (``"revolute"``, ``"continuous"``, ``"prismatic"``, ``"fixed"``, ``"free"``) moving
    ``child`` against ``parent``: origin ``xyz``/``rpy`` in the parent frame (URDF's ``<origin>``), unit ``axis``
    in the joint frame, viscous ``damping`` (the force ``−d q̇``), and the limits ``lower``/``upper``/``effort``/
    ``velocity`` (kept for reference: the dynamics do not enforce them)."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: Sequence[float] = (0.0, 0.0, 0.0)
    rpy: Sequence[float] = (0.0, 0.0, 0.0)
    axis: Sequence[float] = (1.0, 0.0, 0.0)
    damping: float = 0.0
    lower: float | None = None
    upper: float | None = None
    effort: float | None = None
    velocity: float | None = None


@dataclasses.dataclass(frozen=True)
class Tree:
    """The static kinematic tree, links in depth-first order (root first). Hashable: it keys the compile cache.

    ``parents[i]`` is the parent link's index (−1 for the root), ``kinds[i]`` the kind of the joint into link ``i``
    (``"root"`` for the root), ``starts[i]`` its first coordinate, ``origins[i]`` the constant ``(R_o, p_o)`` as
    nested tuples, ``axes[i]`` the unit axis; ``bodies`` the indices of the links that move (those with a moving
    joint between them and the root), in the order of ``Robot.inertials`` and the regressor's columns.
    """

    links: tuple
    parents: tuple
    kinds: tuple
    joints: tuple
    starts: tuple
    origins: tuple
    axes: tuple
    bodies: tuple
    coords: tuple
    n: int

    def frames(self, q) -> list:
        """Every link's ``(R_i, p_i)`` in the world; constant frames stay NumPy."""
        out = []
        for i, (par, kind) in enumerate(zip(self.parents, self.kinds)):
            if par < 0:
                out.append((np.eye(3), np.zeros(3)))
                continue
            Rp, pp = out[par]
            Ro, po = (np.asarray(a, dtype=float) for a in self.origins[i])
            R, p = matmul(Rp, Ro), pp + matmul(Rp, po)
            k, a = self.starts[i], np.asarray(self.axes[i], dtype=float)
            if kind in ("revolute", "continuous"):
                R = matmul(R, axis_rotation(a, q[k]))
            elif kind == "prismatic":
                p = p + matmul(R, a) * q[k]
            elif kind == "free":
                p = p + matmul(R, q[k : k + 3])
                R = matmul(R, quaternion_matrix(q[k + 3 : k + 7]))
            out.append((R, p))
        return out

    def features(self, gravity, q, qdot) -> list:
        """``φ_i(q, q̇)``, 10 scalar entries per moving link, with ``L = Σ_i θ_i·φ_i`` (``θ_i`` the link's standard
        parameters): by one pass from the root, every quantity in the moving link's own frame and on scalar entries
        (``_spatial``): the angular velocity ``ω_i = R_relᵀ ω_p + a q̇``, the origin's velocity
        ``v_i = R_relᵀ (v_p + ω_p × p_rel + ṗ_rel)``, gravity ``g_i = R_relᵀ g_p`` and ``Φ_i = g·p_i = Φ_p +
        g_p·p_rel``, where ``(R_rel, p_rel)`` is the joint's transform in the parent frame. From
        ``T_i = ½ m v·v + v·(ω × m c) + ½ ω·I ω`` and ``V_i = −(m Φ_i + g_i·m c)``:

            φ_i = [½ v·v + Φ, v × ω + g_i, ½ ω_x², ω_x ω_y, ½ ω_y², ω_x ω_z, ω_y ω_z, ½ ω_z²]

        (plus ``(2/3)(quat·quaṫ)²`` on ``I_xx, I_yy, I_zz`` for a free joint's link, the module docstring's term).
        """
        g = jnp.asarray(gravity, dtype=jnp.result_type(q))
        zero3 = (0.0, 0.0, 0.0)
        state = [None] * len(self.links)
        state[0] = (zero3, zero3, (g[0], g[1], g[2]), 0.0)
        out = []
        moving = set(self.bodies)
        for i in range(1, len(self.links)):
            w, v, gl, phi = state[self.parents[i]]
            Ro = constant_matrix(self.origins[i][0])
            po = constant_vector(self.origins[i][1])
            # the joint's origin frame: rotated by R_o, displaced by p_o
            v = rmatvec(Ro, vadd(v, vcross(w, po)))
            phi = sadd(phi, vdot(gl, po))
            w, gl = rmatvec(Ro, w), rmatvec(Ro, gl)
            kind, k, a = self.kinds[i], self.starts[i], constant_vector(self.axes[i])
            if kind in ("revolute", "continuous"):
                Rj = axis_rotation_entries(a, jnp.cos(q[k]), jnp.sin(q[k]))
                w = vadd(rmatvec(Rj, w), vscale(qdot[k], a))
                v, gl = rmatvec(Rj, v), rmatvec(Rj, gl)
            elif kind == "prismatic":
                v = vadd(v, vadd(vcross(w, vscale(q[k], a)), vscale(qdot[k], a)))
                phi = sadd(phi, smul(vdot(gl, a), q[k]))
            elif kind == "free":
                r, rd = tuple(q[k : k + 3]), tuple(qdot[k : k + 3])
                Rj, wj = _quaternion_entries(q[k + 3 : k + 7], qdot[k + 3 : k + 7])
                v = rmatvec(Rj, vadd(v, vadd(vcross(w, r), rd)))
                phi = sadd(phi, vdot(gl, r))
                w, gl = vadd(rmatvec(Rj, w), wj), rmatvec(Rj, gl)
            state[i] = (w, v, gl, phi)
            if i not in moving:
                continue
            b = vadd(vcross(v, w), gl)
            ww = [smul(w[0], w[0]), smul(w[0], w[1]), smul(w[1], w[1]), smul(w[0], w[2]), smul(w[1], w[2]),
                  smul(w[2], w[2])]  # fmt: skip
            rot = [smul(0.5, ww[0]), ww[1], smul(0.5, ww[2]), ww[3], ww[4], smul(0.5, ww[5])]
            if kind == "free":
                qq = vdot(tuple(q[k + 3 : k + 7]), tuple(qdot[k + 3 : k + 7]))
                extra = (2.0 / 3.0) * qq * qq
                rot[0], rot[2], rot[5] = rot[0] + extra, rot[2] + extra, rot[5] + extra
            out.append([sadd(smul(0.5, vdot(v, v)), phi), *b, *rot])
        return out

    def lagrangian(self, theta, gravity, q, qdot):
        """``L = Σ_i θ_i·φ_i(q, q̇)`` (``features``), ``theta`` the links' parameters in ``bodies`` order."""
        dtype = jnp.result_type(q)
        L = 0.0
        for th, phi in zip(theta, self.features(gravity, q, qdot)):
            th = jnp.asarray(th, dtype=dtype)
            L = sadd(L, ssum(smul(th[j], f) for j, f in enumerate(phi)))
        return jnp.asarray(L, dtype=dtype)

    def feature_vector(self, gravity, q, qdot):
        """``φ(q, q̇)`` flat, ``(10·links,)``: ``L = θ·φ`` with ``θ = inertial_vector``."""
        dtype = jnp.result_type(q)
        return jnp.stack([jnp.asarray(f, dtype=dtype) for phi in self.features(gravity, q, qdot) for f in phi])

    def quaternions(self) -> tuple:
        """The first coordinate of each free joint's quaternion."""
        return tuple(s + 3 for s, kind in zip(self.starts, self.kinds) if kind == "free")


def _quaternion_entries(quat, rate):
    """The rotation ``R`` of ``quat/|quat|`` (stored ``(x, y, z, w)``) as rows of entries, and the body angular
    velocity of the normalized quaternion, ``ω = 2 vec(quat̄ ⊗ quaṫ) / |quat|²``. Both depend on the direction of
    ``quat`` alone, so ``L`` is exactly the rigid body's for any ``quat ≠ 0``; the constraint keeps ``|quat| = 1``."""
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    xd, yd, zd, wd = rate[0], rate[1], rate[2], rate[3]
    inv = 1.0 / (x * x + y * y + z * z + w * w)
    R = (
        ((w * w + x * x - y * y - z * z) * inv, 2 * (x * y - z * w) * inv, 2 * (x * z + y * w) * inv),
        (2 * (x * y + z * w) * inv, (w * w - x * x + y * y - z * z) * inv, 2 * (y * z - x * w) * inv),
        (2 * (x * z - y * w) * inv, 2 * (y * z + x * w) * inv, (w * w - x * x - y * y + z * z) * inv),
    )
    # quat̄ ⊗ quaṫ with quat̄ = (−v, w): vec = w v̇ − ẇ v − v × v̇
    omega = (
        2 * inv * (w * xd - wd * x - (y * zd - z * yd)),
        2 * inv * (w * yd - wd * y - (z * xd - x * zd)),
        2 * inv * (w * zd - wd * z - (x * yd - y * xd)),
    )
    return R, omega


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _lagrangian(tree: Tree, theta: tuple, gravity, q, qdot):
    """``L(q, q̇) = Σ θ_i·φ_i``, with its derivatives taken in forward mode (the rule below).

    Why: reverse mode through this straight line of scalar operations is very slow on XLA:CPU (the transposed
    program's pads and slices are fused into one loop that recomputes shared values: for the xArm 7 batched,
    ``jacfwd(grad L)`` cost 1400× forward-over-forward). The rule hands the engine's ``grad`` the gradient
    ``(∂L/∂q, ∂L/∂q̇)`` computed by forward tangents, so its transpose is a dot product, and every higher derivative
    is forward over forward. The function is the same; only the order of its derivatives changes
    (tests/test_multibody.py checks them against plain autodiff of ``Tree.lagrangian``).
    """
    return tree.lagrangian(theta, gravity, q, qdot)


@functools.partial(_lagrangian.defjvp, symbolic_zeros=True)
def _lagrangian_jvp(tree, primals, tangents):
    theta, gravity, q, qdot = primals
    dtheta, dgravity, dq, dqdot = tangents
    value = tree.lagrangian(theta, gravity, q, qdot)
    out = jnp.zeros_like(value)
    zero = jax.custom_derivatives.SymbolicZero
    if not isinstance(dq, zero):
        out = out + jax.jacfwd(lambda q_: tree.lagrangian(theta, gravity, q_, qdot))(q) @ dq
    if not isinstance(dqdot, zero):
        out = out + jax.jacfwd(lambda v_: tree.lagrangian(theta, gravity, q, v_))(qdot) @ dqdot
    if any(not isinstance(d, zero) for d in dtheta):
        # L is linear in θ: ∂L/∂θ_i = φ_i
        phi = tree.features(gravity, q, qdot)
        for f, d in zip(phi, dtheta):
            if not isinstance(d, zero):
                out = out + jnp.stack([jnp.asarray(x, value.dtype) for x in f]) @ d
    if not isinstance(dgravity, zero):
        out = out + jax.jacfwd(lambda g_: tree.lagrangian(theta, g_, q, qdot))(gravity) @ dgravity
    return value, out


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Model:
    """The Lagrangian ``L = T − V`` of a kinematic tree (see the module docstring), callable as ``L(q, q̇, t)``.

    ``inertials`` maps each moving link's name to its 10 standard parameters and ``gravity`` is the ``(3,)``
    acceleration of gravity: both data. ``extra``, when given, is a term ``L_e(q, q̇, t)`` added to ``L`` that is
    not a rigid body's (rotor inertia and joint springs of an MJCF model, ``_mjcf.JointTerms``).
    """

    tree: Tree = dataclasses.field(metadata={"static": True})
    inertials: dict
    gravity: Any
    extra: Callable | None = None

    def __call__(self, q, qdot, t):
        theta = tuple(self.inertials[self.tree.links[i]] for i in self.tree.bodies)
        L = _lagrangian(self.tree, theta, self.gravity, q, qdot)
        return L if self.extra is None else L + self.extra(q, qdot, t)

    @property
    def euler_lagrange_terms(self) -> Callable | None:
        """``(q, q̇, t) -> (M, f)`` of ``M q̈ = f`` (no forces) by Newton–Euler on the tree (``_recursive``), which
        the engine uses in place of autodiff of ``L`` (the same terms, from one pass out and back per column);
        ``None`` for a tree with a free joint, which autodiff handles. An ``extra`` term's share is added by autodiff."""
        if not _recursive.supported(self.tree):
            return None
        return self._recursive_terms

    def _recursive_terms(self, q, qdot, t):
        theta = tuple(self.inertials[self.tree.links[i]] for i in self.tree.bodies)
        M, f = _recursive.euler_lagrange_terms(self.tree, theta, self.gravity, q, qdot)  # L has no t
        if self.extra is None:
            return M, f
        # the extra term is small (rotor inertias, springs): its terms by autodiff, added (EL is linear in L)
        Me, fe = el_terms(make_problem(self.extra), q, qdot, t)
        return M + Me, f + fe

    def frames(self, q) -> list:
        """``[(R_i, p_i)]`` of every link, in ``tree.links`` order."""
        return [(jnp.asarray(R, q.dtype), jnp.asarray(p, q.dtype)) for R, p in self.tree.frames(q)]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JointForces:
    """``Q(q, q̇, t) = −d ⊙ q̇ + τ(q, q̇, t)``: viscous joint damping (``d`` data, zero on a free joint) and the
    optional joint inputs ``τ`` (torques on angles, forces on lengths)."""

    damping: Any
    inputs: Callable | None = None

    def __call__(self, q, qdot, t):
        Q = -jnp.asarray(self.damping, dtype=qdot.dtype) * qdot
        if self.inputs is not None:
            Q = Q + jnp.asarray(self.inputs(q, qdot, t), dtype=qdot.dtype)
        return Q


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ActuatedJointForces:
    """``Q(q, q̇, t, u) = −d ⊙ q̇ + S u``: the damping and the inputs ``u (k,)`` of ``simulate(..., controls=U)``,
    one per actuated coordinate (``S`` the static ``(n, k)`` selection: column ``j`` is coordinate
    ``actuated[j]``); torques on angles, forces on lengths."""

    damping: Any
    actuated: tuple = dataclasses.field(metadata={"static": True})

    @property
    def input_width(self) -> int:
        """``k``: the inputs a row of ``controls`` must have (checked by ``simulate``, ``sweep``, ``state_space``,
        ``fit``; a ``(K, 1)`` input would otherwise broadcast onto every actuated joint)."""
        return len(self.actuated)

    def __call__(self, q, qdot, t, u):
        Q = -jnp.asarray(self.damping, dtype=qdot.dtype) * qdot
        return Q.at[np.asarray(self.actuated, dtype=int)].add(jnp.asarray(u, dtype=qdot.dtype))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TreeConstraints:
    """The holonomic constraints of a tree: ``|quat|² − 1 = 0`` per free joint, then the loop closures
    ``loops`` (``_loops.LoopClosure``), stacked into ``C(q, t) -> (m,)``."""

    tree: Tree = dataclasses.field(metadata={"static": True})
    loops: tuple = ()

    def __call__(self, q, t):
        parts = [jnp.atleast_1d(jnp.dot(q[k : k + 4], q[k : k + 4]) - 1.0) for k in self.tree.quaternions()]
        parts += [loop(self.tree, q, t) for loop in self.loops]
        return jnp.concatenate(parts)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LinkOrigins:
    """``positions(q, t) -> (links, 3)``: every link frame's origin in the world, for drawing."""

    tree: Tree = dataclasses.field(metadata={"static": True})

    def __call__(self, q, t):
        return jnp.stack([jnp.broadcast_to(jnp.asarray(p, q.dtype), (3,)) for _, p in self.tree.frames(q)])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Robot(System):
    """A ``jl.System`` built from rigid bodies and joints; its Lagrangian is a ``Model``.

    ``coords`` name the coordinates (one per moving joint; ``name.x … name.qw`` for a free joint), ``positions``
    draws the link origins. ``inertials`` are the per-link standard parameters (data), ``with_inertials`` swaps
    them without recompiling, ``with_inputs`` adds joint torques/forces ``τ(q, q̇, t)``.
    """

    @property
    def model(self) -> Model:
        return self.lagrangian

    @property
    def tree(self) -> Tree:
        return self.lagrangian.tree

    @property
    def inertials(self) -> dict:
        """``{link name: (10,) standard parameters}`` of the moving links (order: ``tree.bodies``)."""
        return dict(self.lagrangian.inertials)

    @property
    def damping(self):
        return self.forces.damping

    def with_inertials(self, p) -> Robot:
        """The same robot with the inertial parameters ``p``: a dict like ``inertials`` (links left out keep their
        values) or a flat ``(10·links,)`` vector in ``inertial_vector`` order. Only data change: no recompile."""
        names = [self.tree.links[i] for i in self.tree.bodies]
        if isinstance(p, Mapping):
            unknown = sorted(set(p) - set(names))
            if unknown:
                raise ValueError(f"with_inertials: no moving link named {unknown}; the links are {names}")
            new = {**self.lagrangian.inertials, **p}
        else:
            if not isinstance(p, jax.core.Tracer) and np.shape(p) != (10 * len(names),):
                raise ValueError(f"with_inertials: a flat vector must have shape ({10 * len(names)},), "
                                 f"got {np.shape(p)}")
            new = {name: p[10 * j : 10 * j + 10] for j, name in enumerate(names)}
        return dataclasses.replace(self, lagrangian=dataclasses.replace(self.lagrangian, inertials=new))

    def with_inputs(self, inputs: Callable | None) -> Robot:
        """The same robot with joint inputs ``τ(q, q̇, t) -> (n,)`` added to the damping forces."""
        return dataclasses.replace(self, forces=dataclasses.replace(self.forces, inputs=inputs))

    def with_actuators(self, joints=None) -> Robot:
        """The same robot driven by ``simulate(..., controls=U)``: its forces become ``Q(q, q̇, t, u) = −d q̇ + S u``,
        ``u`` one input per joint named in ``joints`` (default: every coordinate, in ``coords`` order)."""
        names = self.coords if joints is None else (joints,) if isinstance(joints, str) else tuple(joints)
        unknown = [j for j in names if j not in self.coords]
        if unknown:
            raise ValueError(f"with_actuators: no coordinate named {unknown}; the coordinates are {self.coords}")
        if not names:
            raise ValueError("with_actuators: joints is empty; a robot without actuators is the robot itself")
        repeated = sorted({j for j in names if names.count(j) > 1})
        if repeated:
            raise ValueError(f"with_actuators: joints names {repeated} more than once; name each actuated joint once")
        index = tuple(self.coords.index(j) for j in names)
        return dataclasses.replace(self, forces=ActuatedJointForces(self.forces.damping, index))

    def with_damping(self, damping) -> Robot:
        """The same robot with viscous joint damping ``d`` (a scalar or ``(n,)``): the forces ``−d ⊙ q̇``."""
        d = jnp.broadcast_to(jnp.asarray(damping, dtype=jnp.result_type(float)), (self.tree.n,))
        return dataclasses.replace(self, forces=dataclasses.replace(self.forces, damping=d))

    def with_gravity(self, gravity) -> Robot:
        return dataclasses.replace(self, lagrangian=dataclasses.replace(self.lagrangian, gravity=gravity))


def _check_link(link: Link):
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves((link.mass, link.com, link.inertia))):
        return  # traced inertial data (a jl.fit model): value checks run on concrete values only
    m = float(link.mass)
    I = np.asarray(link.inertia, dtype=float)
    c = np.asarray(link.com, dtype=float)
    where = f"link {link.name!r}"
    if c.shape != (3,) or I.shape != (3, 3):
        raise ValueError(f"{where}: com must have 3 entries and inertia be 3×3")
    if not (np.isfinite(m) and np.all(np.isfinite(I)) and np.all(np.isfinite(c))):
        raise ValueError(f"{where}: mass, com and inertia must be finite")
    if m < 0:
        raise ValueError(f"{where}: mass must be non-negative, got {m}")
    if not np.allclose(I, I.T, rtol=0, atol=1e-12 * max(1.0, np.abs(I).max())):
        raise ValueError(f"{where}: inertia must be symmetric")


def assemble(
    links: Sequence[Link],
    joints: Sequence[Joint],
    *,
    gravity=(0.0, 0.0, -9.81),
    name: str = "robot",
    q0=None,
    qdot0=None,
) -> Robot:
    """A ``Robot`` from ``links`` and the ``joints`` that connect them into a tree.

    The root is the one link that is no joint's child. Coordinates are the moving joints in depth-first order
    from the root, a link's children visited in the order of their joints' names (the order of urdfdom and
    Pinocchio). ``q0`` defaults to zero angles and lengths and identity quaternions, ``qdot0`` to rest.
    """
    by_name = {}
    for link in links:
        if link.name in by_name:
            raise ValueError(f"two links are named {link.name!r}")
        _check_link(link)
        by_name[link.name] = link
    children: dict[str, list[Joint]] = {n: [] for n in by_name}
    parent_of: dict[str, Joint] = {}
    seen = set()
    for j in joints:
        if j.name in seen:
            raise ValueError(f"two joints are named {j.name!r}")
        seen.add(j.name)
        if j.kind not in KINDS:
            raise ValueError(f"joint {j.name!r}: unknown kind {j.kind!r}; use one of {KINDS}")
        for end in (j.parent, j.child):
            if end not in by_name:
                raise ValueError(f"joint {j.name!r} names the link {end!r}, which is not defined")
        if j.child in parent_of:
            raise ValueError(f"link {j.child!r} is the child of two joints ({parent_of[j.child].name!r}, {j.name!r})")
        parent_of[j.child] = j
        children[j.parent].append(j)
    roots = [n for n in by_name if n not in parent_of]
    if len(roots) != 1:
        raise ValueError(f"the links must form one tree with one root; roots found: {roots}")

    order, parents, kinds, jnames, starts, origins, axes, coords = [], [], [], [], [], [], [], []
    moving: list[bool] = []
    n = 0

    def visit(link_name: str, parent: int, joint: Joint | None):
        nonlocal n
        i = len(order)
        order.append(link_name)
        parents.append(parent)
        if joint is None:
            kinds.append("root"), jnames.append(""), starts.append(0), moving.append(False)
            origins.append(((tuple(map(tuple, np.eye(3)))), (0.0, 0.0, 0.0)))
            axes.append((0.0, 0.0, 0.0))
        else:
            xyz, rpy = np.asarray(joint.xyz, float), np.asarray(joint.rpy, float)
            axis = np.asarray(joint.axis, float)
            if xyz.shape != (3,) or rpy.shape != (3,) or axis.shape != (3,):
                raise ValueError(f"joint {joint.name!r}: xyz, rpy and axis must have 3 entries each")
            if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(rpy)) and np.all(np.isfinite(axis))):
                raise ValueError(f"joint {joint.name!r}: xyz, rpy and axis must be finite")
            if joint.kind in ("revolute", "continuous", "prismatic"):
                norm = np.linalg.norm(axis)
                if norm == 0:
                    raise ValueError(f"joint {joint.name!r}: the axis must be nonzero")
                axis = axis / norm
            kinds.append(joint.kind), jnames.append(joint.name), starts.append(n)
            moving.append(joint.kind != "fixed" or moving[parent])
            origins.append((tuple(map(tuple, rpy_matrix(rpy))), tuple(xyz)))
            axes.append(tuple(axis))
            if joint.kind == "free":
                coords.extend(f"{joint.name}.{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw"))
            elif joint.kind != "fixed":
                coords.append(joint.name)
            n += _NQ[joint.kind]
        for j in sorted(children[link_name], key=lambda j: j.name):
            visit(j.child, i, j)

    visit(roots[0], -1, None)
    bodies = tuple(i for i in range(len(order)) if moving[i])
    tree = Tree(
        links=tuple(order), parents=tuple(parents), kinds=tuple(kinds), joints=tuple(jnames), starts=tuple(starts),
        origins=tuple(origins), axes=tuple(axes), bodies=bodies, coords=tuple(coords), n=n,
    )  # fmt: skip
    if n == 0:
        raise ValueError("the robot has no moving joint")
    dtype = jnp.result_type(float)
    inertials = {order[i]: inertial_parameters(l.mass, l.com, l.inertia) for i in bodies for l in [by_name[order[i]]]}
    damping = [0.0] * n
    for i, link_name in enumerate(order):
        j = parent_of.get(link_name)
        if j is not None and j.kind in ("revolute", "continuous", "prismatic"):
            d = j.damping
            if not isinstance(d, jax.core.Tracer) and not (np.isfinite(d) and d >= 0):
                raise ValueError(f"joint {j.name!r}: damping must be finite and non-negative, got {d}")
            damping[starts[i]] = d
    if q0 is None:
        q0 = np.zeros(n)
        for k in tree.quaternions():
            q0[k + 3] = 1.0
    q0 = jnp.asarray(q0, dtype=dtype)
    qdot0 = jnp.zeros(n, dtype) if qdot0 is None else jnp.asarray(qdot0, dtype=dtype)
    if q0.shape != (n,) or qdot0.shape != (n,):
        raise ValueError(f"q0 and qdot0 must have shape ({n},), got {q0.shape} and {qdot0.shape}")
    constraints = TreeConstraints(tree) if tree.quaternions() else None
    links_drawn = tuple((parents[i], i) for i in range(1, len(order)))
    return Robot(
        Model(tree, inertials, jnp.stack([jnp.asarray(x, dtype=dtype) for x in gravity])),
        constraints=constraints,
        forces=JointForces(jnp.stack([jnp.asarray(d, dtype=dtype) for d in damping])),
        q0=q0,
        qdot0=qdot0,
        positions=LinkOrigins(tree),
        coords=tree.coords,
        links=links_drawn,
        name=name,
    )
