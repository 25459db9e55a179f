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
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _route
from .._dynamics import el_terms
from .._problem import make_problem
from .._system import System
from . import _recursive, _tree
from ._spatial import (
    axis_rotation,
    axis_rotation_entries,
    constant_matrix,
    constant_vector,
    matmul,
    matrix_rpy,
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


class PhysicalInertiaWarning(UserWarning):
    """A link's inertia that no rigid body has: a negative principal moment, or moments that violate the triangle
    inequality ``I₃ ≤ I₁ + I₂``. Loaded all the same (published robot files have them)."""


KINDS = ("revolute", "continuous", "prismatic", "fixed", "free")
_NQ = {"revolute": 1, "continuous": 1, "prismatic": 1, "fixed": 0, "free": 7}


def inertial_parameters(mass, com=(0.0, 0.0, 0.0), inertia=((0.0, 0.0, 0.0),) * 3) -> jax.Array:
    """The 10 standard parameters ``[m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` of a body of ``mass``, centre
    of mass ``com`` and 3×3 ``inertia`` about the centre of mass (link frame); ``I`` is taken about the link origin,
    ``I = I_c + m (cᵀc 1 − c cᵀ)`` (parallel axes)."""
    dtype = jnp.result_type(float)
    # NumPy for concrete values (one device transfer per link rather than a dozen eager operations: a robot of
    # thousands of links builds in a blink), jnp for traced ones (a jl.fit model)
    xp = np if _is_concrete(mass, com, inertia) else jnp
    m = xp.asarray(mass, dtype=dtype)
    c = xp.asarray(com, dtype=dtype)
    Ic = xp.asarray(inertia, dtype=dtype)
    if c.shape != (3,) or Ic.shape != (3, 3):
        raise ValueError(f"com must have shape (3,) and inertia (3, 3), got {c.shape} and {Ic.shape}")
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused by assemble, naming the link
        I = Ic + m * (xp.dot(c, c) * xp.eye(3) - xp.outer(c, c))
        out = xp.concatenate([m[None], m * c, xp.stack([I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])])
    return jnp.asarray(out, dtype=dtype)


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
    ``velocity`` (kept for reference: the dynamics do not enforce them). A joint with ``mimic`` (a leader joint's
    name) follows it, ``q = multiplier · q_leader + offset`` (URDF's ``<mimic>``; see ``assemble``)."""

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
    mimic: str | None = None
    multiplier: float = 1.0
    offset: float = 0.0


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

    def owners(self) -> tuple:
        """For each moving link (``bodies`` order), the index of the link whose moving joint carries it: itself when
        its own joint moves, else its nearest ancestor through fixed joints (Pinocchio's body of that joint)."""
        out = {}
        for i in self.bodies:
            out[i] = i if self.kinds[i] != "fixed" else out[self.parents[i]]
        return tuple(out[i] for i in self.bodies)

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
        """``(q, q̇, t) -> (M, f)`` of ``M q̈ = f`` (no forces), which the engine uses in place of autodiff of ``L``
        (the same terms): Newton–Euler unrolled on scalar entries (``_recursive``) for a small tree, the loops over
        the links (``_tree``) beyond, as ``_route.tree_backend`` decides; ``None`` for a tree neither covers,
        which autodiff handles. An ``extra`` term's share is added by autodiff."""
        backend = self.evaluation
        return None if backend is None else functools.partial(self._terms, backend)

    @property
    def evaluation(self) -> str | None:
        """How ``euler_lagrange_terms`` evaluates the tree: ``"unrolled"``, ``"loops"`` or ``None``
        (``_route.tree_backend``)."""
        return _route.tree_backend(self.tree, unrolled=_recursive.supported(self.tree),
                                   loops=_tree.supported(self.tree))  # fmt: skip

    @property
    def forward_dynamics(self) -> Callable | None:
        """``(q, q̇, t, Q) -> q̈`` solving ``M q̈ = f + Q`` by the articulated-body algorithm (``_tree``, O(N) per
        state, no ``M`` formed), which the engine uses for unconstrained motion when ``_route.tree_backend`` picks
        it (a large tree, a free base included, without an ``extra`` term); else ``None``."""
        if self.extra is not None or not _tree.forward_dynamics_supported(self.tree):
            return None
        if _route.tree_backend(self.tree, unrolled=False, loops=True, forward=True) != "articulated":
            return None
        return self._articulated

    def quaternion_weights(self, constraints) -> tuple | None:
        """``k_j = (4/3) tr I`` of each free joint's regularizing term ``½ k_j (quat_j·quaṫ_j)²`` (module docstring),
        when ``constraints`` are this tree's unit quaternions and nothing else (``TreeConstraints.unit_quaternions``)
        and ``L`` has no ``extra`` term; else ``None``. Then ``quat_j`` (zero elsewhere) is an eigenvector of ``M``
        with eigenvalue ``k_j |quat_j|²``: a quaternion's radial rate moves no link (``S quat = 0``, since
        ``E(quat) quat = 0``), so only the regularizing term sees it. The tree backend solves the constraints in
        closed form with it (``_backends.tree``)."""
        starts = getattr(constraints, "unit_quaternions", None)
        if not starts or self.extra is not None or constraints.tree != self.tree or not _tree.supported(self.tree):
            return None  # the tree backend's terms serve one free joint, at the root (_tree.supported)
        theta = tuple(self.inertials[self.tree.links[i]] for i in self.tree.bodies)
        return (_tree._regularizer(_tree.layout(self.tree), theta, self.tree),)  # the k of the loops' own M

    def _articulated(self, q, qdot, t, Q):
        theta = tuple(self.inertials[self.tree.links[i]] for i in self.tree.bodies)
        return _tree.forward_dynamics(self.tree, theta, self.gravity, q, qdot, Q)

    def _terms(self, backend, q, qdot, t):
        theta = tuple(self.inertials[self.tree.links[i]] for i in self.tree.bodies)
        evaluate = _recursive.euler_lagrange_terms if backend == "unrolled" else _tree.euler_lagrange_terms
        M, f = evaluate(self.tree, theta, self.gravity, q, qdot)  # L has no t
        if self.extra is None:
            return M, f
        # the extra term is small (rotor inertias, springs): its terms by autodiff, added (EL is linear in L)
        Me, fe = el_terms(make_problem(self.extra), q, qdot, t)
        return M + Me, f + fe

    def frames(self, q) -> list:
        """``[(R_i, p_i)]`` of every link, in ``tree.links`` order."""
        return [(jnp.asarray(R, q.dtype), jnp.asarray(p, q.dtype)) for R, p in self.tree.frames(q)]


@dataclasses.dataclass(frozen=True)
class Coupling:
    """A static linear map from the coordinates ``q (n,)`` to the tree's ``q_full = G q + b (n_full,)``: the mimic
    joints' ``q_m = multiplier · q_l + offset`` (``G`` a 0/1/multiplier matrix, ``b`` the offsets). ``coords``
    names the ``n`` coordinates. Hashable: it is part of the compiled program."""

    G: tuple
    b: tuple
    coords: tuple

    def full(self, q):
        """``G q + b``; for velocities and accelerations (no offset) use ``rate``."""
        q = self.rate(q)
        return q + np.asarray(self.b, dtype=float).astype(q.dtype)

    def rate(self, qdot):
        """``G q̇``."""
        qdot = jnp.asarray(qdot, dtype=jnp.result_type(qdot, float))  # an integer state must not truncate G
        return qdot @ np.asarray(self.G, dtype=float).T.astype(qdot.dtype)

    def reduce(self, tau):
        """``Gᵀ τ``: a generalized force on ``q_full`` as one on ``q`` (virtual work), along the last axis."""
        tau = jnp.asarray(tau, dtype=jnp.result_type(tau, float))
        return tau @ np.asarray(self.G, dtype=float).astype(tau.dtype)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Coupled:
    """The Lagrangian of a tree whose coordinates are coupled linearly (mimic joints):
    ``L(q, q̇, t) = L_full(G q + b, G q̇, t)`` with ``L_full`` the ``Model`` and ``(G, b)`` the ``Coupling``.

    The Euler–Lagrange equations are covariant under that point transform, so any backend's terms of ``L_full``
    give the reduced ones, ``M = Gᵀ M_full G`` and ``f = Gᵀ f_full`` (evaluated at ``(G q + b, G q̇)``): this is the
    one place where the coupling meets the dynamics, whichever backend serves ``Model.euler_lagrange_terms``.
    """

    model: Model
    coupling: Coupling = dataclasses.field(metadata={"static": True})

    def __call__(self, q, qdot, t):
        return self.model(self.coupling.full(q), self.coupling.rate(qdot), t)

    @property
    def tree(self) -> Tree:
        return self.model.tree

    @property
    def inertials(self) -> dict:
        return self.model.inertials

    @property
    def gravity(self):
        return self.model.gravity

    @property
    def evaluation(self) -> str | None:
        return self.model.evaluation

    @property
    def euler_lagrange_terms(self) -> Callable | None:
        """``(q, q̇, t) -> (Gᵀ M_full G, Gᵀ f_full)`` from the model's terms; ``None`` where the model has none."""
        if self.model.euler_lagrange_terms is None:
            return None
        return self._coupled_terms

    def _coupled_terms(self, q, qdot, t):
        c = self.coupling
        M, f = self.model.euler_lagrange_terms(c.full(q), c.rate(qdot), t)
        return c.reduce(c.reduce(M).T), c.reduce(f)

    def frames(self, q) -> list:
        return self.model.frames(self.coupling.full(q))


class Limits(NamedTuple):
    """A robot's joint limits, ``(n,)`` NumPy arrays in ``coords`` order: ``lower``/``upper`` positions (``∓inf``
    where absent, and for continuous and free joints), ``velocity`` and ``effort`` (``inf`` where absent). Data for
    a planner or a controller: the dynamics do not enforce them."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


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
    coupling: Coupling | None = dataclasses.field(default=None, metadata={"static": True})

    @property
    def unit_quaternions(self) -> tuple:
        """The first coordinate of each quaternion when the constraints are the unit quaternions alone (no loop, no
        coupling), else ``()``."""
        return () if self.loops or self.coupling is not None else self.tree.quaternions()

    def __call__(self, q, t):
        q = q if self.coupling is None else self.coupling.full(q)
        parts = [jnp.atleast_1d(jnp.dot(q[k : k + 4], q[k : k + 4]) - 1.0) for k in self.tree.quaternions()]
        parts += [loop(self.tree, q, t) for loop in self.loops]
        return jnp.concatenate(parts)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LinkOrigins:
    """``positions(q, t) -> (links, 3)``: every link frame's origin in the world, for drawing."""

    tree: Tree = dataclasses.field(metadata={"static": True})
    coupling: Coupling | None = dataclasses.field(default=None, metadata={"static": True})

    def __call__(self, q, t):
        q = q if self.coupling is None else self.coupling.full(q)
        return jnp.stack([jnp.broadcast_to(jnp.asarray(p, q.dtype), (3,)) for _, p in self.tree.frames(q)])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Robot(System):
    """A ``jl.System`` built from rigid bodies and joints; its Lagrangian is a ``Model`` (or a ``Coupled`` model,
    for mimic joints).

    ``coords`` name the coordinates (one per moving joint; ``name.x … name.qw`` for a free joint), ``positions``
    draws the link origins. ``inertials`` are the per-link standard parameters (data), ``with_inertials`` swaps
    them without recompiling, ``with_inputs`` adds joint torques/forces ``τ(q, q̇, t)``, ``limits`` are the joints'
    limits (data only).
    """

    joint_limits: Limits | None = dataclasses.field(default=None, metadata={"static": True})

    @property
    def model(self) -> Model:
        """The tree's ``Model`` (for mimic joints, the full model behind the coupling)."""
        L = self.lagrangian
        return L.model if isinstance(L, Coupled) else L

    @property
    def tree(self) -> Tree:
        return self.lagrangian.tree

    @property
    def coupling(self) -> Coupling | None:
        """The mimic joints' ``Coupling`` ``q_full = G q + b``, or ``None``."""
        L = self.lagrangian
        return L.coupling if isinstance(L, Coupled) else None

    def full_coordinates(self, q):
        """The tree's coordinates ``q_full (…, tree.n)`` of ``q`` (``G q + b`` for mimic joints, else ``q``)."""
        c = self.coupling
        return jnp.asarray(q) if c is None else c.full(q)

    @property
    def limits(self) -> Limits:
        """``Limits`` (``.lower``, ``.upper``, ``.velocity``, ``.effort``), each ``(n,)`` in ``coords`` order, inf where
        the file gives none."""
        if self.joint_limits is None:
            n = len(self.coords)
            return Limits(np.full(n, -np.inf), np.full(n, np.inf), np.full(n, np.inf), np.full(n, np.inf))
        return Limits(*(np.asarray(x, dtype=float) for x in self.joint_limits))

    @property
    def inertials(self) -> dict:
        """``{link name: (10,) standard parameters}`` of the moving links (order: ``tree.bodies``)."""
        return dict(self.lagrangian.inertials)

    @property
    def damping(self):
        return self.forces.damping

    def _with_model(self, **changes) -> Robot:
        """The same robot with the tree ``Model``'s fields changed (behind the coupling, if any)."""
        model = dataclasses.replace(self.model, **changes)
        L = self.lagrangian
        return dataclasses.replace(self, lagrangian=dataclasses.replace(L, model=model) if isinstance(L, Coupled)
                                   else model)  # fmt: skip

    def with_inertials(self, p) -> Robot:
        """The same robot with the inertial parameters ``p``: a dict like ``inertials`` (links left out keep their
        values, each a ``(10,)`` vector), a flat ``(10·bodies,)`` vector in ``inertial_vector`` order (one body per
        moving joint, given to the joint's own link; the links fixed to it become massless) or a flat
        ``(10·links,)`` vector per moving link (``inertial_vector(robot, merge=False)``). Only data change: no
        recompile."""
        names = [self.tree.links[i] for i in self.tree.bodies]
        if isinstance(p, Mapping):
            unknown = sorted(set(p) - set(names))
            if unknown:
                raise ValueError(f"with_inertials: no moving link named {_short(unknown)}; the links are "
                                 f"{_short(names)}")  # fmt: skip
            for k, v in p.items():
                if np.shape(v) != (10,):
                    raise ValueError(f"with_inertials: link {k!r} needs its 10 standard parameters, got shape "
                                     f"{np.shape(v)}")  # fmt: skip
            new = {**self.lagrangian.inertials, **p}
        else:
            owners = self.tree.owners()
            carried = [self.tree.links[i] for i in dict.fromkeys(owners)]
            if np.shape(p) == (10 * len(carried),):
                # inertial_vector's (merged) order: each moving joint's body on its own link, its fixed links empty
                zero = jnp.zeros(10, dtype=jnp.result_type(p))
                new = {name: zero for name in names}
                new.update({name: p[10 * j : 10 * j + 10] for j, name in enumerate(carried)})
            elif np.shape(p) == (10 * len(names),):
                new = {name: p[10 * j : 10 * j + 10] for j, name in enumerate(names)}
            else:
                raise ValueError(f"with_inertials: a flat vector must have shape ({10 * len(carried)},) (one body per "
                                 f"moving joint, inertial_vector's order) or ({10 * len(names)},) (per moving link), "
                                 f"got {np.shape(p)}")  # fmt: skip
        return self._with_model(inertials=new)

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
        """The same robot with viscous joint damping ``d`` (a scalar or ``(n,)``, non-negative): the forces
        ``−d ⊙ q̇``. A free joint is never damped: its seven coordinates get ``0`` whatever ``d`` holds there (a
        free body's quaternion rates are not a joint's velocity; damp it explicitly with ``with_inputs``)."""
        n = len(self.coords)
        if _is_concrete(damping):
            try:
                d = np.asarray(damping, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"with_damping: d must be a number or ({n},) numbers, got {_short(damping)}") from None
            if d.shape not in ((), (n,)):
                raise ValueError(f"with_damping: d must be a scalar or have shape ({n},) (one per coordinate), got "
                                 f"shape {d.shape}")  # fmt: skip
            if not np.all(np.isfinite(d)) or np.any(d < 0):
                raise ValueError(f"with_damping: d must be finite and non-negative, got {_short(damping)}")
        elif np.shape(damping) not in ((), (n,)):
            raise ValueError(f"with_damping: d must be a scalar or have shape ({n},), got shape {np.shape(damping)}")
        free_coords = {f"{j}.{c}" for j, kind in zip(self.tree.joints, self.tree.kinds) if kind == "free"
                       for c in ("x", "y", "z", "qx", "qy", "qz", "qw")}  # fmt: skip
        free = np.array([c in free_coords for c in self.coords])
        d = jnp.broadcast_to(jnp.asarray(damping, dtype=jnp.result_type(float)), (n,))
        d = jnp.where(free, 0.0, d) if free.any() else d
        return dataclasses.replace(self, forces=dataclasses.replace(self.forces, damping=d))

    def with_gravity(self, gravity) -> Robot:
        """The same robot under ``gravity (3,)`` (data: no recompile)."""
        check_gravity(gravity, "with_gravity: gravity")
        return self._with_model(gravity=jnp.asarray(gravity, dtype=jnp.result_type(float)))


def _short(value, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, so that a refusal stays one short line whatever it echoes."""
    return bounded(repr(value), limit)


def bounded(text: str, limit: int = 300) -> str:
    """``text`` on one line and cut to ``limit`` characters (a name in a hostile file can be megabytes long)."""
    text = " ".join(text.split())
    half = limit // 2
    return text if len(text) <= limit else text[:half] + "…" + text[-(limit - half - 1) :]  # the reason comes last


def _is_concrete(*values) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(values))


def check_flag(value, name: str) -> bool:
    """``value`` as a bool: ``True``/``False`` (NumPy's too) only, so that a string such as ``'no'`` is refused."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {_short(value)}")
    return bool(value)


def check_gravity(gravity, where: str = "gravity") -> None:
    """A ``ValueError`` unless ``gravity`` is three finite numbers (concrete values only: a traced one passes)."""
    if not _is_concrete(gravity):
        return
    try:
        g = np.asarray(gravity, dtype=float)
    except (TypeError, ValueError):
        g = None
    if isinstance(gravity, (str, bytes)) or g is None or g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"{where} must be 3 finite numbers (the acceleration of gravity, e.g. (0, 0, -9.81)), "
                         f"got {_short(gravity)}")  # fmt: skip


def _check_link(link: Link):
    if not _is_concrete(link.mass, link.com, link.inertia):
        return  # traced inertial data (a jl.fit model): value checks run on concrete values only
    where = f"link {link.name!r}"
    try:
        m = float(link.mass)
        I = np.asarray(link.inertia, dtype=float)
        c = np.asarray(link.com, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: mass, com and inertia must be numbers") from None
    if c.shape != (3,) or I.shape != (3, 3):
        raise ValueError(f"{where}: com must have 3 entries and inertia be 3×3")
    if not (np.isfinite(m) and np.all(np.isfinite(I)) and np.all(np.isfinite(c))):
        raise ValueError(f"{where}: mass, com and inertia must be finite")
    if m < 0:
        raise ValueError(f"{where}: mass must be non-negative, got {m}")
    scale = max(1.0, np.abs(I).max()) if I.size else 1.0
    if not np.allclose(I, I.T, rtol=0, atol=1e-12 * scale):
        raise ValueError(f"{where}: inertia must be symmetric")
    # a body's inertia about its centre of mass has principal moments ≥ 0, each at most the sum of the other two
    # (the triangle inequalities). Published robot files break both (example-robot-data's Romeo, Alex…) and
    # Pinocchio loads them, so this is said, with the link, rather than refused; a small relative tolerance
    # admits rounding.
    e = np.linalg.eigvalsh(0.5 * (I + I.T))
    tol = 1e-6 * max(np.abs(e).max(), 1e-300)
    if e[0] < -tol or e[2] > e[0] + e[1] + tol:
        what = "a negative principal moment" if e[0] < -tol else "moments that violate the triangle inequality"
        warnings.warn(f"{where}: the inertia has {what} {_short(tuple(float(x) for x in e))}: no rigid body has it",
                      PhysicalInertiaWarning, stacklevel=4)  # fmt: skip


def _unit_axis(joint: Joint) -> np.ndarray:
    """The joint's axis scaled to unit length; scaled by its largest entry first, so that neither a huge axis
    (``1e200``) overflows nor a tiny one (``1e-320``) underflows the norm."""
    axis = np.asarray(joint.axis, float)
    big = np.abs(axis).max()
    if big == 0:
        raise ValueError(f"joint {joint.name!r}: the axis must be nonzero")
    axis = axis / big
    return axis / np.linalg.norm(axis)


def _check_joint(joint: Joint) -> None:
    try:
        xyz, rpy, axis = (np.asarray(x, float) for x in (joint.xyz, joint.rpy, joint.axis))
    except (TypeError, ValueError):
        raise ValueError(f"joint {joint.name!r}: xyz, rpy and axis must be numbers") from None
    if xyz.shape != (3,) or rpy.shape != (3,) or axis.shape != (3,):
        raise ValueError(f"joint {joint.name!r}: xyz, rpy and axis must have 3 entries each")
    if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(rpy)) and np.all(np.isfinite(axis))):
        raise ValueError(f"joint {joint.name!r}: xyz, rpy and axis must be finite")
    for attr in ("lower", "upper", "effort", "velocity"):
        value = getattr(joint, attr)
        if value is not None and (isinstance(value, str) or not np.isscalar(value) or np.isnan(value)):
            raise ValueError(f"joint {joint.name!r}: {attr} must be a number or None, got {_short(value)}")
    if joint.lower is not None and joint.upper is not None and joint.lower > joint.upper:
        raise ValueError(f"joint {joint.name!r}: the lower limit {joint.lower} is above the upper {joint.upper}")
    for attr in ("effort", "velocity"):
        if getattr(joint, attr) is not None and getattr(joint, attr) < 0:
            raise ValueError(f"joint {joint.name!r}: the {attr} limit must be non-negative, got {getattr(joint, attr)}")


def _coupling(tree: Tree, joints: Mapping[str, Joint]) -> Coupling | None:
    """The ``Coupling`` of the tree's mimic joints (``None`` without any): each mimic coordinate follows its leader's,
    ``q_m = multiplier · q_l + offset``, a chain of mimics resolved to the first leader that is no mimic."""
    follows = {}
    for name in tree.joints:
        j = joints.get(name)
        if j is None or j.mimic is None or j.kind == "fixed":  # a fixed joint's <mimic> moves nothing (Pinocchio)
            continue
        leader = joints.get(j.mimic)
        if leader is None:
            raise ValueError(f"joint {name!r} mimics {_short(j.mimic)}, which is no joint of the tree")
        if j.kind not in ("revolute", "continuous", "prismatic") or leader.kind not in (
                "revolute", "continuous", "prismatic"):  # fmt: skip
            raise ValueError(f"joint {name!r}: a mimic joint and its leader {leader.name!r} must both be revolute, "
                             "continuous or prismatic (a locked leader needs its mimics locked too)")  # fmt: skip
        if not (np.isfinite(j.multiplier) and np.isfinite(j.offset)):
            raise ValueError(f"joint {name!r}: the mimic multiplier and offset must be finite")
        follows[name] = (j.mimic, float(j.multiplier), float(j.offset))
    if not follows:
        return None
    full = {name: k for name, k in zip(tree.joints, tree.starts) if name in joints and joints[name].kind != "fixed"}
    free = [c for c in tree.coords if c not in follows]
    G = np.zeros((tree.n, len(free)))
    b = np.zeros(tree.n)
    for c, name in enumerate(free):
        G[tree.coords.index(name), c] = 1.0
    for name in follows:
        a, off, leader, seen = 1.0, 0.0, name, {name}
        while leader in follows:  # q_name = a q_leader + off, walked up the chain of mimics
            nxt, mult, o = follows[leader]
            a, off = a * mult, a * o + off
            if nxt in seen:
                raise ValueError(f"joint {name!r}: its mimic joints form a cycle ({sorted(seen)[:4]})")
            seen.add(nxt)
            leader = nxt
        G[full[name], free.index(leader)] = a
        b[full[name]] = off
    return Coupling(tuple(map(tuple, G)), tuple(b), tuple(free))


def _locked(joints: Sequence[Joint], lock: Mapping[str, float] | None) -> list[Joint]:
    """``joints`` with those named in ``lock`` made fixed at the given value: the fixed joint's origin absorbs the
    joint's transform there, ``(R_o Rot(a, v), p_o)`` for an angle and ``(R_o, p_o + R_o a v)`` for a length
    (Pinocchio's ``buildReducedModel``)."""
    if lock is None:
        return list(joints)
    if not isinstance(lock, Mapping):
        raise ValueError(f"lock must be a mapping {{joint name: value}}, got {type(lock).__name__}")
    by_name = {j.name: j for j in joints}
    unknown = [k for k in lock if k not in by_name]
    if unknown:
        raise ValueError(f"lock: no joint named {_short(unknown)}; the joints are {_short(sorted(by_name))}")
    out = []
    for j in joints:
        if j.name not in lock:
            out.append(j)
            continue
        if j.kind not in ("revolute", "continuous", "prismatic"):
            raise ValueError(f"lock: joint {j.name!r} is {j.kind}; only revolute, continuous or prismatic joints lock")
        try:
            v = float(lock[j.name])
        except (TypeError, ValueError):
            v = float("nan")
        if not np.isfinite(v):
            raise ValueError(f"lock: the value of joint {j.name!r} must be a finite number, got {_short(lock[j.name])}")
        _check_joint(j)
        Ro, po, a = rpy_matrix(j.rpy), np.asarray(j.xyz, float), _unit_axis(j)
        if j.kind == "prismatic":
            R, p = Ro, po + Ro @ a * v
        else:
            R, p = Ro @ np.asarray(axis_rotation(a, v)), po
        out.append(dataclasses.replace(j, kind="fixed", xyz=tuple(map(float, p)), rpy=matrix_rpy(R), mimic=None))
    return out


MIMIC = ("couple", "independent")


def assemble(
    links: Sequence[Link],
    joints: Sequence[Joint],
    *,
    gravity=(0.0, 0.0, -9.81),
    name: str = "robot",
    q0=None,
    qdot0=None,
    mimic: str = "couple",
    lock: Mapping[str, float] | None = None,
) -> Robot:
    """A ``Robot`` from ``links`` and the ``joints`` that connect them into a tree.

    The root is the one link that is no joint's child. Coordinates are the moving joints in depth-first order
    from the root, a link's children visited in the order of their joints' names (the order of urdfdom and
    Pinocchio). ``q0`` defaults to zero angles and lengths and identity quaternions, ``qdot0`` to rest.

    A joint with ``mimic`` set follows its leader, ``q_m = multiplier · q_l + offset``: with ``mimic="couple"``
    it has no coordinate of its own (the tree keeps it, and the Lagrangian is ``L(q, q̇) = L_full(G q + b, G q̇)``,
    ``Coupled``); with ``mimic="independent"`` it is a coordinate like any other. ``lock={joint: value}`` fixes
    those joints at those values (``_locked``).
    """
    try:
        return _assemble(links, joints, gravity=gravity, name=name, q0=q0, qdot0=qdot0, mimic=mimic, lock=lock)
    except ValueError as e:
        raise ValueError(bounded(str(e))) from None


def _assemble(links, joints, *, gravity, name, q0, qdot0, mimic, lock) -> Robot:
    # the stages: check the links and joints and index them by name, order them depth first into the Tree, the
    # inertial parameters and the joint damping (checked), the mimic coupling, the initial state, the Robot
    if mimic not in MIMIC:
        raise ValueError(f"mimic must be one of {MIMIC}, got {_short(mimic)}")
    check_gravity(gravity)
    joints = _locked(joints, lock)
    by_name, children, parent_of, joint_of, root = _graph(links, joints)
    tree = _depth_first(by_name, children, root)
    dtype = jnp.result_type(float)
    inertials = _inertials(tree, by_name)
    damping = _damping(tree, parent_of)
    coupling = _coupling(tree, joint_of) if mimic == "couple" else None
    out_coords = tree.coords if coupling is None else coupling.coords
    if coupling is not None:
        # the damping forces −d ⊙ q̇_full in reduced coordinates, Gᵀ D G: diagonal, as each mimic follows one leader
        damping = list(np.asarray(coupling.G).T ** 2 @ np.asarray(damping, float))
    q0, qdot0 = _initial_state(q0, qdot0, out_coords, joint_of, dtype)
    constraints = TreeConstraints(tree, coupling=coupling) if tree.quaternions() else None
    links_drawn = tuple((tree.parents[i], i) for i in range(1, len(tree.links)))
    model = Model(tree, inertials, jnp.stack([jnp.asarray(x, dtype=dtype) for x in gravity]))
    return Robot(
        model if coupling is None else Coupled(model, coupling),
        constraints=constraints,
        forces=JointForces(jnp.asarray(np.asarray(damping, dtype=float), dtype=dtype) if _is_concrete(damping)
                           else jnp.stack([jnp.asarray(d, dtype=dtype) for d in damping])),  # fmt: skip
        q0=q0,
        qdot0=qdot0,
        positions=LinkOrigins(tree, coupling),
        coords=out_coords,
        links=links_drawn,
        name=name,
        joint_limits=_limits(tree, joint_of, out_coords),
    )


def _graph(links, joints):
    """The links and joints checked and indexed: ``(by_name, children, parent_of, joint_of, root)``, the links by
    name, each link's child joints, each child link's joint, the joints by name, and the one root link."""
    by_name = {}
    for link in links:
        if link.name in by_name:
            raise ValueError(f"two links are named {_short(link.name)}")
        _check_link(link)
        by_name[link.name] = link
    children: dict[str, list[Joint]] = {n: [] for n in by_name}
    parent_of: dict[str, Joint] = {}
    joint_of: dict[str, Joint] = {}
    for j in joints:
        if j.name in joint_of:
            raise ValueError(f"two joints are named {_short(j.name)}")
        joint_of[j.name] = j
        if j.kind not in KINDS:
            raise ValueError(f"joint {_short(j.name)}: unknown kind {_short(j.kind)}; use one of {KINDS}")
        for end in (j.parent, j.child):
            if end not in by_name:
                raise ValueError(f"joint {_short(j.name)} names the link {_short(end)}, which is not defined")
        if j.child in parent_of:
            raise ValueError(f"link {j.child!r} is the child of two joints ({parent_of[j.child].name!r}, {j.name!r})")
        _check_joint(j)
        parent_of[j.child] = j
        children[j.parent].append(j)
    roots = [n for n in by_name if n not in parent_of]
    if len(roots) != 1:
        raise ValueError(f"the links must form one tree with one root; roots found: {_short(roots)}")
    return by_name, children, parent_of, joint_of, roots[0]


def _depth_first(by_name: Mapping[str, Link], children: Mapping[str, list[Joint]], root: str) -> Tree:
    """The ``Tree``: the links depth first from ``root``, a link's children in the order of their joints' names,
    with each joint's origin, axis and first coordinate; ``bodies`` the links that move (behind a moving joint)."""
    order, parents, kinds, jnames, starts, origins, axes, coords = [], [], [], [], [], [], [], []
    moving: list[bool] = []
    n = 0
    # depth first without recursion (a chain of thousands of links): a stack of (link, parent index, joint),
    # children pushed in reverse so that they are visited in the order of their joints' names
    stack: list[tuple[str, int, Joint | None]] = [(root, -1, None)]
    while stack:
        link_name, parent, joint = stack.pop()
        i = len(order)
        order.append(link_name)
        parents.append(parent)
        if joint is None:
            kinds.append("root"), jnames.append(""), starts.append(0), moving.append(False)
            origins.append(((tuple(map(tuple, np.eye(3)))), (0.0, 0.0, 0.0)))
            axes.append((0.0, 0.0, 0.0))
        else:
            axis = _unit_axis(joint) if joint.kind in ("revolute", "continuous", "prismatic") else joint.axis
            kinds.append(joint.kind), jnames.append(joint.name), starts.append(n)
            moving.append(joint.kind != "fixed" or moving[parent])
            origins.append((tuple(map(tuple, rpy_matrix(joint.rpy))), tuple(map(float, joint.xyz))))
            axes.append(tuple(map(float, axis)))
            if joint.kind == "free":
                coords.extend(f"{joint.name}.{c}" for c in ("x", "y", "z", "qx", "qy", "qz", "qw"))
            elif joint.kind != "fixed":
                coords.append(joint.name)
            n += _NQ[joint.kind]
        for j in sorted(children[link_name], key=lambda j: j.name, reverse=True):
            stack.append((j.child, i, j))
    if len(order) < len(by_name):
        lost = sorted(set(by_name) - set(order))
        raise ValueError(f"the links {_short(lost)} are not connected to the root {root!r} (their joints form "
                         "a cycle); the links must form one tree")  # fmt: skip
    if len(set(coords)) < len(coords):
        twice = sorted({c for c in coords if coords.count(c) > 1})
        raise ValueError(f"the coordinate names {_short(twice)} occur twice; rename the joints")
    bodies = tuple(i for i in range(len(order)) if moving[i])
    tree = Tree(
        links=tuple(order), parents=tuple(parents), kinds=tuple(kinds), joints=tuple(jnames), starts=tuple(starts),
        origins=tuple(origins), axes=tuple(axes), bodies=bodies, coords=tuple(coords), n=n,
    )  # fmt: skip
    if n == 0:
        raise ValueError("the robot has no moving joint (for a single free body, as a drone, pass "
                         "floating_base=True)")  # fmt: skip
    return tree


def _inertials(tree: Tree, by_name: Mapping[str, Link]) -> dict:
    """Each moving link's standard inertial parameters about its origin (``inertial_parameters``), by name;
    checked finite, and not all zero (``M`` would be zero), where concrete."""
    links = [by_name[tree.links[i]] for i in tree.bodies]
    inertials = {link.name: inertial_parameters(link.mass, link.com, link.inertia) for link in links}
    if _is_concrete(inertials):
        for link_name, th in inertials.items():
            if not np.all(np.isfinite(np.asarray(th))):
                raise ValueError(f"link {link_name!r}: its inertia about the link origin overflows (mass or com too "
                                 "large)")  # fmt: skip
        if not any(np.any(np.asarray(th) != 0) for th in inertials.values()):
            raise ValueError("the moving links have no mass and no inertia: the mass matrix would be zero")
    return inertials


def _damping(tree: Tree, parent_of: Mapping[str, Joint]) -> list:
    """The viscous damping ``d`` of each coordinate (of the tree's coordinates, a revolute, continuous or prismatic
    joint's own; 0 elsewhere): the forces ``Q = −d ⊙ q̇``."""
    damping = [0.0] * tree.n
    for i, link_name in enumerate(tree.links):
        j = parent_of.get(link_name)
        if j is not None and j.kind in ("revolute", "continuous", "prismatic"):
            d = j.damping
            if not isinstance(d, jax.core.Tracer) and not (np.isfinite(d) and d >= 0):
                raise ValueError(f"joint {j.name!r}: damping must be finite and non-negative, got {_short(d)}")
            damping[tree.starts[i]] = d
    return damping


def _initial_state(q0, qdot0, coords: tuple, joints: Mapping[str, Joint], dtype):
    """``(q0, q̇0)`` in ``coords``, checked: by default zero angles and lengths, identity quaternions, and rest."""
    nr = len(coords)
    if q0 is None:
        q0 = np.zeros(nr)
        for c in (c for c in coords if c.endswith(".qw") and c[:-3] in joints):
            q0[coords.index(c)] = 1.0
    q0 = jnp.asarray(q0, dtype=dtype)
    qdot0 = jnp.zeros(nr, dtype) if qdot0 is None else jnp.asarray(qdot0, dtype=dtype)
    if q0.shape != (nr,) or qdot0.shape != (nr,):
        raise ValueError(f"q0 and qdot0 must have shape ({nr},), got {q0.shape} and {qdot0.shape}")
    return q0, qdot0


def _limits(tree: Tree, joints: Mapping[str, Joint], coords: tuple) -> Limits:
    """The joints' limits in ``coords`` order, ``±inf`` (or ``inf``) where a joint gives none; a free joint's
    seven coordinates have none."""
    lower, upper, velocity, effort = (np.full(len(coords), v) for v in (-np.inf, np.inf, np.inf, np.inf))
    for k, c in enumerate(coords):
        j = joints.get(c)
        if j is None or j.kind == "free":
            continue
        if j.kind == "revolute" or j.kind == "prismatic":
            lower[k] = -np.inf if j.lower is None else j.lower
            upper[k] = np.inf if j.upper is None else j.upper
        velocity[k] = np.inf if j.velocity is None else j.velocity
        effort[k] = np.inf if j.effort is None else j.effort
    return Limits(*(tuple(map(float, a)) for a in (lower, upper, velocity, effort)))
