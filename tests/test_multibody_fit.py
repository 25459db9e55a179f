"""jl.fit finds a robot's base parameters by itself.

A planar 2R arm (revolute joints about −y, gravity −g ẑ in the x–z plane of motion, viscous damping d): each
link turns about an axis parallel to y, so only its moment of inertia about that axis ``I_yy`` and its first moments
across it ``m c_x``, ``m c_z`` enter the torques about the joints; ``m``, ``m c_y`` and the other five inertia
entries only load the bearings. Link 2's mass sits, for link 1, at the elbow ``(l₁, 0, 0)``: it regroups into
link 1 as ``m c_x,1 + m₂ l₁`` and ``I_yy,1 + m₂ l₁²``. So of the 20 standard parameters the torques
``τ = Y(q, q̇, q̈) θ`` determine the 6 base parameters (Gautier and Khalil's regrouping)

    I_yy,1 + m₂ l₁²,  m c_x,1 + m₂ l₁,  m c_z,1,  I_yy,2,  m c_x,2,  m c_z,2

(without gravity the two first moments of link 1 would drop out: 4). The motion ``M(θ) q̈ = f(θ) − d q̇`` depends
on θ only through them; since ``d`` is known, their overall scale is determined too. A fit of all 20 from noisy
joint data must therefore find 20 − 6 structurally undetermined directions by itself, the same count as the rank
of the regressor stacked over the same states (an independent linear-algebra count), fit the 6 combinations to
within their standard errors, and predict the true torques.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxlagrange as jl
from jaxlagrange import multibody as mb

L1 = 0.6
# (mass, centre of mass, inertia about it) of the two links: link frames at the joints, links along x; non-zero c_z
# and products of inertia, so that nothing is zero by symmetry (a zero parameter could hide a structural
# dependency behind the column scaling)
BODIES = {
    "link1": (1.2, (0.3, 0.02, 0.04), ((0.01, 0.001, 0.002), (0.001, 0.04, 0.003), (0.002, 0.003, 0.035))),
    "link2": (0.8, (0.25, -0.01, 0.03), ((0.006, 0.0005, 0.001), (0.0005, 0.02, 0.001), (0.001, 0.001, 0.018))),
}


def _arm():
    axis = (0.0, -1.0, 0.0)
    links = [mb.Link("base"), *(mb.Link(name, *body) for name, body in BODIES.items())]
    joints = [
        mb.Joint("shoulder", "revolute", "base", "link1", axis=axis, damping=0.3),
        mb.Joint("elbow", "revolute", "link1", "link2", xyz=(L1, 0.0, 0.0), axis=axis, damping=0.3),
    ]
    return mb.assemble(links, joints, gravity=(0.0, 0.0, -9.81))


def _perturbed(rng):
    """θ of two other physical bodies (30 % off in mass and inertia, 5 cm off in the centre of mass): M(q) stays
    positive definite, so the fit's start simulates."""
    out = []
    for m, c, I in BODIES.values():
        D = np.diag(1 + 0.15 * rng.uniform(-1, 1, 3))
        out.append(mb.inertial_parameters(m * (1 + 0.3 * rng.uniform(-1, 1)), np.add(c, 0.05 * rng.normal(size=3)),
                                          D @ np.asarray(I) @ D))  # fmt: skip
    return jnp.concatenate(out)


def _base_parameters(theta):
    """The closed-form base parameters (module docstring) of θ = [link1 (10), link2 (10)]."""
    t1, t2 = theta[:10], theta[10:]
    return jnp.stack([t1[6] + t2[0] * L1**2, t1[1] + t2[0] * L1, t1[3], t2[6], t2[1], t2[3]])


@pytest.mark.slow
def test_fit_of_all_inertial_parameters_finds_the_base_parameters():
    robot = _arm()
    theta = mb.inertial_vector(robot)
    assert theta.shape == (20,)
    rng = np.random.default_rng(1)
    # four swings from random states: 1.5 s each, measured at 100 Hz
    q0 = rng.uniform(-2.0, 2.0, (4, 2))
    v0 = rng.normal(0.0, 2.0, (4, 2))
    exact = jax.vmap(lambda q, v: jl.simulate(robot, q, v, dt=2e-3, steps=750, save_every=5))(q0, v0)
    sq, sv = 1e-4, 1e-3
    observed = jl.Trajectory(
        exact.t[0],
        exact.q + sq * rng.standard_normal(exact.q.shape),
        exact.qdot + sv * rng.standard_normal(exact.qdot.shape),
    )
    start = _perturbed(rng)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = jl.fit(robot.with_inertials, start, observed, dt=1e-2, window=10, weights=(1 / sq**2, 1 / sv**2),
                        free_initial="state")  # fmt: skip
    assert result.converged
    assert any(issubclass(w.category, jl.IdentifiabilityWarning) for w in caught)
    null = np.asarray(result.null_space)
    determined = 20 - null.shape[1]

    # the regressor stacked over the same (exact) states and their accelerations: an independent rank
    acc = jl.accelerations(robot)
    qs, vs = np.asarray(exact.q).reshape(-1, 2), np.asarray(exact.qdot).reshape(-1, 2)
    qdds = jax.vmap(lambda q, v: acc(q, v, 0.0))(qs, vs)
    Y = np.asarray(jax.jit(jax.vmap(mb.regressor(robot)))(qs, vs, qdds)).reshape(-1, 20)
    s = np.linalg.svd(Y, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0]))
    assert determined == rank == 6
    # the closed-form base parameters span the determined subspace: their gradients are orthogonal to the null
    # space, and together they have rank 6
    B = np.asarray(jax.jacfwd(_base_parameters)(theta))
    assert np.linalg.matrix_rank(B) == 6
    np.testing.assert_allclose(B @ null, 0.0, atol=1e-9)
    # without gravity link 1's first moments drop out of the torques: 4 base parameters remain
    Y0 = np.asarray(jax.jit(jax.vmap(mb.regressor(robot.with_gravity(jnp.zeros(3)))))(qs, vs, qdds)).reshape(-1, 20)
    s0 = np.linalg.svd(Y0, compute_uv=False)
    assert int(np.sum(s0 > 1e-9 * s0[0])) == 4
    # (their columns, m c_x,1 and m c_z,1, vanish, where with gravity they do not)
    np.testing.assert_allclose(Y0[:, [1, 3]], 0.0, atol=1e-12 * np.abs(Y0).max())
    assert np.all(np.linalg.norm(Y[:, [1, 3]], axis=0) > 1e-2 * np.abs(Y).max())

    # the fitted base parameters match the truth within a few standard errors
    fitted, true = np.asarray(_base_parameters(result.params)), np.asarray(_base_parameters(theta))
    se = np.array([result.stderr_of(lambda th, i=i: _base_parameters(th)[i]) for i in range(6)])
    assert np.all(np.isfinite(se)) and np.all(se > 0)
    assert np.all(np.abs(fitted - true) < 4 * se), (fitted, true, se)
    # while the undetermined parameters stay wherever the start put them: the link masses, for one
    assert not np.isfinite(float(result.stderr[0])) and not np.isfinite(float(result.stderr[10]))

    # the regressor's torques from the fitted θ are the true ones (the start's were not)
    tau = Y @ np.asarray(theta)
    err_fit = np.linalg.norm(Y @ np.asarray(result.params) - tau) / np.linalg.norm(tau)
    err_start = np.linalg.norm(Y @ np.asarray(start) - tau) / np.linalg.norm(tau)
    assert err_fit < 5e-3 and err_start > 100 * err_fit, (err_fit, err_start)
