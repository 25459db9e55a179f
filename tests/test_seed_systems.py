"""The seed's examples, checked against the seed's own closed forms and equations of motion."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial
from jaxlagrange.systems import central, em

import jaxlagrange as jl
from jaxlagrange import systems

RNG = np.random.default_rng(7)
TWO_PI = 2.0 * np.pi
# The grid of the catalog's default runs (tests/test_catalog.py): runs of the same system structure reuse their compile.
GRID = {"dt": 1e-3, "steps": 300, "save_every": 30}


# --- particle in curvilinear coordinates ----------------------------------------------------------------------


def V(r, t):
    """A potential with no symmetry: V = ½ k r² + 0.2 x z t + 0.1 sin y (so ∂V/∂θ, ∂V/∂φ ≠ 0)."""
    return 0.35 * jnp.dot(r, r) + 0.2 * r[0] * r[2] * t + 0.1 * jnp.sin(r[1])


gradV = jax.grad(V)
M_PARTICLE = 1.3


def curve(t):
    """An arbitrary smooth Cartesian curve r(t) (not a solution): the EL expressions are then non-zero."""
    return jnp.stack([1.2 * jnp.cos(0.7 * t) + 0.3 * t, 0.9 * jnp.sin(1.1 * t) + 0.4, 0.5 * t**2 - 0.3 * jnp.sin(t)])


def to_cylindrical(r):
    return jnp.stack([jnp.hypot(r[0], r[1]), jnp.arctan2(r[1], r[0]), r[2]])


def to_spherical(r):
    return jnp.stack([jnp.linalg.norm(r), jnp.arccos(r[2] / jnp.linalg.norm(r)), jnp.arctan2(r[1], r[0])])


def curvilinear_state(to_s, r, v, a):
    """(s, ṡ, s̈) of the curve through (r, ṙ, r̈) by the chain rule: ṡ = ∂s/∂r ṙ, s̈ = ∂s/∂r r̈ + ṙᵀ ∂²s/∂r² ṙ."""
    sdot_of = lambda r_, v_: jax.jvp(to_s, (r_,), (v_,))[1]
    s, sdot = jax.jvp(to_s, (r,), (v,))
    sddot = jax.jvp(sdot_of, (r, v), (v, a))[1]
    return s, sdot, sddot


def seed_cylindrical_el(s, sd, sdd, t):
    """Seed: m ρ̈ − m ρ θ̇² + ∂V/∂ρ, m d/dt(ρ² θ̇) + ∂V/∂θ, m z̈ + ∂V/∂z (the seed drops the second m)."""
    rho, th, z = s
    m = M_PARTICLE
    g = gradV(jnp.stack([rho * jnp.cos(th), rho * jnp.sin(th), z]), t)
    dV_drho = g[0] * jnp.cos(th) + g[1] * jnp.sin(th)
    dV_dth = rho * (-g[0] * jnp.sin(th) + g[1] * jnp.cos(th))
    return jnp.stack(
        [
            m * sdd[0] - m * rho * sd[1] ** 2 + dV_drho,
            m * (2 * rho * sd[0] * sd[1] + rho**2 * sdd[1]) + dV_dth,
            m * sdd[2] + g[2],
        ]
    )


def seed_spherical_el(s, sd, sdd, t):
    """The seed's exercise done by hand, L = ½ m (ṙ² + r² θ̇² + r² sin²θ φ̇²) − V:
    m r̈ − m r θ̇² − m r sin²θ φ̇² + ∂V/∂r, m d/dt(r² θ̇) − m r² sin θ cos θ φ̇² + ∂V/∂θ, m d/dt(r² sin²θ φ̇) + ∂V/∂φ."""
    r, th, ph = s
    rd, thd, phd = sd
    m = M_PARTICLE
    st, ct, sp_, cp = jnp.sin(th), jnp.cos(th), jnp.sin(ph), jnp.cos(ph)
    g = gradV(r * jnp.stack([st * cp, st * sp_, ct]), t)
    dV_dr = g @ jnp.stack([st * cp, st * sp_, ct])
    dV_dth = r * (g @ jnp.stack([ct * cp, ct * sp_, -st]))
    dV_dph = r * st * (g @ jnp.stack([-sp_, cp, 0.0]))
    return jnp.stack(
        [
            m * sdd[0] - m * r * thd**2 - m * r * st**2 * phd**2 + dV_dr,
            m * (2 * r * rd * thd + r**2 * sdd[1]) - m * r**2 * st * ct * phd**2 + dV_dth,
            m * (2 * r * rd * st**2 * phd + 2 * r**2 * st * ct * thd * phd + r**2 * st**2 * sdd[2]) + dV_dph,
        ]
    )


@pytest.mark.parametrize(
    "factory, to_s, seed_el",
    [
        (systems.free_particle_cylindrical, to_cylindrical, seed_cylindrical_el),
        (systems.free_particle_spherical, to_spherical, seed_spherical_el),
    ],
)
def test_curvilinear_el_equations(factory, to_s, seed_el):
    # Along an arbitrary Cartesian curve the EL residual of the transformed L equals the seed's EL expressions, and
    # it is the Newton residual m r̈ + ∇V projected on the coordinate directions, (∂r/∂s)ᵀ (m r̈ + ∇V).
    system = factory(m=M_PARTICLE, potential=V)
    res = jl.euler_lagrange_residual(system)

    def both(t):
        one = jnp.ones_like(t)
        r, v = jax.jvp(curve, (t,), (one,))
        a = jax.jvp(lambda t_: jax.jvp(curve, (t_,), (one,))[1], (t,), (one,))[1]
        s, sd, sdd = curvilinear_state(to_s, r, v, a)
        drds = jax.jacfwd(system.positions)(s, t)[0]  # (3, 3): ∂r/∂s
        newton = drds.T @ (M_PARTICLE * a + gradV(r, t))
        return res(s, sd, sdd, t), seed_el(s, sd, sdd, t), newton

    ts = jnp.linspace(0.1, 3.0, 9)
    r_jl, r_seed, r_newton = jax.jit(jax.vmap(both))(ts)
    assert np.max(np.abs(r_seed)) > 0.1  # the curve is not a solution: the check has teeth
    np.testing.assert_allclose(r_jl, r_seed, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(r_jl, r_newton, rtol=1e-11, atol=1e-11)


K_AXES = jnp.array([0.5, 1.3, 0.8])  # anisotropic spring constants: ∂V/∂θ ≠ 0 in cylindrical coordinates


def V_springs(r, t):
    return 0.5 * jnp.dot(K_AXES, r**2)


def test_cylindrical_residual_vanishes_on_a_cartesian_solution():
    # The exact Cartesian solution of m r̈ = −K r (each axis r_i = a_i cos ω_i t + b_i sin ω_i t, ω_i² = K_i/m),
    # rewritten in (ρ, θ, z), satisfies the cylindrical EL equations of the transformed L and the seed's form of them.
    cyl = systems.free_particle_cylindrical(m=M_PARTICLE, potential=V_springs)
    res = jl.euler_lagrange_residual(cyl)
    w = jnp.sqrt(K_AXES / M_PARTICLE)
    a, b = jnp.array([1.0, 0.3, 0.5]), jnp.array([0.2, 0.9, -0.4])

    def one(t):
        r = a * jnp.cos(w * t) + b * jnp.sin(w * t)
        v = w * (-a * jnp.sin(w * t) + b * jnp.cos(w * t))
        s, sd, sdd = curvilinear_state(to_cylindrical, r, v, -(w**2) * r)
        rho, th, _ = s
        # the seed's cylindrical equations with ∂V/∂ρ, ∂V/∂θ by the chain rule through x = ρ cos θ, y = ρ sin θ
        gx, gy, gz = K_AXES * r
        seed = jnp.stack(
            [
                M_PARTICLE * (sdd[0] - rho * sd[1] ** 2) + gx * jnp.cos(th) + gy * jnp.sin(th),
                M_PARTICLE * (2 * rho * sd[0] * sd[1] + rho**2 * sdd[1]) + rho * (gy * jnp.cos(th) - gx * jnp.sin(th)),
                M_PARTICLE * sdd[2] + gz,
            ]
        )
        return res(s, sd, sdd, t), seed, sd

    r_jl, r_seed, sd = jax.jit(jax.vmap(one))(jnp.linspace(0.0, 5.0, 11))
    assert np.min(np.abs(sd[:, 1])) > 0.05  # θ turns: the centrifugal and Coriolis terms are active
    assert np.max(np.abs(r_jl)) < 1e-12 and np.max(np.abs(r_seed)) < 1e-12


# --- double pendulum, sliding and driven supports: the seed's closed forms ------------------------------------


def _states(n, k=8):
    return RNG.uniform(-3, 3, size=(k, n)), RNG.normal(size=(k, n)) * 2, RNG.uniform(0, 3, size=k)


def test_double_pendulum_lagrangian_is_the_seeds():
    # L = T₁ + T₂ − V with the seed's T₁, T₂, V; the seed's printed total has l₁ for l₁² (a typo, visible at l₁ ≠ 1).
    p = {"m1": 1.3, "m2": 0.6, "l1": 1.4, "l2": 0.7, "g": 9.7}
    system = systems.double_pendulum(**p)
    m1, m2, l1, l2, g = p["m1"], p["m2"], p["l1"], p["l2"], p["g"]
    for (a, b), (wa, wb), t in zip(*_states(2)):
        T1 = 0.5 * m1 * l1**2 * wa**2
        T2 = 0.5 * m2 * (l1**2 * wa**2 + l2**2 * wb**2 + 2 * l1 * l2 * np.cos(a - b) * wa * wb)
        V1, V2 = -m1 * g * l1 * np.cos(a), -m2 * g * (l1 * np.cos(a) + l2 * np.cos(b))
        L = float(system(jnp.array([a, b]), jnp.array([wa, wb]), t))
        np.testing.assert_allclose(L, T1 + T2 - V1 - V2, rtol=1e-13, atol=1e-13)
        printed = (
            0.5 * (m1 + m2) * l1 * wa**2
            + 0.5 * m2 * l2**2 * wb**2
            + m2 * l1 * l2 * np.cos(a - b) * wa * wb
            + (m1 + m2) * g * l1 * np.cos(a)
            + m2 * g * l2 * np.cos(b)
        )
        assert abs(wa) < 1e-3 or abs(L - printed) > 1e-6


@pytest.mark.parametrize("name", ["double_pendulum", "sliding_pendulum", "driven_pendulum", "chain"])
def test_positions_carry_the_kinetic_energy(name):
    # With y up, L = Σ ½ m_k |ṗ_k|² − m_k g y_k over the drawn points: the drawing map and L describe the same
    # bodies. For the driven support the support's ½ m₁ ẋ² is the seed's ½ (m₁ + m₂) A² ω² sin² ωt less the bob's share.
    system = systems.catalog()[name]()
    p = system.params
    masses = jnp.asarray(p["m"] if name == "chain" else (p["m1"], p["m2"]))
    for q, v, t in zip(*_states(system.n, 4)):
        q, v, t = jnp.asarray(q), jnp.asarray(v), jnp.asarray(t)
        _, pdot = jax.jvp(system.positions, (q, t), (v, jnp.ones_like(t)))
        T = 0.5 * jnp.sum(masses * jnp.sum(pdot**2, axis=-1))
        V = p["g"] * jnp.sum(masses * system.positions(q, t)[:, 1])
        np.testing.assert_allclose(float(system(q, v, t)), float(T - V), rtol=1e-12, atol=1e-12)


def sliding_el_seed(p, q, v, a, sign_g):
    """Seed: (m₁ + m₂) ẍ + d/dt(m₂ l φ̇ cos φ) and m₂ l² φ̈ + d/dt(m₂ l ẋ cos φ) + m₂ l (ẋ φ̇ + sign_g·g) sin φ.
    The seed prints sign_g = −1; the correct sign is +1."""
    m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
    phi, xd, phid, xdd, phidd = q[1], v[0], v[1], a[0], a[1]
    e1 = (m1 + m2) * xdd + m2 * l * (phidd * np.cos(phi) - phid**2 * np.sin(phi))
    e2 = m2 * l**2 * phidd + m2 * l * (xdd * np.cos(phi) - xd * phid * np.sin(phi))
    e2 += m2 * l * (xd * phid + sign_g * g) * np.sin(phi)
    return np.stack([e1, e2])


def test_sliding_pendulum_seed_lagrangian_el_and_momentum():
    # L is the seed's closed form; the seed's EL equations (with the sign of g fixed) hold along a simulated
    # trajectory; the seed's constant of motion (m₁ + m₂) ẋ + m₂ l φ̇ cos φ is conserved.
    p = {"m1": 1.7, "m2": 0.6, "l": 0.8, "g": 9.6}
    system = systems.sliding_pendulum(**p, xdot0=0.4, phidot0=-1.0)
    m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
    for (x, ph), (xd, phd), t in zip(*_states(2)):
        seed = 0.5 * (m1 + m2) * xd**2 + 0.5 * m2 * (2 * l * xd * phd * np.cos(ph) + l**2 * phd**2)
        seed += m2 * g * l * np.cos(ph)
        np.testing.assert_allclose(float(system(jnp.array([x, ph]), jnp.array([xd, phd]), t)), seed, rtol=1e-13)

    traj = jl.simulate(system, system.q0, system.qdot0, **GRID)
    q, v = np.asarray(traj.q), np.asarray(traj.qdot)
    P = (m1 + m2) * v[:, 0] + m2 * l * v[:, 1] * np.cos(q[:, 1])
    assert np.ptp(q[:, 1]) > 0.3 and np.max(np.abs(P - P[0])) < 1e-11 * max(1.0, abs(P[0]))
    a = np.asarray(jax.jit(jax.vmap(jl.accelerations(system)))(traj.q, traj.qdot, traj.t))
    res = sliding_el_seed(p, q.T, v.T, a.T, +1.0)
    printed = sliding_el_seed(p, q.T, v.T, a.T, -1.0)
    assert np.max(np.abs(res)) < 1e-11 * m2 * l * g and np.max(np.abs(printed)) > 1.0


def driven_el_seed(p, phi, phid, phidd, t, sign_g):
    """Seed: m₂ [l² φ̈ − d/dt(A l ω sin ωt cos φ) − l (A ω sin ωt φ̇ + sign_g·g) sin φ]; printed sign_g = +1,
    correct −1 (then it reads φ̈ = (A ω²/l) cos ωt cos φ − (g/l) sin φ)."""
    m2, l, g, A, w = p["m2"], p["l"], p["g"], p["A"], p["omega"]
    ddt = A * l * w * (w * np.cos(w * t) * np.cos(phi) - np.sin(w * t) * np.sin(phi) * phid)
    return m2 * (l**2 * phidd - ddt - l * (A * w * np.sin(w * t) * phid + sign_g * g) * np.sin(phi))


def test_driven_pendulum_seed_lagrangian_and_el_along_trajectory():
    # L is the seed's (explicitly t-dependent) closed form; its EL equation holds along a simulated trajectory, both
    # with the engine's q̈ and with central-difference q̈; the seed's printed sign of g does not.
    p = {"m1": 1.4, "m2": 0.7, "l": 0.9, "g": 9.6, "A": 0.3, "omega": 4.0}
    system = systems.driven_pendulum(**p)
    m1, m2, l, g, A, w = (p[k] for k in ("m1", "m2", "l", "g", "A", "omega"))
    for (ph,), (phd,), t in zip(*_states(1)):
        s = np.sin(w * t)
        seed = 0.5 * (m1 + m2) * A**2 * w**2 * s**2 + 0.5 * m2 * (-2 * l * A * w * s * phd * np.cos(ph) + l**2 * phd**2)
        seed += m2 * g * l * np.cos(ph)
        np.testing.assert_allclose(float(system(jnp.array([ph]), jnp.array([phd]), t)), seed, rtol=1e-13)

    dt = 1e-3
    traj = jl.simulate(system, system.q0, system.qdot0, dt=dt, steps=800)
    phi, phid, t = np.asarray(traj.q[:, 0]), np.asarray(traj.qdot[:, 0]), np.asarray(traj.t)
    acc = np.asarray(jax.jit(jax.vmap(jl.accelerations(system)))(traj.q, traj.qdot, traj.t))[:, 0]
    scale = m2 * l * g
    assert np.max(np.abs(driven_el_seed(p, phi, phid, acc, t, -1.0))) < 1e-11 * scale
    fd = (phid[2:] - phid[:-2]) / (2 * dt)
    res_fd = driven_el_seed(p, phi[1:-1], phid[1:-1], fd, t[1:-1], -1.0)
    assert np.max(np.abs(res_fd)) < 1e-5 * scale
    assert np.max(np.abs(driven_el_seed(p, phi, phid, acc, t, +1.0))) > 0.1 * scale


# --- charged particle -----------------------------------------------------------------------------------------


Q_CHARGE, M_CHARGE, C_LIGHT = 0.8, 1.2, 1.5


def nonuniform_potentials(r, t):
    """φ, A with a non-uniform, time-dependent field (∇ × A ≠ const, ∂A/∂t ≠ 0)."""
    x, y, z = r
    phi = 0.3 * x * y - 0.2 * z**2 * jnp.cos(t) + 0.1 * x
    A = jnp.stack([-0.5 * y * (1 + 0.2 * z), 0.5 * x + 0.1 * jnp.sin(t) * z**2, 0.3 * x * y * t])
    return phi, A


def fields(r, t):
    """E = −∇φ − (1/c) ∂A/∂t and B = ∇ × A, by autodiff of the potentials."""
    phi_of = lambda r_, t_: nonuniform_potentials(r_, t_)[0]
    A_of = lambda r_, t_: nonuniform_potentials(r_, t_)[1]
    dA = jax.jacfwd(A_of)(r, t)  # dA[i, j] = ∂A_i/∂x_j
    E = -jax.grad(phi_of)(r, t) - jax.jacfwd(A_of, argnums=1)(r, t) / C_LIGHT
    B = jnp.stack([dA[2, 1] - dA[1, 2], dA[0, 2] - dA[2, 0], dA[1, 0] - dA[0, 1]])
    return E, B


def Lam(r, t):
    """A non-trivial gauge function Λ(r, t)."""
    x, y, z = r
    return 0.3 * jnp.sin(x) * y + 0.2 * z * t**2 + 0.1 * x * y * z * jnp.cos(t)


@pytest.fixture(scope="module")
def charged_pair():
    system = systems.charged_particle(m=M_CHARGE, q=Q_CHARGE, c=C_LIGHT, potentials=nonuniform_potentials)
    return system, em.gauge_transform(system, Lam)


def test_charged_particle_lorentz_force(charged_pair):
    # EL accelerations equal the Lorentz force (q E + (q/c) v × B)/m for a non-uniform, time-dependent field, and the
    # gauge-transformed Lagrangian gives the same accelerations while L' − L = (q/c)(∂Λ/∂t + ∇Λ·v).
    system, gauged = charged_pair
    r, v, t = RNG.normal(size=(8, 3)), RNG.normal(size=(8, 3)), RNG.uniform(0, 3, size=8)

    def one(r, v, t):
        E, B = fields(r, t)
        lorentz = (Q_CHARGE * E + Q_CHARGE / C_LIGHT * jnp.cross(v, B)) / M_CHARGE
        dLam = jax.grad(Lam, argnums=1)(r, t) + jax.grad(Lam)(r, t) @ v
        return (
            jl.accelerations(system)(r, v, t),
            jl.accelerations(gauged)(r, v, t),
            lorentz,
            gauged(r, v, t) - system(r, v, t),
            Q_CHARGE / C_LIGHT * dLam,
            jnp.linalg.norm(B),
        )

    a, a_gauged, lorentz, dL, dL_ref, Bn = jax.jit(jax.vmap(one))(r, v, t)
    assert np.min(Bn) > 0.1
    np.testing.assert_allclose(a, lorentz, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(a_gauged - a)) <= 1e-10 * np.max(np.abs(a))
    assert np.max(np.abs(dL_ref)) > 0.1
    np.testing.assert_allclose(dL, dL_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_gauge_transform_leaves_the_trajectory(charged_pair):
    # The same simulated trajectory (≤ 1e-10) from L and from the gauge-transformed L'; the gauge parameter of the
    # factory and the gauge_transform helper agree.
    system, gauged = charged_pair
    via_param = systems.charged_particle(m=M_CHARGE, q=Q_CHARGE, c=C_LIGHT, potentials=nonuniform_potentials, gauge=Lam)
    q0, v0 = jnp.array([[0.3, -0.5, 0.8], [1.0, 0.2, -0.4]]), jnp.array([[0.4, 0.9, -0.2], [-0.6, 0.1, 0.5]])
    ta = jl.simulate(system, q0, v0, dt=1e-3, steps=300, save_every=30)
    tb = jl.simulate(gauged, q0, v0, dt=1e-3, steps=300, save_every=30)
    assert np.max(np.abs(ta.q[:, -1] - q0)) > 0.1
    np.testing.assert_allclose(tb.q, ta.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(tb.qdot, ta.qdot, rtol=0, atol=1e-10)
    x, v, t = q0[0], v0[0], 0.7
    np.testing.assert_allclose(via_param(x, v, t), gauged(x, v, t), rtol=1e-14)


def test_landau_gauge_momentum():
    # Λ = −½ B x y turns the symmetric gauge A = ½ B × r of B ẑ into the Landau gauge A = (−B y, 0, 0), seen in the
    # canonical momentum p = m v + (q/c) A.
    Bz = 1.7
    system = systems.charged_particle(m=M_CHARGE, q=Q_CHARGE, c=C_LIGHT, B=(0.0, 0.0, Bz), E=(0.0, 0.0, 0.0))
    landau = em.gauge_transform(system, Partial(lambda B, r, t: -0.5 * B * r[0] * r[1], Bz))
    r, v = jnp.array([0.4, -1.3, 0.2]), jnp.array([0.5, 0.7, -0.1])
    p = jl.momenta(landau)(r, v, 0.0)
    np.testing.assert_allclose(p, M_CHARGE * v + Q_CHARGE / C_LIGHT * jnp.array([-Bz * r[1], 0.0, 0.0]), rtol=1e-14)


def test_cyclotron_orbit_radius_and_period():
    # In uniform B ẑ (E = 0) the orbit is a helix of radius m v⊥ c/(qB) about r₀ + (mc/(qB²)) v₀ × B, period
    # 2π m c/(qB), with v_z constant. B is chosen to make the period 0.3, the length of the run.
    m, q, c, T = 1.3, 0.65, 1.0, 0.3
    B = TWO_PI * m * c / (q * T)
    system = systems.charged_particle(m=m, q=q, c=c, B=(0.0, 0.0, B), E=(0.0, 0.0, 0.0))
    r0, v0 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.5, 0.3])
    traj = jl.simulate(system, r0, v0, **GRID)
    R = m * 1.5 * c / (q * B)
    center = r0 + m * c / (q * B**2) * np.cross(v0, [0.0, 0.0, B])
    rq = np.asarray(traj.q)
    half = int(np.argmin(np.abs(np.asarray(traj.t) - T / 2)))
    np.testing.assert_allclose(np.hypot(rq[:, 0] - center[0], rq[:, 1] - center[1]), R, rtol=1e-9)
    np.testing.assert_allclose(rq[:, 2], 0.3 * np.asarray(traj.t), atol=1e-12)
    np.testing.assert_allclose(rq[-1, :2], r0[:2], atol=1e-7 * R)  # back after one period (RK4 phase error ~ 1e-8 R)
    np.testing.assert_allclose(rq[half, :2], 2 * center[:2] - r0[:2], atol=1e-7 * R)  # opposite side at T/2


# --- planets and helium ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_kepler_orbits_conserve_and_obey_third_law():
    # Each planet conserves E_k = ½ m v² − GMm/r and L_k = m r × v; its period is 2π √(a³/GM), and at half a
    # period it is at aphelion a(1 + e). GM = 4π² and a_k = T_k^{2/3} put the periods 0.5, 1, 1.5 on the grid.
    GM, periods, e = 4 * np.pi**2, np.array([0.5, 1.0, 1.5]), (0.1, 0.3, 0.5)
    a = periods ** (2 / 3)
    masses = (1.0, 0.3, 2.0)
    system = systems.planets(G=1.0, M=GM, masses=masses, a=tuple(a), e=e, inclination=(0.0, 0.4, 1.0))
    traj = jl.simulate(system, system.q0, system.qdot0, dt=1e-3, steps=1500, save_every=50)
    q = np.asarray(traj.q).reshape(-1, 3, 3)
    v = np.asarray(traj.qdot).reshape(-1, 3, 3)
    m = np.asarray(masses)[None, :, None]
    E = np.sum(0.5 * m * v**2, axis=-1) - GM * m[..., 0] / np.linalg.norm(q, axis=-1)
    Lmom = m * np.cross(q, v)
    np.testing.assert_allclose(E, np.broadcast_to(E[0], E.shape), rtol=1e-9)
    np.testing.assert_allclose(Lmom, np.broadcast_to(Lmom[0], Lmom.shape), rtol=1e-9, atol=1e-9)
    H = np.asarray(jax.jit(jax.vmap(jl.energy(system)))(traj.q, traj.qdot, traj.t))
    np.testing.assert_allclose(H, E.sum(axis=1), rtol=1e-12)
    for k, T in enumerate(periods):
        i = round(T / 0.05)
        np.testing.assert_allclose(q[i, k], q[0, k], atol=1e-6 * a[k])
        np.testing.assert_allclose(np.linalg.norm(q[i // 2, k]), a[k] * (1 + e[k]), rtol=1e-6)


def helium_energy(p, q, v):
    """Seed: E = ½ m ṙ₁² + ½ m ṙ₂² + qQ/|r₁| + qQ/|r₂| + q²/|r₁ − r₂|."""
    r1, r2, v1, v2 = q[..., :3], q[..., 3:], v[..., :3], v[..., 3:]
    n = lambda x: np.linalg.norm(x, axis=-1)
    kin = 0.5 * p["m"] * (np.sum(v1**2, -1) + np.sum(v2**2, -1))
    return kin + p["q"] * p["Q"] * (1 / n(r1) + 1 / n(r2)) + p["q"] ** 2 / n(r1 - r2)


@pytest.mark.slow
def test_helium_energy_and_coupling():
    # Total energy (the seed's T + V) is conserved along a simulated orbit; the coupling shifts each electron's
    # acceleration by exactly the Coulomb repulsion ±q² (r₁ − r₂)/|r₁ − r₂|³ / m.
    p = {"m": 1.1, "q": -0.9, "Q": 2.2}
    system = systems.helium(**p)
    traj = jl.simulate(system, system.q0, system.qdot0, **GRID)
    E = helium_energy(p, np.asarray(traj.q), np.asarray(traj.qdot))
    np.testing.assert_allclose(E, E[0], rtol=1e-10)
    np.testing.assert_allclose(jax.jit(jax.vmap(jl.energy(system)))(traj.q, traj.qdot, traj.t), E, rtol=1e-12)

    pp = dict(p)
    uncoupled = jl.compose([Partial(central.electron_lagrangian, pp), Partial(central.electron_lagrangian, pp)], (3, 3))
    q, v = RNG.normal(size=(6, 6)), RNG.normal(size=(6, 6))

    def diff(q, v):
        return jl.accelerations(system)(q, v, 0.0) - jl.accelerations(uncoupled)(q, v, 0.0)

    d = np.asarray(jax.jit(jax.vmap(diff))(q, v))
    r12 = q[:, :3] - q[:, 3:]
    F1 = p["q"] ** 2 * r12 / np.linalg.norm(r12, axis=-1, keepdims=True) ** 3
    np.testing.assert_allclose(d, np.concatenate([F1, -F1], axis=-1) / p["m"], rtol=1e-11, atol=1e-12)
