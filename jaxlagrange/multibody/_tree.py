"""The Euler–Lagrange terms of a kinematic tree as loops over array data, so the compiled program does not grow with
the number of links.

``Tree.lagrangian`` (``_model``) stays the definition of ``L = T − V``; this module evaluates ``M q̈ = f`` of it,
``M = ∂²L/∂q̇²`` and ``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇``, by the composite-rigid-body and recursive Newton–Euler
algorithms written over arrays stacked along a link axis (Featherstone's, with every spatial quantity in world
axes about the world origin, as MJX does):

- forward kinematics is a ``lax.scan`` along the tree's chains (a few groups of chains scanned side by side; one
  scan for a serial chain): ``R_i = R_p R_o Rot(a, q_k)``, ``p_i = p_p + R_p p_o (+ R_p R_o a q_k`` for a length``)``;
- each coordinate ``c`` of joint ``ℓ(c)`` has a motion subspace ``S_c`` (linear; angular), so the link velocities
  are ``V_i = Σ_{ℓ(c) ⪯ i} S_c q̇_c`` (``⪯``: ancestor or self), a product with the static ancestry mask ``A``
  (``A[i, c] = 1`` when ``ℓ(c) ⪯ i``);
- with ``q̈ = 0`` and gravity as the root's acceleration ``−g``, ``A_i = −g + Σ_{ℓ(c) ⪯ i} V_{ℓ(c)} × S_c q̇_c``
  (a body-fixed axis turns with its body: ``Ṡ_c = V × S_c``), the link forces ``F_i = I_i A_i + V_i ×* I_i V_i``,
  and ``f_c = −S_c · Σ_{i ⪰ ℓ(c)} F_i`` (the joint's share of its subtree's forces);
- ``M[c, d] = S_c · I^C_d S_d`` for ``ℓ(c) ⪯ ℓ(d)``, with ``I^C_d = Σ_{i ⪰ ℓ(d)} I_i`` the composite inertia of
  ``d``'s subtree (CRBA; world-axis inertias add without transforms).

``I_i`` is link ``i``'s 6×6 spatial inertia about the world origin, from its standard parameters
``θ = [m, m c, I]`` (``_model``): ``h = m p_i + R_i (m c)``, ``I_O = R_i I R_iᵀ − m [p_i]×² − [p_i]×[R_i m c]× −
[R_i m c]×[p_i]×``, ``I_i = [[m 1, −[h]×], [[h]×, I_O]]``.

A free joint (the root's child only: a floating base) is a 7-coordinate joint, ``(x, y, z)`` the base origin in the
origin frame and the quaternion ``(q_x, q_y, q_z, q_w)``: its seven columns map ``(ṙ, quaṫ)`` to the base's spatial
velocity, ``ω = R E(quat) quaṫ`` with ``E = (2/|quat|²) [q_w 1 − [v]×, −v]`` and the linear part ``R_o ṙ − ω × p``.
Its ``Ṡ q̇`` is not ``V × S q̇`` (the columns are not body-fixed), so it is added as its own bias acceleration. The
regularizing term ``½ k (quat·quaṫ)²`` of ``_model`` adds ``k quat quatᵀ`` to ``M`` and ``−k |quaṫ|² quat`` to ``f``.

Why the generalized forces are ``Sᵀ F``: ``V = S(q) q̇`` holds exactly for these coordinates, so Lagrange's
``d/dt ∂T/∂q̇ − ∂T/∂q`` equals the virtual power ``Sᵀ d(I V)/dt`` (Jourdain's principle), for any parameterization.
``tests/test_multibody_tree.py`` checks both terms against autodiff of ``Tree.lagrangian``.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import spd_solve
from ._spatial import matvec, sadd, smul, ssum, vadd, vcross, vdot, vscale

__all__ = ["Layout", "layout", "supported", "euler_lagrange_terms", "inverse_dynamics"]


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """The static arrays of a tree (NumPy, folded as constants), with its fixed joints merged away: the loops run
    over the root and the links of moving joints only (``N`` of them, root first, a parent before its child).

    Per link ``i``: the parent, the joint's constant origin ``(Ro, po)`` composed through any fixed joints from the
    parent, the unit axis, whether it turns or slides and its coordinate. Per coordinate ``c``: the link ``ℓ(c)``
    whose joint it moves. ``ancestry (N, n)``: ``A[i, c] = 1`` when ``ℓ(c)`` is link ``i`` or an ancestor;
    ``related (n, n)``: ``ℓ(c) ⪯ ℓ(d)``. Per moving body ``b`` of the tree (``tree.bodies`` order, fixed links
    included): the link ``i`` it is rigidly attached to and its constant placement ``(Rb, pb)`` in that link's
    frame; bodies fixed to the root (``link_of_body = -1``) never move and are left out. The free joint's link and
    first coordinate (``-1`` if none).
    """

    parents: np.ndarray  # (N,) int, -1 for the root
    Ro: np.ndarray  # (N, 3, 3)
    po: np.ndarray  # (N, 3)
    axis: np.ndarray  # (N, 3)
    turns: np.ndarray  # (N,) 1.0 for revolute/continuous
    slides: np.ndarray  # (N,) 1.0 for prismatic
    coord: np.ndarray  # (N,) the joint's coordinate (0 where it has none: masked by turns/slides)
    link_of: np.ndarray  # (n,) ℓ(c)
    one_dof: np.ndarray  # (n,) 1.0 for the coordinate of a revolute/continuous/prismatic joint
    prismatic: np.ndarray  # (n,) 1.0 for a length
    ancestry: np.ndarray  # (N, n)
    related: np.ndarray  # (n, n)
    link_of_body: np.ndarray  # (bodies,)
    Rb: np.ndarray  # (bodies, 3, 3)
    pb: np.ndarray  # (bodies, 3)
    free_link: int
    free_start: int
    n: int
    segments: tuple = ()  # ``_segments``: the chains of the tree, grouped


def supported(tree) -> bool:
    """Whether the loops cover the tree: every joint revolute, continuous, prismatic or fixed, and at most one free
    joint, between the root and its child (a floating base)."""
    for i, kind in enumerate(tree.kinds):
        if kind == "free" and tree.parents[i] != 0:
            return False
        if kind not in ("root", "revolute", "continuous", "prismatic", "fixed", "free"):
            return False
    return sum(kind == "free" for kind in tree.kinds) <= 1


@functools.lru_cache(maxsize=64)
def layout(tree) -> Layout:
    """The ``Layout`` of a ``Tree`` (cached: the tree is hashable and static). One pass in depth-first order: each
    tree link is attached to a loop link (itself if its joint moves, else its parent's) at a constant placement."""
    n = tree.n
    kinds = tree.kinds
    attach = np.zeros(len(tree.links), dtype=np.int32)  # the loop link each tree link is rigidly attached to
    place_R = [np.eye(3)] * len(tree.links)  # its placement in that loop link's frame
    place_p = [np.zeros(3)] * len(tree.links)
    loop = [0]  # tree index of each loop link
    parents, Ro, po, axis, turns, slides, coord = [-1], [np.eye(3)], [np.zeros(3)], [np.zeros(3)], [0.0], [0.0], [0]
    link_of = np.zeros(n, dtype=np.int32)
    one_dof, prismatic = np.zeros(n), np.zeros(n)
    free_link, free_start = -1, -1
    for i in range(1, len(tree.links)):
        par = tree.parents[i]
        R_o, p_o = (np.asarray(a, dtype=float) for a in tree.origins[i])
        # the joint's origin in the frame of the loop link its parent is attached to
        R_o, p_o = place_R[par] @ R_o, place_p[par] + place_R[par] @ p_o
        if kinds[i] == "fixed":
            attach[i], place_R[i], place_p[i] = attach[par], R_o, p_o
            continue
        j = len(loop)
        loop.append(i)
        attach[i], place_R[i], place_p[i] = j, np.eye(3), np.zeros(3)
        parents.append(attach[par])
        Ro.append(R_o), po.append(p_o), axis.append(np.asarray(tree.axes[i], dtype=float))
        turns.append(float(kinds[i] in ("revolute", "continuous"))), slides.append(float(kinds[i] == "prismatic"))
        coord.append(tree.starts[i] if kinds[i] != "free" else 0)
        if kinds[i] == "free":
            free_link, free_start = j, tree.starts[i]
            link_of[free_start : free_start + 7] = j
        else:
            link_of[tree.starts[i]] = j
            one_dof[tree.starts[i]] = 1.0
            prismatic[tree.starts[i]] = float(kinds[i] == "prismatic")
    N = len(loop)
    parents = np.asarray(parents, dtype=np.int32)
    anc_links = np.zeros((N, N), dtype=bool)  # anc_links[i, j]: j ⪯ i
    for i in range(N):
        if parents[i] >= 0:
            anc_links[i] = anc_links[parents[i]]
        anc_links[i, i] = True
    bodies = list(tree.bodies)
    link_of_body = np.asarray([attach[b] if attach[b] > 0 else -1 for b in bodies], dtype=np.int32)
    return Layout(
        parents=parents, Ro=np.stack(Ro), po=np.stack(po), axis=np.stack(axis), turns=np.asarray(turns),
        slides=np.asarray(slides), coord=np.asarray(coord, dtype=np.int32), link_of=link_of, one_dof=one_dof,
        prismatic=prismatic, ancestry=anc_links[:, link_of].astype(float),
        related=anc_links[link_of][:, link_of].T.astype(float), link_of_body=link_of_body,
        Rb=np.stack([place_R[b] for b in bodies]).reshape(-1, 3, 3),
        pb=np.stack([place_p[b] for b in bodies]).reshape(-1, 3),
        free_link=free_link, free_start=free_start, n=n, segments=_segments(parents),
    )  # fmt: skip


def _segments(parents: np.ndarray) -> tuple:
    """The loop links (root excluded) cut into chains, grouped: a link starts a chain when its parent is the root or
    has more than one child, else it continues its parent's; a chain's group is one more than its start's parent's
    chain's (0 from the root). Per group ``(tops, slots)``: the ``(K,)`` parents of its ``K`` chains' first links and
    the ``(L, K)`` links of the chains step by step (``-1`` past a chain's end, ``L`` the longest). A serial chain is
    one group of one chain, a humanoid a few groups (the Talos: 5, of 1 to 8 chains): the kinematics scan over the
    steps of a group carries one frame per chain, not one per link."""
    N = len(parents)
    children = np.bincount(parents[1:], minlength=N)
    chain, group, members = np.full(N, -1), [], []  # chain of each link; group and links of each chain
    for i in range(1, N):
        par = parents[i]
        if par == 0 or children[par] > 1:
            chain[i] = len(members)
            group.append(0 if par == 0 else group[chain[par]] + 1)
            members.append([i])
        else:
            chain[i] = chain[par]
            members[chain[i]].append(i)
    out = []
    for g in range(max(group, default=-1) + 1):
        chains = [c for c in range(len(members)) if group[c] == g]
        L = max(len(members[c]) for c in chains)
        slots = np.full((L, len(chains)), -1, dtype=np.int32)
        for k, c in enumerate(chains):
            slots[: len(members[c]), k] = members[c]
        out.append((np.asarray([parents[members[c][0]] for c in chains], dtype=np.int32), slots))
    return tuple(out)


# Every per-link quantity is carried by components: a 3-vector as a tuple of three arrays over the links (or the
# coordinates), a 3×3 as rows of such arrays, so that the program is a short list of elementwise operations on
# ``(N,)`` arrays (``(B, N)`` under ``vmap``), which XLA:CPU fuses into loops over the batch. Why not ``(N, 3, 3)``
# arrays: XLA:CPU runs a dot of 3×3 blocks batched over states as many tiny library calls (measured on the UR5,
# batch 4096: 4-5× the time of the whole evaluation by components), and slicing the components out of a stacked
# axis again and again made the program several times longer. The helpers are ``_spatial``'s, which work on any
# entries; the constant geometry enters as NumPy arrays over the links.


def _mmul(A, B):
    """``A B`` for 3×3s given as rows of entries."""
    return tuple(tuple(ssum(smul(A[i][k], B[k][j]) for k in range(3)) for j in range(3)) for i in range(3))


def _rows(A) -> tuple:
    """A ``(..., 3, 3)`` array's rows of entries ``A[..., i, j]``."""
    return tuple(tuple(A[..., i, j] for j in range(3)) for i in range(3))


def _entries(a) -> tuple:
    """A ``(..., 3)`` array's entries."""
    return tuple(a[..., i] for i in range(3))


def _pick(x, index: np.ndarray):
    """``x[index]`` for a constant index: a slice when it is a range (the usual case: one coordinate per link)."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return x[int(index[0]) : int(index[0]) + len(index)]
    return x[index]


def _rodrigues(axis: tuple, c, s) -> tuple:
    """``Rot(a, θ) = c 1 + s [a]× + (1 − c) a aᵀ`` as rows of entries over the links (``axis``: NumPy entries)."""
    K = ((0.0, -axis[2], axis[1]), (axis[2], 0.0, -axis[0]), (-axis[1], axis[0], 0.0))
    return tuple(tuple(sadd(sadd(smul(float(i == j), c), smul(K[i][j], s)), axis[i] * axis[j] * (1.0 - c))
                       for j in range(3)) for i in range(3))  # fmt: skip


def _skew(v):
    """``[v]×`` of ``(..., 3)``, ``(..., 3, 3)`` (the free joint's small blocks)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2)


def _quaternion(quat):
    """``R(quat/|quat|)`` and ``E`` with ``ω_body = E quaṫ`` (module docstring), quat stored ``(x, y, z, w)``."""
    v, w = quat[:3], quat[3]
    inv = 1.0 / jnp.dot(quat, quat)
    R = inv * ((w * w - v @ v) * jnp.eye(3, dtype=quat.dtype) + 2.0 * jnp.outer(v, v) + 2.0 * w * _skew(v))
    E = 2.0 * inv * jnp.concatenate([w * jnp.eye(3, dtype=quat.dtype) - _skew(v), -v[:, None]], axis=1)
    return R, E


def _joint_transforms(lay: Layout, q):
    """Each loop link's joint transform from its parent's frame, ``R_o Rot(a, q)`` and ``p_o + R_o a q`` (the free
    joint's ``R_o R(quat)``, ``p_o + R_o r``), as ``(N, 12)`` rows: ``R`` row by row, then ``p``."""
    dtype = q.dtype
    N = len(lay.parents)
    qk = q[lay.coord]
    angle = lay.turns * qk
    axis = tuple(lay.axis[:, i] for i in range(3))
    Ro = _rows(lay.Ro)
    Rj = _mmul(Ro, _rodrigues(axis, jnp.cos(angle), jnp.sin(angle)))
    pj = vadd(_entries(lay.po), matvec(Ro, vscale(lay.slides * qk, axis)))
    rows = [*(x for row in Rj for x in row), *pj]
    if lay.free_link >= 0:
        k, b = lay.free_start, lay.free_link
        Rq, _ = _quaternion(q[k + 3 : k + 7])
        Rb = jnp.asarray(lay.Ro[b], dtype) @ Rq
        pb = jnp.asarray(lay.po[b], dtype) + jnp.asarray(lay.Ro[b], dtype) @ q[k : k + 3]  # p_b = p_o + R_o r
        rows = [x.at[b].set(v) for x, v in zip(rows, [*Rb.reshape(9), *pb])]
    joint = jnp.stack([jnp.broadcast_to(jnp.asarray(x, dtype), (N,)) for x in rows], axis=1)  # (N, 12)
    return joint


def _kinematics(lay: Layout, q):
    """Every loop link's ``(R_i, p_i)`` in the world, as rows of entries and entries over the links: the joints'
    own transforms (``_joint_transforms``) for all links at once, then composed with their parents' frames,
    ``R_i = R_p R_j``, ``p_i = p_p + R_p p_j``, by chains: per group of chains (``_segments``) one scan over their
    steps whose carry is the ``(K, 12)`` frames of its ``K`` chains' current links; a chain's first frame is its
    parent's (an earlier group's), and every link's frame is read from the scans' outputs at the end.

    Why chains: one scan over the links whose carry held every link's frame (``(B, N, 12)`` under ``vmap``, read and
    written by row) ran 1.1–1.6× slower and compiled 1.2–2.6× longer (batch 4096, one device, side by side at load
    6.3: UR5 4.6 against 2.7 µs per state, compile 11.0 against 6.1 s; Solo 12 10.3 against 7.4 µs, 14.4 against
    5.5 s; Talos 60 against 54 µs; chain of 64 84 against 71 µs, 10.5 against 6.2 s). A tuple of twelve ``(K,)``
    carries instead of one ``(K, 12)`` ran 1.4–3× slower again (Talos 129, chain of 64 239 µs); laying the outputs
    out chain by chain and reading the links back by slices instead of one gather gained nothing measurable. In the
    whole CRBA + solve (load 8–10, so ± 30 %) the UR5 gains (7.5–10.2 against 10.7–15.2 µs), the Talos and the chain
    are even, and the Solo 12 is unresolved (35–101 against 54–67 µs in five runs, the new figure bimodal) while
    compiling 10–35 % faster."""
    dtype = q.dtype
    joint = _joint_transforms(lay, q)
    eye = jnp.asarray([1.0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0], dtype)
    J = jnp.concatenate([joint, eye[None]])  # a padded step (slot −1) composes with the identity
    N = len(lay.parents)
    outs, where, size = [eye[None]], np.zeros(N, dtype=np.int32), 1  # where[i]: link i's row in the outputs

    def step(C, own):
        Rp, pp = _frame(C)
        Rl, pl = _frame(own)
        R = _mmul(Rp, Rl)
        p = vadd(pp, matvec(Rp, pl))
        C = jnp.stack([*(x for row in R for x in row), *p], -1)
        return C, C

    for tops, slots in lay.segments:
        F = jnp.concatenate(outs) if len(outs) > 1 else outs[0]
        C0 = F[where[tops]]
        _, ys = jax.lax.scan(step, C0, J[slots], unroll=_UNROLL)
        L, K = slots.shape
        outs.append(ys.reshape(L * K, 12))
        live = slots >= 0
        where[slots[live]] = size + np.flatnonzero(live.reshape(-1))
        size += L * K
    C = jnp.concatenate(outs)[where]
    return tuple(tuple(C[:, 3 * r + c] for c in range(3)) for r in range(3)), tuple(C[:, 9 + c] for c in range(3))


# The kinematics scan takes this many links per trip: the loop's per-trip cost is paid once per group, and the
# program stays bounded (it does not grow past this many copies of the body).
_UNROLL = 8


def _frame(row) -> tuple:
    """A frame ``(R, p)`` as rows of entries and entries, from its 12 stacked entries (``R`` row by row, then ``p``)."""
    R = tuple(tuple(row[..., 3 * r + c] for c in range(3)) for r in range(3))
    return R, tuple(row[..., 9 + c] for c in range(3))


# Rows of a scan's carry are read and written by ``dynamic_slice`` and ``dynamic_update_slice`` on the leading (link)
# axis: ``x[i]`` and ``x.at[i].set`` with a traced ``i`` become a gather and a scatter, which XLA:CPU runs as a
# serial loop (the UR5's kinematics took 5× the whole unrolled evaluation that way).


def _row(C, i):
    return jax.lax.dynamic_index_in_dim(C, i, axis=0, keepdims=False)


def _set_row(C, i, value):
    return jax.lax.dynamic_update_index_in_dim(C, value, i, axis=0)


def _add_row(C, i, value):
    return _set_row(C, i, _row(C, i) + value)


def _subspaces(lay: Layout, R, p, q):
    """``S``: each coordinate's motion subspace (linear; angular, six entries over the coordinates) in world axes
    about the world origin; and for a free joint its ``E`` (for the bias acceleration)."""
    dtype = q.dtype
    link = lay.link_of
    Rl = tuple(tuple(_pick(x, link) for x in row) for row in R)
    s = matvec(Rl, tuple(lay.axis[link, i] for i in range(3)))  # R_ℓ a_ℓ (for a length R_ℓ = R_p R_o)
    turn, slide = lay.one_dof * (1.0 - lay.prismatic), lay.prismatic
    lin = vadd(vscale(turn, vcross(tuple(_pick(x, link) for x in p), s)), vscale(slide, s))
    S = [*lin, *vscale(turn, s)]
    S = [jnp.broadcast_to(jnp.asarray(x, dtype), (lay.n,)) for x in S]
    E = None
    if lay.free_link >= 0:
        b, k = lay.free_link, lay.free_start
        _, E = _quaternion(q[k + 3 : k + 7])
        Rb = jnp.stack([jnp.stack([x[b] for x in row]) for row in R])
        pb = jnp.stack([x[b] for x in p])
        W = Rb @ E  # (3, 4): ω = W quaṫ
        block = jnp.concatenate([jnp.concatenate([jnp.asarray(lay.Ro[b], dtype), _skew(pb) @ W], axis=1),
                                 jnp.concatenate([jnp.zeros((3, 3), dtype), W], axis=1)])  # fmt: skip
        S = [x.at[k : k + 7].set(block[r]) for r, x in enumerate(S)]
    return tuple(S), E


def _sym_rows(I6) -> tuple:
    """Rows of a symmetric 3×3 from its entries ``(I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)``."""
    xx, xy, yy, xz, yz, zz = I6
    return ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


def _shifted(m, h, I, R, p):
    """A rigid body's ``(m, h', I')`` moved by ``(R, p)`` (entries): ``h' = m p + R h`` and
    ``I' = R I Rᵀ + m (|p|² 1 − p pᵀ) + 2 (p·Rh) 1 − (Rh) pᵀ − p (Rh)ᵀ`` (parallel axes, ``I`` about the origin of
    the frame it is given in; ``[a]×[b]× = b aᵀ − (a·b) 1``)."""
    hR = matvec(R, h)
    RIRt = _mmul(_mmul(R, I), tuple(zip(*R)))
    pp, ph = vdot(p, p), vdot(p, hR)
    I_new = tuple(tuple(RIRt[i][j] + m * (smul(float(i == j), pp) - p[i] * p[j]) + smul(float(i == j), 2.0 * ph)
                        - hR[i] * p[j] - p[i] * hR[j] for j in range(3)) for i in range(3))  # fmt: skip
    return m, vadd(vscale(m, p), hR), I_new


def _link_parameters(lay: Layout, theta, dtype):
    """Each loop link's ``(m, h, I)`` in its own frame (entries over the links): the standard parameters of the
    bodies rigidly attached to it, moved there and added. ``theta`` is not batched over states, so this costs
    nothing per state."""
    N = len(lay.parents)
    th = jnp.stack([jnp.asarray(x, dtype) for x in theta])
    I = _sym_rows(tuple(th[:, j] for j in (4, 5, 6, 7, 8, 9)))
    m, h, I = _shifted(th[:, 0], tuple(th[:, j] for j in (1, 2, 3)), I, _rows(lay.Rb), _entries(lay.pb))
    onto = np.zeros((N, len(lay.link_of_body)))
    moving = lay.link_of_body >= 0
    onto[lay.link_of_body[moving], np.flatnonzero(moving)] = 1.0
    flat = jnp.stack([m, *h, *(I[i][j] for i, j in _UPPER)]) @ jnp.asarray(onto.T, dtype)
    return flat[0], tuple(flat[1:4]), _sym_rows(flat[4:])


_UPPER = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))


def _world_parameters(lay: Layout, theta, R, p):
    """Each loop link's ``(m, h, I_O)`` in world axes about the world origin (module docstring)."""
    m, h, I = _link_parameters(lay, theta, p[0].dtype)
    return _shifted(m, h, I, R, p)


def _apply_inertia(m, h, I, V):
    """``I V`` for a spatial inertia ``(m, h, I_O)`` and a motion ``V = (v; ω)`` (six entries):
    ``(m v − h × ω, h × v + I_O ω)``."""
    v, w = V[:3], V[3:]
    return (*vadd(vscale(m, v), vcross(w, h)), *vadd(vcross(h, v), matvec(I, w)))


def _cross_motion(V, X):
    """``V × X`` for motion vectors (linear; angular): ``(ω × x_v + v × x_ω, ω × x_ω)``."""
    v, w = V[:3], V[3:]
    return (*vadd(vcross(w, X[:3]), vcross(v, X[3:])), *vcross(w, X[3:]))


def _cross_force(V, F):
    """``V ×* F`` for a force (linear; moment): ``(ω × f, ω × n + v × f)``."""
    v, w = V[:3], V[3:]
    return (*vcross(w, F[:3]), *vadd(vcross(w, F[3:]), vcross(v, F[:3])))


def _times(A: np.ndarray, X: tuple) -> tuple:
    """``A x`` for each entry array ``x`` of ``X``, with ``A`` a constant matrix: one product of stacked rows."""
    out = jnp.stack(X) @ jnp.asarray(A.T, X[0].dtype)
    return tuple(out[r] for r in range(len(X)))


def _free_bias(lay: Layout, R, p, E, q, qdot):
    """The free joint's ``Ṡ q̇`` (its base's spatial acceleration at ``q̈ = 0``): ``ω̇ = −(2/|quat|²)(quat·quaṫ) ω``
    (the only change of ``E quaṫ`` at fixed rates, by the ``1/|quat|²``), and the linear part
    ``−ω̇ × p − ω × ṗ`` with ``ṗ = R_o ṙ``."""
    b, k = lay.free_link, lay.free_start
    quat, rate = q[k + 3 : k + 7], qdot[k + 3 : k + 7]
    Rb = jnp.stack([jnp.stack([x[b] for x in row]) for row in R])
    pb = jnp.stack([x[b] for x in p])
    w = Rb @ (E @ rate)
    wdot = -2.0 * jnp.dot(quat, rate) / jnp.dot(quat, quat) * w
    pdot = jnp.asarray(lay.Ro[b], q.dtype) @ qdot[k : k + 3]
    return jnp.concatenate([-jnp.cross(wdot, pb) - jnp.cross(w, pdot), wdot])


def _regularizer(lay: Layout, theta, tree):
    """``k`` of the free joint's term ``½ k (quat·quaṫ)²``, ``k = (4/3) tr I`` of the free joint's own link
    (``_model``): the first body in ``tree.bodies`` attached to the free link is that link itself."""
    th = theta[int(np.flatnonzero(lay.link_of_body == lay.free_link)[0])]
    return (4.0 / 3.0) * (th[4] + th[6] + th[9])


def _velocities(lay: Layout, S, qdot):
    """``U_c = S_c q̇_c`` and the link velocities ``V_i = Σ_{ℓ(c) ⪯ i} U_c``."""
    U = tuple(x * qdot for x in S)
    return U, _times(lay.ancestry, U)


def _forces(lay: Layout, gravity, q, qdot, qddot, R, p, S, E, world):
    """``τ = S_c · Σ_{i ⪰ ℓ(c)} F_i``: RNEA's joint forces at ``(q, q̇, q̈)`` with gravity (``qddot=None``: zero)."""
    U, V = _velocities(lay, S, qdot)
    Vl = tuple(_pick(x, lay.link_of) for x in V)
    bias = tuple(x * lay.one_dof for x in _cross_motion(Vl, U))
    if qddot is not None:
        bias = tuple(x + s * qddot for x, s in zip(bias, S))
    acc = list(_times(lay.ancestry, bias))
    g = jnp.asarray(gravity, q.dtype)
    acc[:3] = [a - g[i] for i, a in enumerate(acc[:3])]
    if lay.free_link >= 0:
        below = lay.ancestry[:, lay.free_start]
        cJ = _free_bias(lay, R, p, E, q, qdot)
        acc = [a + below * cJ[r] for r, a in enumerate(acc)]
    m, h, I = world
    F = tuple(x + y for x, y in zip(_apply_inertia(m, h, I, acc), _cross_force(V, _apply_inertia(m, h, I, V))))
    sub = _times(lay.ancestry.T, F)
    return sum(s * x for s, x in zip(S, sub))


def _prepare(lay: Layout, theta, q):
    R, p = _kinematics(lay, q)
    S, E = _subspaces(lay, R, p, q)
    return R, p, S, E, _world_parameters(lay, theta, R, p)


def _mass(lay: Layout, theta, tree, q, S, world):
    m, h, I = world
    # the composite inertia of each coordinate's subtree (world-axis inertias add), applied to its own S
    C = _times(lay.ancestry.T, (m, *h, *(I[i][j] for i, j in _UPPER)))
    Fm = _apply_inertia(C[0], C[1:4], _sym_rows(C[4:]), S)
    G = sum(s[:, None] * f[None, :] for s, f in zip(S, Fm))  # G[c, d] = S_c · I^C_d S_d
    rel = lay.related.astype(bool)
    M = jnp.where(rel, G, jnp.where(rel.T, G.T, 0.0))
    if lay.free_link >= 0:
        k = lay.free_start + 3
        quat = q[k : k + 4]
        M = M.at[k : k + 4, k : k + 4].add(_regularizer(lay, theta, tree) * jnp.outer(quat, quat))
    return M


def euler_lagrange_terms(tree, theta, gravity, q, qdot):
    """``(M, f)`` with ``M q̈ = f`` the tree's Euler–Lagrange equations without forces (module docstring);
    ``theta`` the moving links' standard parameters in ``tree.bodies`` order."""
    lay = layout(tree)
    q, qdot = jnp.asarray(q), jnp.asarray(qdot)
    R, p, S, E, world = _prepare(lay, theta, q)
    f = -_forces(lay, gravity, q, qdot, None, R, p, S, E, world)
    if lay.free_link >= 0:
        k = lay.free_start + 3
        rate = qdot[k : k + 4]
        f = f.at[k : k + 4].add(-_regularizer(lay, theta, tree) * jnp.dot(rate, rate) * q[k : k + 4])
    return _mass(lay, theta, tree, q, S, world), f


def inverse_dynamics(tree, theta, gravity, q, qdot, qddot):
    """``τ = M q̈ − f`` by one Newton–Euler pass (no mass matrix formed), the regularizing term included."""
    lay = layout(tree)
    q, qdot, qddot = jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(qddot)
    R, p, S, E, world = _prepare(lay, theta, q)
    tau = _forces(lay, gravity, q, qdot, qddot, R, p, S, E, world)
    if lay.free_link >= 0:
        k = lay.free_start + 3
        quat, rate, acc = q[k : k + 4], qdot[k : k + 4], qddot[k : k + 4]
        tau = tau.at[k : k + 4].add(_regularizer(lay, theta, tree) * (jnp.dot(quat, acc) + jnp.dot(rate, rate)) * quat)
    return tau


def _spatial_inertia(m, h, I):
    """The 6×6 ``[[m 1, −[h]×], [[h]×, I_O]]`` of ``(m, h, I_O)`` (motion ``(v; ω)``, force ``(f; n)``)."""
    eye = jnp.eye(3, dtype=h.dtype)
    H = _skew(h)
    top = jnp.concatenate([m[..., None, None] * eye, -H], axis=-1)
    return jnp.concatenate([top, jnp.concatenate([H, I], axis=-1)], axis=-2)


def forward_dynamics_supported(tree) -> bool:
    """Whether ``forward_dynamics`` covers the tree: every tree the loops cover, a free base included."""
    return supported(tree)


def forward_dynamics(tree, theta, gravity, q, qdot, tau):
    """``q̈ = M⁻¹ (f + τ)`` by the articulated-body algorithm (Featherstone), O(N) per state with no ``M`` formed:
    in world axes the articulated inertias of a subtree add without transforms, so one reverse scan over the links
    gives each joint's ``U = I^A S``, ``D = S·U``, ``u = τ − S·p^A`` and hands its parent ``I^a = I^A − U Uᵀ/D``,
    ``p^a = p^A + I^a c + U u/D`` (``c = V × S q̇``, the joint's bias acceleration), and one forward scan gives
    ``q̈ = (u − U·a_p')/D`` with ``a_p' = a_p + c``, ``a = a_p' + S q̈``, from the root's ``a_0 = (−g; 0)``.

    A free base (its parent the fixed root) is the one joint of seven columns ``S_b (6×7)``: the scans skip it,
    and between them its own ``7×7`` system is solved, ``(S_bᵀ I^A_b S_b + k quat quatᵀ) q̈_b = τ_b − k |quaṫ|² quat
    − S_bᵀ (p^A_b + I^A_b (a_0 + c_b))`` (``c_b`` its ``Ṡ q̇``, the regularizing term's share as in
    ``euler_lagrange_terms``), which gives ``a_b = a_0 + c_b + S_b q̈_b`` to the forward scan."""
    lay = layout(tree)
    q, qdot, tau = jnp.asarray(q), jnp.asarray(qdot), jnp.asarray(tau)
    dtype = q.dtype
    R, p = _kinematics(lay, q)
    S, E = _subspaces(lay, R, p, q)
    m, h, I = _world_parameters(lay, theta, R, p)
    U, V = _velocities(lay, S, qdot)
    N, b = len(lay.parents), lay.free_link
    k = lay.coord  # the coordinate of each loop link (the root's and the free link's are masked)
    S_l = tuple(x[k] for x in S)
    c = jnp.stack(_cross_motion(V, tuple(x * qdot[k] for x in S_l)), -1)  # c_i = V_i × S_i q̇_i, (N, 6)
    IA = _spatial_inertia(m, jnp.stack(h, -1), jnp.stack([jnp.stack(row, -1) for row in I], -2))
    pA = jnp.stack(_cross_force(V, _apply_inertia(m, h, I, V)), -1)
    S_l, tau_l = jnp.stack(S_l, -1), tau[k]

    def back(carry, x):
        IA, pA = carry
        i, parent, s, c_i, tau_i = x
        IAi, pAi = _row(IA, i), _row(pA, i)
        Ui = IAi @ s
        Di = s @ Ui
        ui = tau_i - s @ pAi
        Ia = IAi - jnp.outer(Ui, Ui) / Di
        pa = pAi + Ia @ c_i + Ui * (ui / Di)
        return (_add_row(IA, parent, Ia), _add_row(pA, parent, pa)), (Ui, Di, ui)

    fwd = np.asarray([i for i in range(1, N) if i != b], dtype=np.int32)  # the one-coordinate joints
    idx = fwd[::-1]
    xs = (idx, lay.parents[idx], S_l[idx], c[idx], tau_l[idx])
    (IA, pA), (Us, Ds, us) = jax.lax.scan(back, (IA, pA), xs)
    Us, Ds, us = Us[::-1], Ds[::-1], us[::-1]

    a0 = jnp.zeros((N, 6), dtype).at[0, :3].set(-jnp.asarray(gravity, dtype))
    if b >= 0:
        f0 = lay.free_start
        Sb = jnp.stack([x[f0 : f0 + 7] for x in S])  # (6, 7)
        ab = a0[0] + _free_bias(lay, R, p, E, q, qdot)  # a_0 + c_b
        Ub = IA[b] @ Sb
        quat, rate = q[f0 + 3 : f0 + 7], qdot[f0 + 3 : f0 + 7]
        reg = _regularizer(lay, theta, tree)
        Db = (Sb.T @ Ub).at[3:, 3:].add(reg * jnp.outer(quat, quat))
        ub = (tau[f0 : f0 + 7] - Sb.T @ pA[b]).at[3:].add(-reg * jnp.dot(rate, rate) * quat)
        qdd_b = spd_solve(Db, ub - Ub.T @ ab)
        a0 = a0.at[b].set(ab + Sb @ qdd_b)

    def forth(acc, x):
        i, parent, s, c_i, Ui, Di, ui = x
        a = _row(acc, parent) + c_i
        qdd = (ui - Ui @ a) / Di
        return _set_row(acc, i, a + s * qdd), qdd

    _, qdd = jax.lax.scan(forth, a0, (fwd, lay.parents[fwd], S_l[fwd], c[fwd], Us, Ds, us))
    out = jnp.zeros_like(q).at[k[fwd]].set(qdd)
    return out if b < 0 else out.at[lay.free_start : lay.free_start + 7].set(qdd_b)


def regressor(tree, gravity, q, qdot, qddot):
    """``Y (n, 10·bodies)`` with ``τ = M q̈ − f = Y θ`` (``θ`` the bodies' standard parameters stacked in
    ``tree.bodies`` order, ``inertial_vector``'s): ``τ`` is linear in ``θ`` (the forces ``F = I A + V ×* I V`` are
    linear in the inertias, and so is the free joint's term), so ``Y`` is its derivative in ``θ``; forward mode
    carries tangents only from the inertias on, never through the kinematics, which do not depend on ``θ``."""
    dtype = jnp.result_type(q)
    zero = jnp.zeros((len(tree.bodies), 10), dtype)
    Y = jax.jacfwd(lambda th: inverse_dynamics(tree, tuple(th), gravity, q, qdot, qddot))(zero)
    return Y.reshape(tree.n, -1)
