"""Closed kinematic loops as holonomic constraints.

A tree cannot hold a loop (a four-bar linkage, a parallel mechanism). It is cut at one joint, and the cut is
closed again by constraints that hold a point ``r_a`` fixed in link ``a`` on a point ``r_b`` fixed in link ``b``:

    C(q) = D (R_a r_a + p_a − R_b r_b − p_b) = 0,

with ``D`` the rows of world directions constrained (all three by default). A planar loop needs only the two
in-plane directions: the third row would be identically zero and leave the constraint Jacobian rank-deficient.
The engine's multiplier machinery then solves the motion on ``C = 0``; ``λ`` are the cut joint's reaction forces
(the seed's sign, ``L̃ = L + λ C``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._model import Robot, Tree, TreeConstraints, _short


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LoopClosure:
    """``C(q, t) = D (R_a r_a + p_a − R_b r_b − p_b)``, ``(len(D),)``; all static geometry."""

    a: int = dataclasses.field(metadata={"static": True})
    b: int = dataclasses.field(metadata={"static": True})
    point_a: tuple = dataclasses.field(metadata={"static": True})
    point_b: tuple = dataclasses.field(metadata={"static": True})
    directions: tuple = dataclasses.field(metadata={"static": True})

    def __call__(self, tree: Tree, q, t):
        frames = tree.frames(q)
        (Ra, pa), (Rb, pb) = frames[self.a], frames[self.b]
        xa = jnp.asarray(Ra, q.dtype) @ np.asarray(self.point_a) + pa
        xb = jnp.asarray(Rb, q.dtype) @ np.asarray(self.point_b) + pb
        return np.asarray(self.directions) @ (xa - xb)


def close_loop(robot: Robot, link_a: str, link_b: str, *, point_a=(0.0, 0.0, 0.0), point_b=(0.0, 0.0, 0.0),
               directions=None) -> Robot:  # fmt: skip
    """The same robot with the holonomic constraint ``D (x_a − x_b) = 0`` added (module docstring): the point
    ``point_a`` of ``link_a`` (link frame) held on ``point_b`` of ``link_b``. ``directions`` are the constrained
    world directions as rows, ``(k, 3)``, all three axes by default; for a planar loop pass the plane's two."""
    if not isinstance(robot, Robot):
        raise ValueError(f"close_loop: expected a jl.multibody.Robot, got {type(robot).__name__}")
    tree = robot.tree
    for name in (link_a, link_b):
        if name not in tree.links:
            raise ValueError(f"close_loop: no link named {_short(name)}; the links are {_short(list(tree.links))}")
    if link_a == link_b:
        raise ValueError("close_loop: link_a and link_b must differ")
    D = np.eye(3) if directions is None else np.asarray(directions, dtype=float)
    if D.ndim == 1:
        D = D[None, :]
    if D.ndim != 2 or D.shape[1] != 3 or not 1 <= D.shape[0] <= 3 or not np.all(np.isfinite(D)):
        raise ValueError(f"close_loop: directions must be finite and (k, 3) with 1 ≤ k ≤ 3, got shape {D.shape}")
    if np.linalg.matrix_rank(D) < D.shape[0]:
        raise ValueError("close_loop: the directions must be linearly independent")
    ra, rb = (np.asarray(p, dtype=float) for p in (point_a, point_b))
    if ra.shape != (3,) or rb.shape != (3,) or not (np.all(np.isfinite(ra)) and np.all(np.isfinite(rb))):
        raise ValueError("close_loop: point_a and point_b must be 3 finite numbers each")
    loop = LoopClosure(tree.links.index(link_a), tree.links.index(link_b), tuple(ra), tuple(rb),
                       tuple(map(tuple, D)))  # fmt: skip
    old = robot.constraints
    loops = (old.loops if isinstance(old, TreeConstraints) else ()) + (loop,)
    return robot.replace(constraints=TreeConstraints(tree, loops, coupling=robot.coupling))
