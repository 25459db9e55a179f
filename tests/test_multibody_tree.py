"""The loops over the links (multibody/_tree) against autodiff of the tree's Lagrangian, Pinocchio's answers at
scale (reference_scale.npz, made by tests/data/multibody/make_reference_scale.py) and conservation laws."""

import functools
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import chain_urdf
from test_multibody import _from_pinocchio, _random_tree, _to_pinocchio_acceleration

import jaxlagrange as jl
from jaxlagrange import multibody as mb
from jaxlagrange.multibody import _tree

REF = np.load(Path(__file__).parent / "data" / "multibody" / "reference_scale.npz")


def _theta(robot):
    return tuple(robot.model.inertials[robot.tree.links[i]] for i in robot.tree.bodies)


def _floating_random_tree(rng, links=9):
    """A free base (a free joint from a massless world link, tilted origin) carrying ``links`` bodies on random
    parents: revolute, prismatic, fixed and continuous joints, tilted origins and axes, full inertia tensors."""
    bodies = [mb.Link("world"), mb.Link("base", mass=3.0, com=(0.05, -0.02, 0.1), inertia=np.diag([0.3, 0.4, 0.5]))]
    joints = [mb.Joint("root", "free", "world", "base", xyz=(0.1, 0.2, 0.3), rpy=(0.3, -0.2, 0.1))]
    kinds = ("revolute", "prismatic", "fixed", "continuous")
    for i in range(links):
        A = rng.normal(size=(3, 3))
        bodies.append(mb.Link(f"b{i}", mass=rng.uniform(0.5, 2.0), com=0.2 * rng.normal(size=3),
                              inertia=A @ A.T + 0.1 * np.eye(3)))  # fmt: skip
        parent = "base" if i == 0 else f"b{rng.integers(0, i)}"
        joints.append(mb.Joint(f"j{i}", kinds[i % 4], parent, f"b{i}", xyz=0.3 * rng.normal(size=3),
                               rpy=rng.normal(size=3), axis=rng.normal(size=3)))  # fmt: skip
    return mb.assemble(bodies, joints, gravity=(0.2, 0.1, -9.81))


@pytest.fixture(scope="module")
def trees():
    rng = np.random.default_rng(11)
    return {"random": _random_tree(rng), "floating random": _floating_random_tree(rng),
            "floating double pendulum": mb.from_urdf(mb.bundled_urdf("double_pendulum"), floating_base=True)}


@pytest.mark.slow
def test_loops_give_the_euler_lagrange_terms_of_the_lagrangian(trees):
    # M = ∂²L/∂q̇², f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ by plain autodiff of Tree.lagrangian (the definition), against CRBA and
    # RNEA written as loops over the links, to rounding; every joint kind, fixed links merged into their parents, a
    # free base with its quaternion off the unit sphere (L depends on the quaternion's direction alone); and the
    # inverse dynamics τ = M q̈ − f from one Newton–Euler pass.
    rng = np.random.default_rng(12)
    for name, robot in trees.items():
        tree, model, theta = robot.tree, robot.model, _theta(robot)

        def autodiff(q, v, tree=tree, theta=theta, model=model):
            L = lambda q_, v_: tree.lagrangian(theta, model.gravity, q_, v_)  # noqa: E731
            p = jax.jacfwd(L, 1)
            return jax.jacfwd(p, 1)(q, v), jax.jacfwd(L, 0)(q, v) - jax.jacfwd(p, 0)(q, v) @ v

        loops = jax.jit(functools.partial(_tree.euler_lagrange_terms, tree, theta, model.gravity))
        inverse = jax.jit(functools.partial(_tree.inverse_dynamics, tree, theta, model.gravity))
        for _ in range(2):
            q, v, a = (jnp.asarray(rng.normal(size=robot.n)) for _ in range(3))
            M1, f1 = loops(q, v)
            M2, f2 = jax.jit(autodiff)(q, v)
            scale = np.abs(f2).max()
            np.testing.assert_allclose(M1, M2, rtol=0, atol=1e-12 * np.abs(M2).max(), err_msg=name)
            np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12 * scale, err_msg=name)
            np.testing.assert_allclose(inverse(q, v, a), M2 @ a - f2, rtol=0, atol=1e-11 * scale, err_msg=name)


@pytest.mark.slow
def test_articulated_body_algorithm_solves_the_euler_lagrange_equations(trees):
    # ABA's q̈ (no mass matrix formed) solves M q̈ = f + τ with M, f of CRBA and RNEA (checked against autodiff of
    # L above), on the random trees: fixed base, and free base (its 7×7 block solved between the scans, the
    # quaternion off the unit sphere).
    rng = np.random.default_rng(13)
    for name, robot in trees.items():
        tree, model, theta = robot.tree, robot.model, _theta(robot)
        q, v, tau = (jnp.asarray(rng.normal(size=robot.n)) for _ in range(3))
        M, f = _tree.euler_lagrange_terms(tree, theta, model.gravity, q, v)
        a = jax.jit(lambda q, v, u, tree=tree, theta=theta, g=model.gravity: _tree.forward_dynamics(
            tree, theta, g, q, v, u))(q, v, tau)  # fmt: skip
        # a free base's M is conditioned 4e4–6e4 here (its quaternion block, off the unit sphere): ABA's residual
        # is 1e-13–8e-12 of f + τ there (a direct solve of M's: 1e-14–1e-13), 1e-14 on the fixed base
        tol = 1e-12 if "free" not in tree.kinds else 1e-10
        np.testing.assert_allclose(M @ a, f + tau, rtol=0, atol=tol * np.abs(f + tau).max(), err_msg=name)


@pytest.mark.slow
def test_unit_quaternions_in_closed_form_are_the_dense_solves(trees):
    # A free base's only constraint, |quat|² = 1, is solved in closed form by the tree backend (_backends/tree:
    # quat is an eigenvector of M, so M⁻¹Aᵀ and the Schur complement are known): its (q̈, λ) and its projection
    # equal the dense solves of the multiplier equations (M q̈ = f + Aᵀλ, A q̈ + b = 0) and of the mass-weighted
    # projection, with M and f of CRBA and RNEA (checked against autodiff of L above), off the unit sphere and with
    # the URDF's damping; both tree backends a free base takes (loops, articulated); a closed loop keeps the dense
    # solve.
    from jaxlagrange._backends import dense
    from jaxlagrange._backends import tree as tree_backend
    from jaxlagrange._calls import force
    from jaxlagrange._problem import make_problem

    rng = np.random.default_rng(16)
    robots = {"floating random": trees["floating random"]}
    robots["chain of 16, free base"] = mb.from_urdf(chain_urdf(16), floating_base=True).with_damping(0.3)
    seen = set()
    for name, robot in robots.items():
        problem = make_problem(robot)
        q = rng.normal(size=robot.n)
        q = jnp.asarray(q).at[3:7].set(1.2 * q[3:7] / np.linalg.norm(q[3:7]))  # |quat| ≠ 1
        v = jnp.asarray(rng.normal(size=robot.n))
        problem = problem.routed(q, v, 0.0)
        assert tree_backend._quaternion_weights(problem) is not None, name
        seen.add(problem.backend.name + ("/" + robot.model.evaluation))
        theta = _theta(robot)
        M, f = jax.jit(functools.partial(_tree.euler_lagrange_terms, robot.tree, theta, robot.model.gravity))(q, v)
        f = f + force(problem, q, v, 0.0)
        t = jnp.asarray(0.0, q.dtype)
        a1, lam1 = jax.jit(problem.backend.constrained_accelerations)(problem, q, v, t)
        a2, lam2 = jax.jit(dense.constrained_accelerations)(M, f, problem, q, v, t)
        np.testing.assert_allclose(a1, a2, rtol=0, atol=1e-10 * np.abs(a2).max(), err_msg=name)
        # λ is zero in exact arithmetic (the regularizing term's own Euler–Lagrange term is the constraint's second
        # derivative, _model): both are rounding, on the scale of the forces
        np.testing.assert_allclose(lam1, lam2, rtol=0, atol=1e-12 * np.abs(f).max(), err_msg=name)
        p1, w1 = jax.jit(problem.backend.project_state, static_argnums=4)(problem, q, v, t, 4)
        p2, w2 = jax.jit(dense.project_state, static_argnums=5)(M, problem, q, v, t, 4)
        np.testing.assert_allclose(p1, p2, rtol=0, atol=1e-10, err_msg=name)  # the dense solve: M conditioned ~1e5
        np.testing.assert_allclose(w1, w2, rtol=0, atol=1e-10 * np.abs(w2).max(), err_msg=name)
        assert abs(float(jnp.dot(p1[3:7], p1[3:7])) - 1.0) < 1e-12 and abs(float(jnp.dot(p1[3:7], w1[3:7]))) < 1e-12
    assert seen == {"tree/loops", "articulated/loops"}, seen  # a free base is never unrolled (_recursive)
    looped = mb.close_loop(trees["floating random"], "b0", "b1")
    assert tree_backend._quaternion_weights(make_problem(looped).routed(q[: looped.n], v[: looped.n], 0.0)) is None


def test_the_compiled_program_does_not_grow_with_the_number_of_links():
    # The loops' program is the same for 8 links and for 64: the same equations, on longer arrays.
    sizes = []
    for N in (8, 64):
        robot = mb.from_urdf(chain_urdf(N))
        theta = _theta(robot)
        q = jnp.zeros(robot.n)
        args = (robot.tree, theta, robot.model.gravity)
        terms = jax.make_jaxpr(functools.partial(_tree.euler_lagrange_terms, *args))(q, q)
        aba = jax.make_jaxpr(functools.partial(_tree.forward_dynamics, *args))(q, q, q)
        sizes.append((len(terms.jaxpr.eqns), len(aba.jaxpr.eqns)))
    assert sizes[0] == sizes[1], sizes


@pytest.mark.slow
def test_chain_of_64_matches_pinocchio():
    # CRBA's M(q) and ABA's damped forward dynamics (pin.aba(q, v, −d v)) for 64 revolute joints, to 1e-10; the
    # engine's accelerations take the articulated-body algorithm there (_route.tree_backend).
    robot = mb.from_urdf(chain_urdf(64))
    assert robot.model.forward_dynamics is not None
    q, v = REF["chain64/q"], REF["chain64/v"]
    M = jax.jit(jax.vmap(jl.mass_matrix(robot), (0, 0, None)))(q, v, 0.0)
    np.testing.assert_allclose(M, REF["chain64/M"], rtol=0, atol=1e-10 * np.abs(REF["chain64/M"]).max())
    a = jax.jit(jax.vmap(jl.accelerations(robot), (0, 0, None)))(q, v, 0.0)
    np.testing.assert_allclose(a, REF["chain64/aba"], rtol=0, atol=1e-10 * np.abs(REF["chain64/aba"]).max())


def _talos_path():
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (the Talos URDF comes from it)")
    return dist.locate_file("cmeel.prefix/share/example-robot-data/robots/talos_data/robots/talos_full_v2.urdf")


@pytest.mark.slow
def test_talos_with_a_free_base_matches_pinocchio():
    # The whole Talos (44 joints, mimic joints read as independent, Pinocchio's default) on a free-flyer root:
    # the engine's constrained accelerations (quaternion on the unit sphere, the URDF's joint damping) equal the
    # damped pin.aba converted to
    # Pinocchio's local velocities, to 1e-10.
    import re

    text = re.sub(r"<mimic[^>]*/>", "", Path(_talos_path()).read_text())
    try:
        robot = mb.from_urdf(text, floating_base=True, mimic="independent")
    except TypeError:
        robot = mb.from_urdf(text, floating_base=True)
    assert robot.coords[7:] == tuple(REF["talos/names"])
    acc = jax.jit(jl.accelerations(robot))
    for q, v, ref in zip(REF["talos/q"], REF["talos/v"], REF["talos/aba"]):
        q, qdot = _from_pinocchio(q, v, True)
        a = np.asarray(acc(q, qdot, 0.0))
        np.testing.assert_allclose(_to_pinocchio_acceleration(q, qdot, a, True), ref, rtol=0,
                                   atol=1e-10 * np.abs(ref).max())  # fmt: skip


@pytest.mark.slow
def test_free_floating_tree_keeps_its_linear_momentum():
    # Without gravity a free-floating tree's L is invariant under translations of its base, so the momentum
    # conjugate to the base position, ∂L/∂ṙ (autodiff of L: the total linear momentum), is conserved (Noether),
    # while the joints move; RK4 with the loops' accelerations keeps it to the integrator's accuracy.
    robot = _floating_random_tree(np.random.default_rng(14)).with_gravity(jnp.zeros(3))
    rng = np.random.default_rng(15)
    quat = rng.normal(size=4)
    q0 = np.concatenate([[0.0, 0.0, 0.0], quat / np.linalg.norm(quat), 0.3 * rng.normal(size=robot.n - 7)])
    qdot0 = np.concatenate([rng.normal(size=3), np.zeros(4), rng.normal(size=robot.n - 7)])
    tr = jl.simulate(robot, q0, qdot0, dt=2e-3, steps=300, save_every=30)
    assert bool(tr.ok)
    p = jax.vmap(jl.momenta(robot), (0, 0, 0))(tr.q, tr.qdot, tr.t)[:, :3]
    np.testing.assert_allclose(p, np.broadcast_to(p[0], p.shape), rtol=0, atol=1e-8 * np.abs(p).max())
    assert np.abs(tr.q[-1, 7:] - tr.q[0, 7:]).max() > 0.05  # the joints did move


@pytest.mark.slow
def test_a_chain_of_2000_links_builds_and_compiles():
    # No recursion in model building, and a program that does not grow with the links: 2000 joints build,
    # compile and give finite accelerations (the articulated-body algorithm).
    robot = mb.from_urdf(chain_urdf(2000))
    q = jnp.zeros(robot.n).at[0].set(0.3)
    a = jax.jit(jl.accelerations(robot))(q, jnp.zeros(robot.n), 0.0)
    assert a.shape == (2000,) and bool(jnp.all(jnp.isfinite(a)))
