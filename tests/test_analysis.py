"""Small oscillations (jl.linearize, jl.normal_modes, jl.equilibria) and Rayleigh dissipation (jl.rayleigh).

Oracles: closed-form normal-mode frequencies, SymPy's LagrangesMethod linearization, an FFT of a simulated small
oscillation, the damped oscillator's closed-form solution, and the power balance dE/dt = −2F.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp
from jax.tree_util import Partial
from sympy.physics.mechanics import LagrangesMethod, dynamicsymbols

import jaxlagrange as jl
from jaxlagrange import systems

G = 9.81


def double_pendulum_omega2(m1, m2, l1, l2, g):
    """Roots of m₁ l₁ l₂ ω⁴ − (m₁ + m₂) g (l₁ + l₂) ω² + (m₁ + m₂) g² = 0, from det(K − ω² M) = 0 at θ = 0."""
    a, b, c = m1 * l1 * l2, -(m1 + m2) * g * (l1 + l2), (m1 + m2) * g**2
    disc = jnp.sqrt(b**2 - 4 * a * c)
    return jnp.stack([(-b - disc) / (2 * a), (-b + disc) / (2 * a)])


# --- the double pendulum ------------------------------------------------------------------------------------


def test_double_pendulum_frequencies_closed_form():
    # equal masses and lengths: ω² = (g/l)(2 ∓ √2), modes θ₂/θ₁ = ±√2
    dp = systems.catalog()["double_pendulum"]()
    lin = jl.linearize(dp, jnp.zeros(2))
    M, C, K = lin
    assert len(lin) == 3 and lin[2] is K
    np.testing.assert_allclose(M, [[2.0, 1.0], [1.0, 1.0]], rtol=1e-15)
    np.testing.assert_allclose(K, np.diag([2 * G, G]), rtol=1e-15)
    np.testing.assert_array_equal(C, 0.0)
    w, V = jl.normal_modes(dp, jnp.zeros(2))
    np.testing.assert_allclose(w**2, G * (2 + np.array([-1, 1]) * np.sqrt(2)), rtol=1e-14)
    np.testing.assert_allclose(V[1] / V[0], [np.sqrt(2), -np.sqrt(2)], rtol=1e-13)
    np.testing.assert_allclose(V.T @ M @ V, np.eye(2), atol=1e-14)  # normalized in the kinetic metric


@pytest.mark.parametrize("params", [{}, {"m1": 1.5, "m2": 0.7, "l1": 1.2, "l2": 0.6, "g": 9.0}])
@pytest.mark.slow
def test_cartesian_twin_has_the_same_frequencies(params):
    # four Cartesian coordinates with two rods: the tension λ ∂²C/∂q² term makes the reduced stiffness right;
    # without it the rods would not restore at all (V = m g y alone has zero Hessian)
    p = {"m1": 1.0, "m2": 1.0, "l1": 1.0, "l2": 1.0, "g": G} | params
    twin = systems.catalog()["double_pendulum_cartesian"](**params)
    q_eq = jnp.array([0.0, -p["l1"], 0.0, -p["l1"] - p["l2"]])
    lin = jl.linearize(twin, q_eq)
    assert lin.M.shape == (2, 2) and lin.basis.shape == (4, 2)
    np.testing.assert_allclose(lin.basis.T @ lin.basis, np.eye(2), atol=1e-14)
    J = jax.jacfwd(twin.constraints)(q_eq, 0.0)
    np.testing.assert_allclose(J @ lin.basis, 0.0, atol=1e-14)
    w, V = jl.normal_modes(twin, q_eq)
    assert w.shape == (2,) and V.shape == (4, 2)
    np.testing.assert_allclose(w**2, double_pendulum_omega2(**p), rtol=1e-13)
    # the modes are the angle modes mapped by the positions' Jacobian δx = ∂x/∂θ δθ
    angles = systems.catalog()["double_pendulum"](**params)
    _, Va = jl.normal_modes(angles, jnp.zeros(2))
    dx = jax.jacfwd(lambda th: angles.positions(th, 0.0).reshape(-1))(jnp.zeros(2))
    W = dx @ Va
    np.testing.assert_allclose(V * np.sign(np.sum(V * W, axis=0)), W, atol=1e-13)  # each up to its sign


def test_frequencies_match_fft_of_a_simulated_small_oscillation():
    # the linear theory against the nonlinear flow: amplitude 1e-3 rad shifts ω by O(1e-7) relatively
    dp = systems.catalog()["double_pendulum"](m2=0.5, l2=0.7)
    w, V = jl.normal_modes(dp, jnp.zeros(2))
    q0 = 1e-3 * (V[:, 0] + V[:, 1])
    dt, steps = 0.02, 2**13
    traj = jl.simulate(dp, q0, jnp.zeros(2), dt=dt, steps=steps)
    M = jl.mass_matrix(dp)(jnp.zeros(2), jnp.zeros(2), 0.0)
    s = np.asarray(traj.q[:-1] @ M @ V)  # modal coordinates, one frequency each
    pad = 16
    for k in range(2):
        x = s[:, k] * np.hanning(steps)
        spec = np.abs(np.fft.rfft(x, pad * steps))
        i = int(np.argmax(spec))
        a, b, c = np.log(spec[i - 1 : i + 2])
        peak = i + 0.5 * (a - c) / (a - 2 * b + c)  # parabolic interpolation of the log spectrum
        omega_fft = 2 * np.pi * peak / (pad * steps * dt)
        assert abs(omega_fft / float(w[k]) - 1) < 2e-5, (k, omega_fft, float(w[k]))


# --- rotating hoop: equilibria and a steady motion -------------------------------------------------------------


def hoop_lagrangian(omega, q, v, t, R=1.0, m=1.0, g=G):
    """Bead on a hoop of radius R spun at ω about its vertical diameter, θ from the bottom:
    L = ½ m R² (θ̇² + ω² sin²θ) + m g R cos θ."""
    return 0.5 * m * R**2 * (v[0] ** 2 + omega**2 * jnp.sin(q[0]) ** 2) + m * g * R * jnp.cos(q[0])


def hoop(omega):
    # a Partial: ω is data, so every ω (and every tracer of it) reuses one compiled computation
    return Partial(hoop_lagrangian, omega)


def test_bead_on_rotating_hoop():
    # off-axis equilibria cos θ₀ = g/(ω² R), where the bead oscillates at Ω = ω sin θ₀; the bottom is unstable
    # for ω² > g/R, with growth rate √(ω² − g/R)
    omega, R = 5.0, 1.0
    theta0 = np.arccos(G / (omega**2 * R))
    eq = jl.equilibria(hoop(omega), jnp.array([[0.2], [1.0], [-1.3], [3.0]]))
    assert eq.q.shape == (4, 1) and eq.converged.shape == (4,)
    assert bool(jnp.all(eq.converged)) and float(jnp.max(eq.residual)) < 1e-13
    np.testing.assert_allclose(eq.q[:, 0], [0.0, theta0, -theta0, np.pi], atol=1e-14)
    w, _ = jl.normal_modes(hoop(omega), eq.q[1])
    np.testing.assert_allclose(w, [omega * np.sin(theta0)], rtol=1e-13)
    w_bottom, _ = jl.normal_modes(hoop(omega), jnp.zeros(1))
    np.testing.assert_allclose(w_bottom, [-np.sqrt(omega**2 - G / R)], rtol=1e-13)


@pytest.mark.slow
def test_grad_and_vmap_through_equilibria_and_modes():
    # dΩ/dω of Ω = ω sin θ₀ = √(ω² − g²/(ω² R²)), through the Newton solve (its implicit derivative)
    def Omega(omega):
        eq = jl.equilibria(hoop(omega), jnp.array([1.0]))
        return jl.normal_modes(hoop(omega), eq.q).frequencies[0]

    closed = lambda w: jnp.sqrt(w**2 - G**2 / w**2)
    np.testing.assert_allclose(jax.grad(Omega)(5.0), jax.grad(closed)(5.0), rtol=1e-10)
    omegas = jnp.array([4.0, 5.0, 6.0])
    np.testing.assert_allclose(jax.vmap(Omega)(omegas), closed(omegas), rtol=1e-12)
    # the equilibrium angle itself: dθ₀/dω of arccos(g/ω²)
    theta = lambda w: jl.equilibria(hoop(w), jnp.array([1.0])).q[0]
    np.testing.assert_allclose(jax.grad(theta)(5.0), jax.grad(lambda w: jnp.arccos(G / w**2))(5.0), rtol=1e-10)


@pytest.mark.slow
def test_grad_jit_vmap_of_normal_modes():
    # frequencies of the general double pendulum against the closed form, differentiated in l₂ and mapped over g
    model = lambda l2, g: systems.catalog()["double_pendulum"](m2=0.8, l2=l2, g=g)
    w2 = lambda l2, g: jl.normal_modes(model(l2, g), jnp.zeros(2)).frequencies ** 2
    closed = lambda l2, g: double_pendulum_omega2(1.0, 0.8, 1.0, l2, g)
    np.testing.assert_allclose(
        jax.grad(lambda l: w2(l, G)[1])(0.6), jax.grad(lambda l: closed(l, G)[1])(0.6), rtol=1e-12
    )
    gs = jnp.array([1.6, 9.81, 24.8])
    np.testing.assert_allclose(jax.vmap(lambda g: w2(0.6, g))(gs), jax.vmap(lambda g: closed(0.6, g))(gs), rtol=1e-13)
    # the constrained twin under jit and jacfwd (the tangent basis is differentiable in the rod lengths)
    twin = lambda l2: systems.catalog()["double_pendulum_cartesian"](m2=0.8, l2=l2)
    q_eq = lambda l2: jnp.array([0.0, -1.0, 0.0, -1.0 - l2])
    wt = jax.jit(lambda l2: jl.normal_modes(twin(l2), q_eq(l2)).frequencies ** 2)
    np.testing.assert_allclose(wt(0.6), closed(0.6, G), rtol=1e-13)
    np.testing.assert_allclose(jax.jacfwd(wt)(0.6), jax.jacfwd(closed)(0.6, G), rtol=1e-10)
    lin = jax.jit(lambda q: jl.linearize(model(0.6, G), q))(jnp.zeros(2))  # a pytree, returned from jit
    assert isinstance(lin, jl.Linearization) and lin.K.shape == (2, 2)


@pytest.mark.slow
def test_equilibria_with_constraints_finds_the_hanging_twin():
    # from a guess off the surface, Newton solves C = 0 together with q̈ = 0: both rods straight down
    twin = systems.catalog()["double_pendulum_cartesian"](l1=1.0, l2=0.5)
    guesses = jnp.array([[0.3, -0.8, 0.2, -1.2], [-0.1, -1.1, 0.1, -1.6]])
    eq = jl.equilibria(twin, guesses)
    assert bool(jnp.all(eq.converged))
    np.testing.assert_allclose(eq.q, np.tile([0.0, -1.0, 0.0, -1.5], (2, 1)), atol=1e-12)


# --- gyroscopic terms --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_conical_pendulum_against_sympy_linearizer():
    # steady precession of the spherical pendulum (θ₀, φ̇ = Ω₀ with Ω₀² = g/(l cos θ₀)): gyroscopic C ≠ 0 and a
    # cyclic φ. The state matrix against SymPy's LagrangesMethod.linearize; the nutation frequency against
    # the closed form ω² = Ω₀² (1 + 3 cos² θ₀)
    m_, l_, th0 = 1.3, 0.9, 0.7
    Om0 = np.sqrt(G / (l_ * np.cos(th0)))
    L = lambda q, v, t: 0.5 * m_ * l_**2 * (v[0] ** 2 + jnp.sin(q[0]) ** 2 * v[1] ** 2) + m_ * G * l_ * jnp.cos(q[0])
    q_eq, v_eq = jnp.array([th0, 0.0]), jnp.array([0.0, Om0])
    M, C, K = jl.linearize(L, q_eq, v_eq)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])

    th, ph = dynamicsymbols("theta phi")
    tt = sp.Symbol("t")
    Ls = sp.Rational(1, 2) * m_ * l_**2 * (
        th.diff(tt) ** 2 + sp.sin(th) ** 2 * ph.diff(tt) ** 2
    ) + m_ * G * l_ * sp.cos(th)
    LM = LagrangesMethod(Ls, [th, ph])
    LM.form_lagranges_equations()
    op = {th: th0, ph: 0.0, th.diff(tt): 0.0, ph.diff(tt): Om0, th.diff(tt, 2): 0.0, ph.diff(tt, 2): 0.0}
    A_sympy, _, _ = LM.linearize(q_ind=[th, ph], qd_ind=[th.diff(tt), ph.diff(tt)], A_and_B=True, op_point=op)
    np.testing.assert_allclose(A, np.array(A_sympy, dtype=float), rtol=1e-12, atol=1e-12)

    # the steady motion itself from a guess: Newton with the pseudo-inverse leaves the cyclic φ where it is
    eq = jl.equilibria(L, jnp.array([0.4, 0.3]), v_eq)
    assert bool(eq.converged)
    np.testing.assert_allclose(eq.q, [th0, 0.3], rtol=1e-13)

    with pytest.raises(ValueError, match="method='quadratic'"):
        jl.normal_modes(L, q_eq, v_eq)
    w, V = jl.normal_modes(L, q_eq, v_eq, method="quadratic")
    assert w.shape == (4,) and V.shape == (2, 4)
    np.testing.assert_allclose(w[-1].real, Om0 * np.sqrt(1 + 3 * np.cos(th0) ** 2), rtol=1e-12)
    np.testing.assert_allclose(w[-1].imag, 0.0, atol=1e-9)
    np.testing.assert_allclose(
        np.sort(np.abs(w.real))[-2:], np.sort(np.abs(np.linalg.eigvals(A).imag))[-2:], rtol=1e-12
    )


def test_charged_particle_in_a_trap_gyroscopic_frequencies():
    # 2D Penning-like trap: L = ½ m v² + (qB/2c)(x ẏ − y ẋ) − ½ k r², frequencies √(ω₀² + ω_c²/4) ± ω_c/2
    m_, k, qB = 1.0, 4.0, 3.0
    L = lambda q, v, t: 0.5 * m_ * v @ v + 0.5 * qB * (q[0] * v[1] - q[1] * v[0]) - 0.5 * k * q @ q
    M, C, K = jl.linearize(L, jnp.zeros(2))
    np.testing.assert_allclose(C, [[0.0, -qB], [qB, 0.0]], atol=1e-15)  # antisymmetric: gyroscopic
    w, _ = jl.normal_modes(L, jnp.zeros(2), method="quadratic")
    wc, w0 = qB / m_, np.sqrt(k / m_)
    expected = np.sqrt(w0**2 + wc**2 / 4) + np.array([-wc / 2, wc / 2])
    np.testing.assert_allclose(w[2:].real, expected, rtol=1e-13)
    np.testing.assert_allclose(w[:2].real, -expected[::-1], rtol=1e-13)


def test_bad_inputs_are_value_errors():
    dp = systems.catalog()["double_pendulum"]()
    with pytest.raises(ValueError, match="shape"):
        jl.linearize(dp, jnp.zeros(3), jnp.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        jl.linearize(dp, jnp.array([jnp.nan, 0.0]))
    with pytest.raises(ValueError, match="method"):
        jl.normal_modes(dp, jnp.zeros(2), method="eig")
    twin = systems.catalog()["double_pendulum_cartesian"]()
    with pytest.raises(ValueError, match="off the constraint surface"):
        jl.linearize(twin, jnp.array([0.0, -0.9, 0.0, -2.0]))
    with pytest.raises(ValueError, match="at rest"):
        jl.linearize(twin, jnp.array([0.0, -1.0, 0.0, -2.0]), jnp.array([0.1, 0.0, 0.1, 0.0]))


# --- Rayleigh dissipation ------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_damped_oscillator_closed_form():
    # m ẍ + b ẋ + k x = 0 from F = ½ b ẋ²: x(t) = e^{−γt}(x₀ cos ω_d t + (γ x₀/ω_d) sin ω_d t), γ = b/2m
    m_, k, b = 1.0, 4.0, 0.6
    L = lambda q, v, t: 0.5 * m_ * v @ v - 0.5 * k * q @ q
    F = Partial(lambda b_, q, v, t: 0.5 * b_ * v @ v, b)
    Q = jl.rayleigh(F)
    assert b in jax.tree_util.tree_leaves(Q)  # the damping coefficient is data, not structure
    traj = jl.simulate(L, jnp.array([1.0]), jnp.zeros(1), dt=1e-3, steps=5000, forces=Q, save_every=50)
    g, wd = b / (2 * m_), np.sqrt(k / m_ - (b / (2 * m_)) ** 2)
    t = np.asarray(traj.t)
    x = np.exp(-g * t) * (np.cos(wd * t) + g / wd * np.sin(wd * t))
    np.testing.assert_allclose(traj.q[:, 0], x, atol=1e-11)
    # linearized: C = b, and the state-space eigenvalues s = −γ ± i ω_d, i.e. ω = ±ω_d + iγ
    _, C, _ = jl.linearize(L, jnp.zeros(1), forces=Q)
    np.testing.assert_allclose(C, [[b]], rtol=1e-15)
    w, _ = jl.normal_modes(L, jnp.zeros(1), forces=Q, method="quadratic")
    np.testing.assert_allclose(w, [-wd + 1j * g, wd + 1j * g], rtol=1e-13)

    # grad through simulate of the damping coefficient against the closed form's derivative
    def x_end(b_):
        Qb = jl.rayleigh(Partial(lambda c, q, v, t: 0.5 * c * v @ v, b_))
        return jl.simulate(L, jnp.array([1.0]), jnp.zeros(1), dt=1e-3, steps=2000, forces=Qb, save_every=2000).q[-1, 0]

    def x_closed(b_):
        g_, wd_ = b_ / (2 * m_), jnp.sqrt(k / m_ - (b_ / (2 * m_)) ** 2)
        return jnp.exp(-2.0 * g_) * (jnp.cos(2.0 * wd_) + g_ / wd_ * jnp.sin(2.0 * wd_))

    np.testing.assert_allclose(jax.grad(x_end)(b), jax.grad(x_closed)(b), rtol=1e-8)


@pytest.mark.slow
def test_power_balance_for_quadratic_dissipation():
    # F = ½ q̇ᵀ B(q) q̇ is homogeneous of degree 2 in q̇, so Q·q̇ = −2F and dE/dt = −2F along the motion
    dp = systems.catalog()["double_pendulum"]()
    B = lambda q: jnp.array([[0.3 + 0.1 * jnp.cos(q[1]), 0.05], [0.05, 0.2]])
    F = lambda q, v, t: 0.5 * v @ B(q) @ v
    E = jl.energy(dp)
    a = jax.jit(jax.vmap(jl.accelerations(dp, forces=jl.rayleigh(F)), in_axes=(0, 0, None)))
    q = jax.random.uniform(jax.random.PRNGKey(0), (16, 2), minval=-2.0, maxval=2.0)
    v = jax.random.normal(jax.random.PRNGKey(1), (16, 2))
    qdd = a(q, v, 0.0)
    dEdt = jax.vmap(lambda q_, v_, a_: jax.jvp(lambda x, y: E(x, y, 0.0), (q_, v_), (v_, a_))[1])(q, v, qdd)
    np.testing.assert_allclose(dEdt, jax.vmap(lambda q_, v_: -2 * F(q_, v_, 0.0))(q, v), rtol=1e-12, atol=1e-14)


def test_outputs_keep_the_input_dtype():
    # float32 in, float32 out (the library never switches precision), with the float32 closed-form frequencies
    dp = systems.catalog()["double_pendulum"]()
    q = jnp.zeros(2, jnp.float32)
    lin = jl.linearize(dp, q)
    assert {x.dtype for x in (lin.M, lin.C, lin.K, lin.basis)} == {jnp.dtype(jnp.float32)}
    w, V = jl.normal_modes(dp, q)
    assert w.dtype == V.dtype == jnp.float32
    np.testing.assert_allclose(w**2, G * (2 + np.array([-1, 1]) * np.sqrt(2)), rtol=1e-6)
    v = jnp.ones(2, jnp.float32)
    assert jl.rayleigh(lambda q, v, t: 0.5 * v @ v)(q, v, 0.0).dtype == jnp.float32
    assert all(x.dtype == jnp.float32 for x in jl.vector_field(dp)(0.0, (q, v), None))
