"""``controls=``: a piecewise-constant input held over whole steps (``jl.simulate``, ``jl.sweep``).

The oracle is the physics of a zero-order hold: on each knot interval the input is a constant, so the motion is the
solution of an autonomous ODE restarted at every knot. SciPy's DOP853 at tight tolerances, restarted at each knot,
integrates the hand-derived double-pendulum equations with a torque; RK4 with the input held over its steps must
converge to it at order 4 (a step that straddled a knot, or a stage that read the next knot, would drop the order
to 1).
"""

import functools
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import double_pendulum, double_pendulum_eom
from scipy.integrate import solve_ivp

import jaxlagrange as jl

G = 9.81


def torque(q, qdot, t, u):
    """Generalized forces of two joint torques: ``Q = u``."""
    return jnp.asarray(u, dtype=q.dtype)


def _rhs(_, y, u):
    # the hand-derived EOM (unit masses and rods): M q̈ = f₀ + τ, so q̈ = q̈₀ + M⁻¹ τ, M = [[2, c], [c, 1]]
    q, v = y[:2], y[2:]
    c = np.cos(q[0] - q[1])
    a = np.asarray(double_pendulum_eom(q, v, G)) + np.array([u[0] - c * u[1], 2 * u[1] - c * u[0]]) / (2 - c * c)
    return np.concatenate([v, a])


@functools.cache
def _reference():
    """The held-input motion at every knot time: DOP853 restarted at every knot (one constant input per interval)."""
    y = np.concatenate([Q0, V0])
    ys = [y]
    for j in range(K):
        sol = solve_ivp(_rhs, (j * T / K, (j + 1) * T / K), y, method="DOP853", rtol=1e-13, atol=1e-13, args=(U50[j],))
        y = sol.y[:, -1]
        ys.append(y)
    return np.array(ys)


Q0, V0 = np.array([0.3, -0.2]), np.array([0.0, 0.3])
K, T = 50, 2.5
U50 = np.random.default_rng(0).uniform(-1.0, 1.0, (K, 2))


@pytest.mark.parametrize("method", ["rk4", "variational"])
@pytest.mark.slow
def test_held_input_converges_at_the_integrators_order(method):
    # 50 torque knots, each held over 2 and then 4 steps: the error against the restarted reference, at every knot
    # time, falls as dt⁴ for RK4 and dt² for the midpoint variational step (its forcing at the step's midpoint)
    ref = _reference()
    order_expected = 4 if method == "rk4" else 2
    errs = []
    for hold in (2, 4):
        steps = hold * K
        tr = jl.simulate(
            double_pendulum, Q0, V0, dt=T / steps, steps=steps, method=method, forces=torque, controls=U50,
            save_every=hold,
        )
        y = np.concatenate([np.asarray(tr.q), np.asarray(tr.qdot)], axis=-1)
        errs.append(np.max(np.abs(y - ref)))
    order = np.log2(errs[0] / errs[1])
    assert errs[1] > 1e-10, errs  # well above the reference's own error, so the slope measures the integrator
    assert order_expected - 0.3 < order < order_expected + 0.3, (errs, order)


def _loss(U, steps=60):
    # checkpoint=True: simulate's √-checkpointed segments, inside which the knots (held 6 steps) are sliced
    tr = jl.simulate(double_pendulum, Q0, V0, dt=1.0 / steps, steps=steps, forces=torque, controls=U, checkpoint=True,
                     fast_math=False)
    return jnp.sum(tr.q[-1] ** 2) + 0.1 * jnp.sum(tr.qdot[:, 1] ** 2) / steps


@pytest.mark.slow
def test_gradient_and_jvp_in_the_controls_match_central_differences():
    U = jnp.asarray(U50[:10])
    g = jax.jit(jax.grad(_loss))(U)
    d = jnp.asarray(np.random.default_rng(1).normal(size=U.shape))
    h = 1e-5
    fd = (_loss(U + h * d) - _loss(U - h * d)) / (2 * h)
    np.testing.assert_allclose(float(jnp.sum(g * d)), float(fd), rtol=1e-6)
    # forward mode along the same direction, and two single knots by central differences
    jv = jax.jvp(_loss, (U,), (d,))[1]
    np.testing.assert_allclose(float(jv), float(fd), rtol=1e-6)
    for j, i in ((0, 0), (7, 1)):
        e = jnp.zeros_like(U).at[j, i].set(1.0)
        fd = (_loss(U + h * e) - _loss(U - h * e)) / (2 * h)
        np.testing.assert_allclose(float(g[j, i]), float(fd), rtol=1e-5, atol=1e-10)


@pytest.mark.slow
def test_batched_controls_are_independent_runs():
    # a batch of control sequences from one initial state, and one sequence shared by a batch of states
    kw = dict(dt=0.05, steps=50, forces=torque, save_every=10, fast_math=False)
    Ub = np.stack([U50, -U50, 0.5 * U50])
    tr = jl.simulate(double_pendulum, Q0, V0, controls=Ub, **kw)
    assert tr.q.shape == (3, 6, 2) and tr.ok.shape == (3,)
    for b in range(3):
        one = jl.simulate(double_pendulum, Q0, V0, controls=Ub[b], **kw)
        np.testing.assert_allclose(tr.q[b], one.q, rtol=0, atol=1e-13)
    shared = jl.simulate(double_pendulum, np.stack([Q0, 0.5 * Q0]), np.stack([V0, V0]), controls=U50, **kw)
    one = jl.simulate(double_pendulum, 0.5 * Q0, V0, controls=U50, **kw)
    np.testing.assert_allclose(shared.q[1], one.q, rtol=0, atol=1e-13)


def _padded(q, v, t):
    # the double pendulum with a long chain of no-op operations: its program is too large for the scalar-entry
    # route, so it runs on the array route (and the (B, n) layout)
    x = q[0]
    for _ in range(60):
        x = x * 1.0
    return double_pendulum(q, v, t) + 0.0 * x


@pytest.mark.slow
def test_array_route_and_exact_layout_agree_with_the_fast_loop():
    kw = dict(dt=0.025, steps=100, forces=torque, controls=U50)
    fast = jl.simulate(double_pendulum, Q0, V0, **kw)  # scalar entries, struct-of-arrays loop
    exact = jl.simulate(double_pendulum, Q0, V0, fast_math=False, **kw)  # scalar entries, (B, n) rows
    arrays = jl.simulate(_padded, Q0, V0, **kw)
    np.testing.assert_allclose(exact.q, fast.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(arrays.q, fast.q, rtol=0, atol=1e-12)


def test_constrained_controlled_run_and_its_multipliers():
    # the plane pendulum in Cartesian coordinates pushed sideways by u: the held push moves it like the angle
    # form θ̈ = −(g/l) sin θ + u cos θ / (m l); the multipliers are those of the step that starts at each save
    m, l = 1.0, 1.0
    L = lambda q, v, t: 0.5 * m * (v @ v) - m * G * q[1]  # noqa: E731
    C = lambda q, t: jnp.array([q @ q - l**2])  # noqa: E731
    push = lambda q, v, t, u: jnp.array([u[0], 0.0], dtype=q.dtype)  # noqa: E731
    Lang = lambda q, v, t: 0.5 * m * l**2 * v[0] ** 2 + m * G * l * jnp.cos(q[0])  # noqa: E731
    ang = lambda q, v, t, u: jnp.array([u[0] * jnp.cos(q[0]) * l], dtype=q.dtype)  # noqa: E731
    U = np.array([[0.5], [-1.0], [2.0], [0.0]])
    th0 = 0.4
    tr = jl.simulate(L, jnp.array([l * np.sin(th0), -l * np.cos(th0)]), jnp.zeros(2), dt=0.01, steps=200,
                     constraints=C, forces=push, controls=U, save_every=50)
    ref = jl.simulate(Lang, jnp.array([th0]), jnp.zeros(1), dt=0.01, steps=200, forces=ang, controls=U, save_every=50)
    np.testing.assert_allclose(np.arctan2(tr.q[:, 0], -tr.q[:, 1]), ref.q[:, 0], atol=1e-8)
    assert bool(tr.ok) and tr.multipliers.shape == (5, 1)
    # λ at the save after 50 steps is that of knot 1 (u = −1) at that state
    lam = jl.multipliers(L, C, lambda q, v, t: push(q, v, t, U[1]))(tr.q[1], tr.qdot[1], tr.t[1])
    np.testing.assert_allclose(tr.multipliers[1], lam, rtol=1e-12)


@pytest.mark.slow
def test_sweep_over_control_sequences():
    # one control sequence per parameter value, swept together; the same as one simulate each
    model = lambda g: jl.System(lambda q, v, t: double_pendulum(q, v, t, g=g), forces=torque)  # noqa: E731
    gs = jnp.array([9.81, 9.0])
    Ub = np.stack([U50, -U50])
    tr = jl.sweep(model, gs, Q0, V0, dt=0.05, steps=50, controls=Ub, save_every=25)
    for i in range(2):
        one = jl.simulate(model(gs[i]), Q0, V0, dt=0.05, steps=50, controls=Ub[i], save_every=25, fast_math=False)
        np.testing.assert_allclose(tr.q[i], one.q, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="controls must have shape"):
        jl.sweep(model, gs, Q0, V0, dt=0.05, steps=50, controls=np.stack([U50] * 3))


def test_mismatched_forces_and_bad_controls_are_refused():
    kw = dict(dt=0.025, steps=100)
    no_input = lambda q, v, t: -0.1 * v  # noqa: E731
    with pytest.raises(ValueError, match="forces take no input"):
        jl.simulate(double_pendulum, Q0, V0, forces=no_input, controls=U50, **kw)
    with pytest.raises(ValueError, match="no controls= were given"):
        jl.simulate(double_pendulum, Q0, V0, forces=torque, **kw)
    with pytest.raises(ValueError, match="no controls= were given"):  # a System's own forces too
        jl.simulate(jl.System(double_pendulum, forces=torque), Q0, V0, **kw)
    with pytest.raises(ValueError, match="needs forces"):
        jl.simulate(double_pendulum, Q0, V0, controls=U50, **kw)
    with pytest.raises(ValueError, match="multiple of the number of control knots K=30"):
        jl.simulate(double_pendulum, Q0, V0, forces=torque, controls=np.zeros((30, 2)), **kw)
    with pytest.raises(ValueError, match="shape \\(K, k\\)"):
        jl.simulate(double_pendulum, Q0, V0, forces=torque, controls=np.zeros(50), **kw)
    with pytest.raises(ValueError, match="non-finite"):
        jl.simulate(double_pendulum, Q0, V0, forces=torque, controls=np.full((50, 2), np.nan), **kw)
    with pytest.raises(ValueError, match="do not broadcast"):
        jl.simulate(double_pendulum, np.zeros((2, 2)), np.zeros((2, 2)), forces=torque, controls=np.zeros((3, 50, 2)),
                    **kw)
    with pytest.raises(ValueError, match="must return shape \\(2,\\)"):  # the held forces' shape is checked
        jl.simulate(double_pendulum, Q0, V0, forces=lambda q, v, t, u: u, controls=np.zeros((50, 3)), **kw)


@pytest.mark.slow
def test_save_from_keeps_the_tail_of_the_full_run():
    # saving from t_s is the full run sliced at the first grid time ≥ t_s, then every save_every steps
    full = jl.simulate(double_pendulum, Q0, V0, dt=0.05, steps=60, fast_math=False)
    tail = jl.simulate(double_pendulum, Q0, V0, dt=0.05, steps=60, fast_math=False, save_from=1.02, save_every=7)
    k = 21  # the first grid time ≥ 1.02 is 21 · 0.05 = 1.05; then 28, 35, …, 56 (the run ends at the last save)
    np.testing.assert_array_equal(np.asarray(tail.t), np.asarray(full.t[k::7]))
    np.testing.assert_allclose(tail.q, full.q[k::7], rtol=0, atol=1e-14)
    np.testing.assert_allclose(tail.qdot, full.qdot[k::7], rtol=0, atol=1e-14)
    # a grid time itself is the first save (1.0 = 20 · 0.05, not 21 by rounding), and gradients flow through
    exact = jl.simulate(double_pendulum, Q0, V0, dt=0.05, steps=60, fast_math=False, save_from=1.0, save_every=10)
    np.testing.assert_allclose(exact.q, full.q[20::10], rtol=0, atol=1e-14)
    # with controls and in a sweep: the same slice
    kw = dict(dt=0.05, steps=50, forces=torque, fast_math=False)
    fullc = jl.simulate(double_pendulum, Q0, V0, controls=U50, **kw)
    tailc = jl.simulate(double_pendulum, Q0, V0, controls=U50, save_from=2.0, save_every=5, **kw)
    np.testing.assert_allclose(tailc.q, fullc.q[40::5], rtol=0, atol=1e-14)
    model = lambda g: jl.System(lambda q, v, t: double_pendulum(q, v, t, g=g))  # noqa: E731
    sw = jl.sweep(model, jnp.array([9.81, 9.0]), Q0, V0, dt=0.05, steps=60, save_from=1.02, save_every=7)
    np.testing.assert_allclose(np.asarray(sw.t), np.asarray(tail.t), rtol=1e-15)
    np.testing.assert_allclose(sw.q[0], tail.q, rtol=0, atol=1e-13)


@pytest.mark.slow
def test_save_from_gradient_and_errors():
    def loss(a, **kw):
        tr = jl.simulate(double_pendulum, Q0 * a, V0, dt=0.05, steps=40, fast_math=False, **kw)
        return jnp.sum(tr.q[..., 0] ** 2)

    # reverse mode through the transient (a loop without outputs) against central differences
    g = jax.grad(lambda a: loss(a, save_from=1.0, save_every=10))(1.0)
    h = 1e-6
    fd = (loss(1.0 + h, save_from=1.0, save_every=10) - loss(1.0 - h, save_from=1.0, save_every=10)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-7)
    kw = dict(dt=0.05, steps=40)
    with pytest.raises(ValueError, match="beyond the end"):
        jl.simulate(double_pendulum, Q0, V0, save_from=2.5, **kw)
    with pytest.raises(ValueError, match="finite"):
        jl.simulate(double_pendulum, Q0, V0, save_from=np.nan, **kw)
    with pytest.raises(ValueError, match="save_from must be a finite real"):
        jl.simulate(double_pendulum, Q0, V0, save_from="late", **kw)


DEVICES_SCRIPT = """
import jax

jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np

import jaxlagrange as jl
from jaxlagrange import systems

cp = systems.cart_pole()
rng = np.random.default_rng(0)
q0 = jnp.asarray(np.asarray(cp.q0) + 0.1 * rng.normal(size=(37, 2)))  # 37: padded to 38 over 2 devices
U = jnp.asarray(rng.normal(size=(37, 8, 1)))  # one control sequence per trajectory, split with the batch
one = jl.simulate(cp, q0, jnp.zeros_like(q0), dt=1e-2, steps=40, controls=U, devices=False)
two = jl.simulate(cp, q0, jnp.zeros_like(q0), dt=1e-2, steps=40, controls=U, devices=jax.local_devices())
assert len(two.q.sharding.device_set) == 2
assert bool(jnp.all(one.q == two.q)) and bool(jnp.all(one.qdot == two.qdot)), "q differs"
print("OK")
"""


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_per_trajectory_controls_split_over_two_devices_bitwise():
    # the controls' batch axis is split with the states (shard_map): the same results as on one device
    out = subprocess.run([sys.executable, "-c", DEVICES_SCRIPT], capture_output=True, text=True, timeout=230)
    assert out.returncode == 0 and "OK" in out.stdout, out.stderr[-2000:]


# Forces that take an input, Q(q, q̇, t, u), used where no input is held (issue 20's second part).
FORCE_INPUT = "the forces take an input u"


def test_what_holds_no_forces_ignores_forces_that_take_an_input():
    # M = ∂²L/∂q̇² and the Legendre map p = ∂L/∂q̇ involve no forces: with forces Q(q, q̇, t, u) (which the route's
    # facts once traced as Q(q, q̇, t)) they are the double pendulum's closed forms, M = [[2, c], [c, 1]] (unit
    # masses and rods, c = cos(θ₁ − θ₂)) and H = ½ q̇ᵀM q̇ − 2g cos θ₁ − g cos θ₂
    S = jl.System(double_pendulum, forces=torque)
    c = np.cos(Q0[0] - Q0[1])
    M = np.array([[2.0, c], [c, 1.0]])
    np.testing.assert_allclose(jl.mass_matrix(S)(Q0, V0, 0.0), M, rtol=1e-14)
    p = M @ V0
    np.testing.assert_allclose(jl.velocities(S)(Q0, p, 0.0), V0, rtol=1e-12, atol=1e-14)
    H = 0.5 * V0 @ M @ V0 - 2 * G * np.cos(Q0[0]) - G * np.cos(Q0[1])
    np.testing.assert_allclose(jl.hamiltonian(S)(Q0, p, 0.0), H, rtol=1e-13)


@functools.cache
def _robot():
    from jaxlagrange import multibody as mb

    return mb.from_urdf(mb.bundled_urdf("double_pendulum"))


def test_mass_matrix_of_an_actuated_robot_is_the_robots():
    # with_actuators changes the forces alone (−d q̇ + S u): M is the unactuated robot's and the definition's
    # ∂²L/∂q̇² (jax.hessian of the Lagrangian in q̇, past every route of the library); jitted, which is quicker here
    robot = _robot()
    q, v = jnp.array([0.4, -0.9]), jnp.array([0.3, 0.5])
    M = jax.jit(jl.mass_matrix(robot.with_actuators()))(q, v, 0.0)
    np.testing.assert_allclose(M, jax.jit(jl.mass_matrix(robot))(q, v, 0.0), rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(M, jax.jit(jax.hessian(robot.lagrangian, argnums=1))(q, v, 0.0), rtol=1e-13)


_C = lambda q, t: jnp.array([q[0] - q[1] - 0.5])  # noqa: E731 (Q0 lies on it)
_NEEDS_FORCES = {
    "accelerations": lambda S: jl.accelerations(S)(Q0, V0, 0.0),
    "multipliers": lambda S: jl.multipliers(S, constraints=_C)(Q0, V0, 0.0),
    "hamilton_equations": lambda S: jl.hamilton_equations(S)(Q0, V0, 0.0),
    "cyclic_coordinates": lambda S: jl.cyclic_coordinates(S, Q0, V0),
    "lyapunov_exponent": lambda S: jl.lyapunov_exponent(S, Q0, V0, dt=0.01, steps=10),
}


@pytest.mark.parametrize("call", _NEEDS_FORCES)
def test_forces_that_take_an_input_are_refused_where_none_is_held(call):
    # what evaluates the forces cannot without u: a ValueError that says so (it was a raw TypeError, missing 'u')
    with pytest.raises(ValueError, match=FORCE_INPUT):
        _NEEDS_FORCES[call](jl.System(double_pendulum, forces=torque))


def test_an_input_held_as_the_refusal_says_gives_the_forced_motion():
    # held as the message says, the input gives the hand-derived q̈ = q̈₀ + M⁻¹u
    u = np.array([0.7, -0.4])
    held = jl.System(double_pendulum, forces=lambda q, v, t: torque(q, v, t, u))
    np.testing.assert_allclose(jl.accelerations(held)(Q0, V0, 0.0), _rhs(0.0, np.concatenate([Q0, V0]), u)[2:],
                               rtol=1e-12)  # fmt: skip
    # forces that fail for a reason of their own keep their own error
    with pytest.raises(TypeError, match="unsupported operand"):
        jl.accelerations(double_pendulum, forces=lambda q, v, t: v + None)(Q0, V0, 0.0)


def test_forces_that_take_an_input_are_refused_on_the_array_route_too():
    robot = _robot().with_actuators()  # a program of its own size: the array route
    with pytest.raises(ValueError, match=FORCE_INPUT):
        jax.jit(jl.accelerations(robot))(jnp.zeros(2), jnp.zeros(2), 0.0)  # raised as it traces: no run
    S = jl.System(double_pendulum, forces=torque)
    with pytest.raises(ValueError, match=FORCE_INPUT):
        jl.euler_lagrange_residual(S)(Q0, V0, V0, 0.0)
    with pytest.raises(ValueError, match=FORCE_INPUT):
        jl.equilibria(S, Q0)
