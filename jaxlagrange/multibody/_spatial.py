"""Rotations and rigid transforms for the kinematic tree.

Constant geometry (joint origins and axes) is kept in NumPy, so that a chain of constant transforms is multiplied
out once at trace time and only the joint motions enter the traced program. ``rpy`` follows URDF: fixed-axis roll
about x, then pitch about y, then yaw about z, ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def rpy_matrix(rpy) -> np.ndarray:
    """``R = Rz(y) Ry(p) Rx(r)`` (URDF's fixed-axis roll–pitch–yaw), ``(3, 3)`` NumPy."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF's ``(roll, pitch, yaw)`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, exact to rounding at every pitch.

    Why not the textbook ``atan2`` triple: near pitch ±π/2 it loses roll and yaw to cancellation. Here yaw is taken
    first (any value works at gimbal lock), then ``Rz(yaw)ᵀ R = Ry(pitch) Rx(roll)`` gives pitch and roll from
    entries that stay of order one."""
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))  # atan2(0, 0) = 0 at exact gimbal lock
    cy, sy = np.cos(yaw), np.sin(yaw)
    roll = float(np.arctan2(sy * R[0, 2] - cy * R[1, 2], cy * R[1, 1] - sy * R[0, 1]))
    pitch = float(np.arctan2(-R[2, 0], cy * R[0, 0] + sy * R[1, 0]))
    return roll, pitch, yaw


def axis_rotation(axis: np.ndarray, angle):
    """Rodrigues' ``R = cos θ 1 + sin θ [a]× + (1 − cos θ) a aᵀ`` about the unit constant ``axis``.

    For an axis along ±x, ±y or ±z the matrix is written entry by entry, so its constant zeros and ones stay out
    of the traced arithmetic (most URDF joints are of that kind).
    """
    c, s = jnp.cos(angle), jnp.sin(angle)
    k = np.flatnonzero(np.abs(axis) > 0)
    if len(k) == 1 and abs(abs(axis[k[0]]) - 1.0) < 1e-15:
        k = int(k[0])
        s = s * np.sign(axis[k])
        one, zero = jnp.ones_like(c), jnp.zeros_like(c)
        i, j = (k + 1) % 3, (k + 2) % 3
        rows = [[zero] * 3 for _ in range(3)]
        rows[k][k] = one
        rows[i][i], rows[i][j], rows[j][i], rows[j][j] = c, -s, s, c
        return jnp.stack([jnp.stack(r) for r in rows])
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return c * np.eye(3) + s * K + (1.0 - c) * np.outer(axis, axis)


def quaternion_matrix(quat):
    """The rotation of the quaternion ``(x, y, z, w)`` (Pinocchio's and Eigen's storage order), normalized:
    ``R = ((w² − |v|²) 1 + 2 v vᵀ + 2 w [v]×) / |quat|²``."""
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    inv = 1.0 / (x * x + y * y + z * z + w * w)
    return inv * jnp.stack(
        [
            jnp.stack([w * w + x * x - y * y - z * z, 2 * (x * y - z * w), 2 * (x * z + y * w)]),
            jnp.stack([2 * (x * y + z * w), w * w - x * x + y * y - z * z, 2 * (y * z - x * w)]),
            jnp.stack([2 * (x * z - y * w), 2 * (y * z + x * w), w * w - x * x - y * y + z * z]),
        ]
    )


def matmul(A, B):
    """``A @ B`` in NumPy when both are constant (folded at trace time), else in jnp."""
    if isinstance(A, np.ndarray) and isinstance(B, np.ndarray):
        return A @ B
    # a constant takes the traced operand's dtype, so float32 states stay float32
    if isinstance(A, np.ndarray):
        A = A.astype(B.dtype)
    if isinstance(B, np.ndarray):
        B = B.astype(A.dtype)
    return jnp.matmul(A, B)


# --- 3-vectors as tuples of scalar entries ------------------------------------------------------------------------
# The Lagrangian is evaluated on scalar entries, Python floats for the constant geometry and traced scalars for the
# rest, so that the exact zeros and ones of the geometry drop out at trace time. The program L hands to autodiff is
# then a short straight line of scalar operations (about a third of the 3×3-array version's for the UR5), which is
# what compile time and the batched evaluation (elementwise over the batch) both scale with.


def _zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _one(x) -> bool:
    return isinstance(x, float) and x == 1.0


def sadd(x, y):
    if _zero(x):
        return y
    if _zero(y):
        return x
    return x + y


def ssub(x, y):
    if _zero(y):
        return x
    if _zero(x):
        return -y
    return x - y


def smul(x, y):
    if _zero(x) or _zero(y):
        return 0.0
    if _one(x):
        return y
    if _one(y):
        return x
    if isinstance(x, float) and x == -1.0:
        return -y
    if isinstance(y, float) and y == -1.0:
        return -x
    return x * y


def ssum(xs):
    out = 0.0
    for x in xs:
        out = sadd(out, x)
    return out


def vadd(a, b):
    return tuple(sadd(x, y) for x, y in zip(a, b))


def vscale(s, a):
    return tuple(smul(s, x) for x in a)


def vdot(a, b):
    return ssum(smul(x, y) for x, y in zip(a, b))


def vcross(a, b):
    return (
        ssub(smul(a[1], b[2]), smul(a[2], b[1])),
        ssub(smul(a[2], b[0]), smul(a[0], b[2])),
        ssub(smul(a[0], b[1]), smul(a[1], b[0])),
    )


def rmatvec(R, x):
    """``Rᵀ x`` for a 3×3 ``R`` given as rows of entries."""
    return tuple(ssum(smul(R[i][j], x[i]) for i in range(3)) for j in range(3))


def constant_matrix(A) -> tuple:
    """A constant 3×3 as rows of Python floats, with rounding noise (|a| < 1e-14, as in ``cos(π/2)``) set to 0."""
    A = np.where(np.abs(A) < 1e-14, 0.0, np.asarray(A, dtype=float))
    return tuple(tuple(float(a) for a in row) for row in A)


def constant_vector(a) -> tuple:
    a = np.where(np.abs(a) < 1e-14, 0.0, np.asarray(a, dtype=float))
    return tuple(float(x) for x in a)


def axis_rotation_entries(axis: tuple, c, s) -> tuple:
    """Rodrigues' rotation about the constant unit ``axis`` as rows of entries, from ``c = cos θ``, ``s = sin θ``."""
    nz = [k for k in range(3) if axis[k] != 0.0]
    if len(nz) == 1 and abs(axis[nz[0]]) == 1.0:
        k = nz[0]
        s = s if axis[k] > 0 else -s
        i, j = (k + 1) % 3, (k + 2) % 3
        rows = [[0.0] * 3 for _ in range(3)]
        rows[k][k] = 1.0
        rows[i][i], rows[i][j], rows[j][i], rows[j][j] = c, -s, s, c
        return tuple(tuple(r) for r in rows)
    K = ((0.0, -axis[2], axis[1]), (axis[2], 0.0, -axis[0]), (-axis[1], axis[0], 0.0))
    one_c = 1.0 - c
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            e = smul(float(i == j), c)
            e = sadd(e, smul(K[i][j], s))
            e = sadd(e, smul(axis[i] * axis[j], one_c))
            row.append(e)
        rows.append(tuple(row))
    return tuple(rows)


def matvec(R, x):
    """``R x`` for a 3×3 ``R`` given as rows of entries."""
    return tuple(ssum(smul(R[i][j], x[j]) for j in range(3)) for i in range(3))
