"""Every catalog system against an independent SymPy derivation of its Euler–Lagrange equations, written here from
the seed's formulas (not by calling the library), plus structural checks on the factories' defaults."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp

import jaxlagrange as jl
from jaxlagrange import systems

RTOL = 1e-10
HALF = sp.Rational(1, 2)


# --- the physics, written symbolically -----------------------------------------------------------------------


def _coords(n):
    return sp.symbols(f"q0:{n}", real=True), sp.symbols(f"v0:{n}", real=True), sp.Symbol("t", real=True)


def _speed2(vel):
    return sum(v**2 for v in vel)


def _point_velocity(point, qs, vs, t):
    """d/dt of a point given as a function of (q, t): ∂x/∂q q̇ + ∂x/∂t."""
    return [sum(sp.diff(c, qi) * vi for qi, vi in zip(qs, vs)) + sp.diff(c, t) for c in point]


def _V_test(x, y, z, t, lib):
    """A non-trivial, time-dependent potential V(x, y, z, t) for the particle systems (SymPy or jnp)."""
    return 0.35 * (x**2 + y**2 + z**2) + 0.3 * x * y * z * (1 + 0.5 * t) + 0.2 * lib.sin(z - t)


def _jax_V(r, t):
    return _V_test(r[0], r[1], r[2], t, jnp)


def sym_free(p):
    # Seed: L = ½ m (ẋ² + ẏ² + ż²) − V(x, y, z, t).
    (x, y, z), vs, t = _coords(3)
    return (x, y, z), vs, t, HALF * p["m"] * _speed2(vs) - _V_test(x, y, z, t, sp), None, None


def sym_cylindrical(p):
    # Seed: L = ½ m (ρ̇² + ρ² θ̇² + ż²) − V(ρ cos θ, ρ sin θ, z, t).
    (rho, th, z), (vr, vt, vz), t = _coords(3)
    L = HALF * p["m"] * (vr**2 + rho**2 * vt**2 + vz**2) - _V_test(rho * sp.cos(th), rho * sp.sin(th), z, t, sp)
    return (rho, th, z), (vr, vt, vz), t, L, None, None


def sym_spherical(p):
    # L = ½ m (ṙ² + r² θ̇² + r² sin²θ φ̇²) − V(r sin θ cos φ, r sin θ sin φ, r cos θ, t).
    (r, th, ph), (vr, vt, vp), t = _coords(3)
    V = _V_test(r * sp.sin(th) * sp.cos(ph), r * sp.sin(th) * sp.sin(ph), r * sp.cos(th), t, sp)
    L = HALF * p["m"] * (vr**2 + r**2 * vt**2 + r**2 * sp.sin(th) ** 2 * vp**2) - V
    return (r, th, ph), (vr, vt, vp), t, L, None, None


def sym_planets(p):
    # Seed: L = Σ_k ½ m_k ṙ_k² + G M m_k / r_k.
    K = len(p["masses"])
    qs, vs, t = _coords(3 * K)
    L = 0
    for k, mk in enumerate(p["masses"]):
        r, v = qs[3 * k : 3 * k + 3], vs[3 * k : 3 * k + 3]
        L += HALF * mk * _speed2(v) + p["G"] * p["M"] * mk / sp.sqrt(_speed2(r))
    return qs, vs, t, L, None, None


def sym_helium(p):
    # Seed: L = ½ m ṙ₁² − qQ/|r₁| + ½ m ṙ₂² − qQ/|r₂| − q²/|r₁ − r₂|.
    qs, vs, t = _coords(6)
    m, q, Q = p["m"], p["q"], p["Q"]
    r1, r2 = qs[:3], qs[3:]
    L = (
        HALF * m * _speed2(vs[:3])
        - q * Q / sp.sqrt(_speed2(r1))
        + HALF * m * _speed2(vs[3:])
        - q * Q / sp.sqrt(_speed2(r2))
        - q**2 / sp.sqrt(_speed2([a - b for a, b in zip(r1, r2)]))
    )
    return qs, vs, t, L, None, None


def sym_plane(p):
    # L = ½ m l² φ̇² + m g l cos φ (seed: φ̈ = −(g/l) sin φ).
    (ph,), (w,), t = _coords(1)
    return (ph,), (w,), t, HALF * p["m"] * p["l"] ** 2 * w**2 + p["m"] * p["g"] * p["l"] * sp.cos(ph), None, None


def sym_damped(p):
    # Plane pendulum plus the generalized force Q = −b φ̇.
    qs, vs, t, L, _, _ = sym_plane(p)
    return qs, vs, t, L, None, [-p["b"] * vs[0]]


def sym_cart_pole(p):
    # Cart m_c at x, bob m_p at (x + l sin φ, −l cos φ); no input (u = None): unforced.
    (x, f), (xd, fd), t = _coords(2)
    mc, mp, l, g = p["mc"], p["mp"], p["l"], p["g"]
    T = HALF * mc * xd**2 + HALF * mp * ((xd + l * sp.cos(f) * fd) ** 2 + (l * sp.sin(f) * fd) ** 2)
    return (x, f), (xd, fd), t, T + mp * g * l * sp.cos(f), None, None


def sym_double(p):
    # Seed: T₁ = ½ m₁ l₁² θ̇₁², T₂ = ½ m₂ [l₁² θ̇₁² + l₂² θ̇₂² + 2 l₁ l₂ cos(θ₁ − θ₂) θ̇₁ θ̇₂],
    # V = −m₁ g l₁ cos θ₁ − m₂ g (l₁ cos θ₁ + l₂ cos θ₂).
    (a, b), (wa, wb), t = _coords(2)
    m1, m2, l1, l2, g = p["m1"], p["m2"], p["l1"], p["l2"], p["g"]
    T1 = HALF * m1 * l1**2 * wa**2
    T2 = HALF * m2 * (l1**2 * wa**2 + l2**2 * wb**2 + 2 * l1 * l2 * sp.cos(a - b) * wa * wb)
    V = -m1 * g * l1 * sp.cos(a) - m2 * g * (l1 * sp.cos(a) + l2 * sp.cos(b))
    return (a, b), (wa, wb), t, T1 + T2 - V, None, None


def sym_sliding(p):
    # Seed: L = ½ (m₁ + m₂) ẋ² + ½ m₂ (2 l ẋ φ̇ cos φ + l² φ̇²) + m₂ g l cos φ.
    (x, ph), (vx, w), t = _coords(2)
    m1, m2, l, g = p["m1"], p["m2"], p["l"], p["g"]
    L = HALF * (m1 + m2) * vx**2 + HALF * m2 * (2 * l * vx * w * sp.cos(ph) + l**2 * w**2) + m2 * g * l * sp.cos(ph)
    return (x, ph), (vx, w), t, L, None, None


def sym_driven(p):
    # Seed: L = ½ (m₁ + m₂) A² ω² sin² ωt + ½ m₂ (−2 l A ω sin ωt φ̇ cos φ + l² φ̇²) + m₂ g l cos φ.
    (ph,), (w,), t = _coords(1)
    m1, m2, l, g, A, om = p["m1"], p["m2"], p["l"], p["g"], p["A"], p["omega"]
    s = sp.sin(om * t)
    L = HALF * (m1 + m2) * A**2 * om**2 * s**2 + HALF * m2 * (-2 * l * A * om * s * w * sp.cos(ph) + l**2 * w**2)
    return (ph,), (w,), t, L + m2 * g * l * sp.cos(ph), None, None


def _uniform_potentials(p, r):
    # Symmetric gauge for uniform fields: φ = −E·r, A = ½ B × r.
    E, B = p["E"], p["B"]
    phi = -sum(e * x for e, x in zip(E, r))
    A = [HALF * (B[1] * r[2] - B[2] * r[1]), HALF * (B[2] * r[0] - B[0] * r[2]), HALF * (B[0] * r[1] - B[1] * r[0])]
    return phi, A


def sym_charged(p):
    # Seed: L = ½ m ṙ² − q φ + (q/c) A·ṙ.
    qs, vs, t = _coords(3)
    phi, A = _uniform_potentials(p, qs)
    L = HALF * p["m"] * _speed2(vs) - p["q"] * phi + p["q"] / p["c"] * sum(a * v for a, v in zip(A, vs))
    return qs, vs, t, L, None, None


def sym_spherical_pendulum(p):
    # Seed's (x, y, z) = l (sin θ cos φ, sin θ sin φ, cos θ), V = m g z: L = ½ m l² (θ̇² + sin²θ φ̇²) − m g l cos θ.
    (th, ph), (wt, wp), t = _coords(2)
    m, l, g = p["m"], p["l"], p["g"]
    return (
        (th, ph),
        (wt, wp),
        t,
        HALF * m * l**2 * (wt**2 + sp.sin(th) ** 2 * wp**2) - m * g * l * sp.cos(th),
        None,
        None,
    )


def sym_chain(p):
    # N masses on rods; bob k at (Σ_{j≤k} l_j sin θ_j, −Σ_{j≤k} l_j cos θ_j): L = Σ ½ m_k v_k² − m_k g y_k.
    N = len(p["m"])
    qs, vs, t = _coords(N)
    L, x, y = 0, 0, 0
    for k in range(N):
        x, y = x + p["l"][k] * sp.sin(qs[k]), y - p["l"][k] * sp.cos(qs[k])
        L += HALF * p["m"][k] * _speed2(_point_velocity([x, y], qs, vs, t)) - p["m"][k] * p["g"] * y
    return qs, vs, t, L, None, None


def sym_plane_cartesian(p):
    # Seed: L = ½ m (ẋ² + ẏ²) − m g y, C = x² + y² − l².
    (x, y), vs, t = _coords(2)
    return (x, y), vs, t, HALF * p["m"] * _speed2(vs) - p["m"] * p["g"] * y, [x**2 + y**2 - p["l"] ** 2], None


def sym_spherical_cartesian(p):
    # Seed: C = x² + y² + z² − l²; L = ½ m ṙ² − m g z.
    (x, y, z), vs, t = _coords(3)
    L = HALF * p["m"] * _speed2(vs) - p["m"] * p["g"] * z
    return (x, y, z), vs, t, L, [x**2 + y**2 + z**2 - p["l"] ** 2], None


def _two_masses(p):
    (x1, y1, x2, y2), (u1, v1, u2, v2), t = _coords(4)
    m1, m2, g = p["m1"], p["m2"], p["g"]
    L = HALF * m1 * (u1**2 + v1**2) + HALF * m2 * (u2**2 + v2**2) - m1 * g * y1 - m2 * g * y2
    return (x1, y1, x2, y2), (u1, v1, u2, v2), t, L


def sym_double_cartesian(p):
    # Seed: x₁² + y₁² = l₁², (x₂ − x₁)² + (y₂ − y₁)² = l₂².
    qs, vs, t, L = _two_masses(p)
    x1, y1, x2, y2 = qs
    C = [x1**2 + y1**2 - p["l1"] ** 2, (x2 - x1) ** 2 + (y2 - y1) ** 2 - p["l2"] ** 2]
    return qs, vs, t, L, C, None


def sym_sliding_cartesian(p):
    # Seed: y₁ = 0 and the rod (x₂ − x₁)² + (y₂ − y₁)² = l².
    qs, vs, t, L = _two_masses(p)
    x1, y1, x2, y2 = qs
    return qs, vs, t, L, [y1, (x2 - x1) ** 2 + (y2 - y1) ** 2 - p["l"] ** 2], None


def sym_driven_cartesian(p):
    # The support held on x₁ = A cos ωt, y₁ = 0, and the rod.
    qs, vs, t, L = _two_masses(p)
    x1, y1, x2, y2 = qs
    C = [x1 - p["A"] * sp.cos(p["omega"] * t), y1, (x2 - x1) ** 2 + (y2 - y1) ** 2 - p["l"] ** 2]
    return qs, vs, t, L, C, None


# Non-default parameters, so that a swapped or ignored parameter would show.
def sym_planar_arm(p):
    # Uniform rods in the x–z plane, angles from the horizontal: T = Σ ½ m |v_c|² + ½ (m l²/12) ω², V = Σ m g z_c,
    # Q = −b q̇.
    (a, b), (wa, wb), t = _coords(2)
    m1, m2, l1, l2, g = p["m1"], p["m2"], p["l1"], p["l2"], p["g"]
    c1 = [l1 / 2 * sp.cos(a), l1 / 2 * sp.sin(a)]
    c2 = [l1 * sp.cos(a) + l2 / 2 * sp.cos(a + b), l1 * sp.sin(a) + l2 / 2 * sp.sin(a + b)]
    v1, v2 = _point_velocity(c1, (a, b), (wa, wb), t), _point_velocity(c2, (a, b), (wa, wb), t)
    T = HALF * m1 * _speed2(v1) + HALF * m1 * l1**2 / 12 * wa**2
    T += HALF * m2 * _speed2(v2) + HALF * m2 * l2**2 / 12 * (wa + wb) ** 2
    return (a, b), (wa, wb), t, T - g * (m1 * c1[1] + m2 * c2[1]), None, [-p["b"] * wa, -p["b"] * wb]


def sym_planar_quadrotor(p):
    # L = ½ m (ẋ² + ż²) + ½ J θ̇² − m g z; thrusts f₁, f₂ along the body z axis at ±d.
    (x, z, th), (vx, vz, w), t = _coords(3)
    m, J, d, g, f1, f2 = p["m"], p["J"], p["d"], p["g"], p["f1"], p["f2"]
    L = HALF * m * (vx**2 + vz**2) + HALF * J * w**2 - m * g * z
    return (x, z, th), (vx, vz, w), t, L, None, [-(f1 + f2) * sp.sin(th), (f1 + f2) * sp.cos(th), d * (f1 - f2)]


def sym_cart_pole_multibody(p):
    # Cart M at x, uniform pole m, l at angle θ from the upright: centre (x + (l/2) sin θ, (l/2) cos θ).
    (x, th), (vx, w), t = _coords(2)
    M, m, l, g = p["M"], p["m"], p["l"], p["g"]
    c = [x + l / 2 * sp.sin(th), l / 2 * sp.cos(th)]
    v = _point_velocity(c, (x, th), (vx, w), t)
    L = HALF * M * vx**2 + HALF * m * _speed2(v) + HALF * m * l**2 / 12 * w**2 - m * g * c[1]
    return (x, th), (vx, w), t, L, None, [p["F"], 0]


CASES = {
    "free_particle": (sym_free, {"m": 1.3}, {"potential": _jax_V}),
    "free_particle_cylindrical": (sym_cylindrical, {"m": 0.8}, {"potential": _jax_V}),
    "free_particle_spherical": (sym_spherical, {"m": 1.7}, {"potential": _jax_V}),
    "planets": (
        sym_planets,
        {"G": 1.2, "M": 0.9, "masses": (1.1, 0.4), "a": (1.0, 2.0), "e": (0.1, 0.3), "inclination": (0.2, 0.5)},
        {},
    ),
    "helium": (sym_helium, {"m": 1.1, "q": -0.9, "Q": 2.2}, {}),
    "plane_pendulum": (sym_plane, {"m": 1.3, "l": 0.7, "g": 9.5}, {}),
    "cart_pole": (sym_cart_pole, {"mc": 1.3, "mp": 0.4, "l": 0.7, "g": 9.6}, {}),
    "damped_pendulum": (sym_damped, {"m": 1.3, "l": 0.7, "g": 9.5, "b": 0.4}, {}),
    "double_pendulum": (sym_double, {"m1": 1.3, "m2": 0.6, "l1": 1.1, "l2": 0.7, "g": 9.7}, {}),
    "sliding_pendulum": (sym_sliding, {"m1": 1.7, "m2": 0.6, "l": 0.8, "g": 9.6}, {}),
    "driven_pendulum": (sym_driven, {"m1": 1.4, "m2": 0.7, "l": 0.9, "g": 9.6, "A": 0.3, "omega": 4.0}, {}),
    "charged_particle": (sym_charged, {"m": 1.2, "q": 0.8, "c": 1.5, "B": (0.3, -0.2, 1.1), "E": (0.2, 0.1, -0.3)}, {}),
    "spherical_pendulum": (sym_spherical_pendulum, {"m": 1.2, "l": 0.9, "g": 9.7}, {}),
    "chain": (sym_chain, {"m": (1.0, 0.7, 1.3), "l": (0.9, 1.1, 0.6), "g": 9.8}, {"N": 3}),
    "plane_pendulum_cartesian": (sym_plane_cartesian, {"m": 1.3, "l": 0.7, "g": 9.5}, {}),
    "spherical_pendulum_cartesian": (sym_spherical_cartesian, {"m": 1.2, "l": 0.9, "g": 9.7}, {}),
    "double_pendulum_cartesian": (sym_double_cartesian, {"m1": 1.3, "m2": 0.6, "l1": 1.1, "l2": 0.7, "g": 9.7}, {}),
    "sliding_pendulum_cartesian": (sym_sliding_cartesian, {"m1": 1.7, "m2": 0.6, "l": 0.8, "g": 9.6}, {}),
    "planar_arm": (sym_planar_arm, {"m1": 1.2, "m2": 0.7, "l1": 0.9, "l2": 0.6, "g": 9.7, "b": 0.2}, {}),
    "planar_quadrotor": (sym_planar_quadrotor, {"m": 0.6, "J": 0.02, "d": 0.25, "g": 9.8, "f1": 3.1, "f2": 2.6}, {}),
    "cart_pole_multibody": (sym_cart_pole_multibody, {"M": 1.3, "m": 0.4, "l": 0.7, "g": 9.7, "F": 0.5}, {}),
    "driven_pendulum_cartesian": (
        sym_driven_cartesian,
        {"m1": 1.4, "m2": 0.7, "l": 0.9, "g": 9.6, "A": 0.3, "omega": 4.0},
        {},
    ),
}
# Velocity-constrained (nonholonomic) systems have their own SymPy and closed-form checks in test_nonholonomic.py,
# and systems with events (impacts) theirs in test_impacts.py.
NAMES = sorted(
    name
    for name, factory in systems.catalog().items()
    if factory().velocity_constraints is None and not factory().events
)
REQUIRED = {
    "free_particle", "free_particle_cylindrical", "free_particle_spherical", "planets", "helium", "plane_pendulum",
    "double_pendulum", "sliding_pendulum", "driven_pendulum", "charged_particle", "spherical_pendulum", "chain",
    "plane_pendulum_cartesian", "spherical_pendulum_cartesian", "double_pendulum_cartesian",
    "sliding_pendulum_cartesian", "driven_pendulum_cartesian",
}  # fmt: skip


def sympy_dynamics(qs, vs, t, L, C, Q):
    """Lambdified ``(M, f, J, b)`` with the EL equations ``M q̈ = f + Jᵀλ`` and ``J q̈ + b = 0`` (``L̃ = L + λC``):
    ``f = ∂L/∂q − (∂²L/∂q̇∂q) q̇ − ∂²L/∂q̇∂t + Q`` and ``b = d/dt(J q̇ + ∂C/∂t) − J q̈``."""
    qv, vv = sp.Matrix(qs), sp.Matrix(vs)
    Lv = sp.Matrix([L]).jacobian(vv).T
    M = Lv.jacobian(vv)
    f = sp.Matrix([L]).jacobian(qv).T - Lv.jacobian(qv) * vv - sp.diff(Lv, t)
    if Q is not None:
        f += sp.Matrix(Q)
    args = (qs, vs, t)
    out = [M, f]
    if C is not None:
        Cm = sp.Matrix(C)
        J = Cm.jacobian(qv)
        Cdot = J * vv + sp.diff(Cm, t)
        out += [J, Cdot.jacobian(qv) * vv + sp.diff(Cdot, t)]
    return sp.lambdify(args, out, "numpy", cse=True)


def reference_solution(fn, q, v, t):
    """``(q̈, λ, M)`` by a dense solve of the (n+m) system ``[[M, −Jᵀ], [J, 0]] [q̈; λ] = [f; −b]``."""
    out = [np.array(x, dtype=float) for x in fn(q, v, t)]
    M, f = out[0], out[1].ravel()
    if len(out) == 2:
        return np.linalg.solve(M, f), None, M
    J, b = out[2], out[3].ravel()
    n, m = J.shape[1], J.shape[0]
    K = np.block([[M, -J.T], [J, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([f, -b]))
    return sol[:n], sol[n:], M


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module")
def comparisons():
    """Relative errors (accelerations, multipliers, mass matrix) of every system at random states."""
    rng = np.random.default_rng(1)
    errors = {}
    for name in NAMES:
        builder, params, extra = CASES[name]
        system = systems.catalog()[name](**params, **extra)
        fn = sympy_dynamics(*builder(params))
        n = system.n
        qs = np.asarray(system.q0) + 0.25 * rng.normal(size=(4, n))
        vs = np.asarray(system.qdot0) + rng.normal(size=(4, n))
        ts = rng.uniform(0.0, 2.0, size=4)
        constrained = system.constraints is not None

        def jax_side(q, v, t, system=system, constrained=constrained):
            lam = jl.multipliers(system)(q, v, t) if constrained else jnp.zeros(0)
            return jl.accelerations(system)(q, v, t), lam, jl.mass_matrix(system)(q, v, t)

        a, lam, M = jax.jit(jax.vmap(jax_side))(qs, vs, ts)
        e = {"acc": 0.0, "lam": 0.0, "M": 0.0}
        for i in range(4):
            a_ref, lam_ref, M_ref = reference_solution(fn, qs[i], vs[i], ts[i])
            e["acc"] = max(e["acc"], _rel(a[i], a_ref))
            e["M"] = max(e["M"], _rel(M[i], M_ref))
            if constrained:
                e["lam"] = max(e["lam"], _rel(lam[i], lam_ref))
        errors[name] = e
    return errors


def test_catalog_covers_the_contract():
    # The contract's systems are all there, under their snake_case names, and each has a SymPy twin here.
    assert REQUIRED <= set(NAMES)
    assert set(NAMES) == set(CASES)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.slow
def test_matches_sympy_euler_lagrange(comparisons, name):
    # EL accelerations, multipliers (L̃ = L + λC) and mass matrix ∂²L/∂q̇² equal SymPy's to 1e-10 relative.
    e = comparisons[name]
    assert e["acc"] <= RTOL and e["lam"] <= RTOL and e["M"] <= RTOL, e


@pytest.mark.slow
def test_report_worst_relative_error(comparisons, capsys):
    # The worst relative error over all systems and quantities, printed for the record.
    worst = max((v, name, k) for name, e in comparisons.items() for k, v in e.items())
    with capsys.disabled():
        print(f"\n[catalog vs SymPy] worst relative error {worst[0]:.2e} ({worst[1]}, {worst[2]})")
    assert worst[0] <= RTOL


@pytest.fixture(scope="module")
def defaults():
    return {name: factory() for name, factory in systems.catalog().items()}


@pytest.mark.parametrize("name", NAMES)
def test_default_system_is_well_formed(defaults, name):
    # Defaults: a named System with finite (n,) state, coordinate names, positions (k, 2|3) and valid links.
    system = defaults[name]
    assert isinstance(system, jl.System) and system.name == name
    n = system.n
    assert system.q0.shape == system.qdot0.shape == (n,) and len(system.coords) == n
    assert len(set(system.coords)) == n
    assert np.all(np.isfinite(system.q0)) and np.all(np.isfinite(system.qdot0))
    assert np.shape(system(system.q0, system.qdot0, 0.0)) == ()
    P = np.asarray(system.positions(system.q0, 0.0))
    assert P.ndim == 2 and P.shape[1] in (2, 3) and np.all(np.isfinite(P))
    for i, j in system.links:
        assert -1 <= i < P.shape[0] and -1 <= j < P.shape[0] and i != j
    # The mass matrix is positive definite at the default state.
    M = jax.jit(jl.mass_matrix(system))(system.q0, system.qdot0, 0.0)
    assert np.linalg.eigvalsh(np.asarray(M))[0] > 0


@pytest.mark.parametrize("name", [n for n in NAMES if n.endswith("_cartesian")])
def test_constrained_defaults_on_the_surface(defaults, name):
    # C(q0, 0) = 0 and dC/dt = J q̇0 + ∂C/∂t = 0 at the default state, to rounding.
    system = defaults[name]
    C = system.constraints
    q, v = system.q0, system.qdot0
    c = np.asarray(C(q, 0.0))
    cdot = np.asarray(jax.jvp(C, (q, jnp.asarray(0.0)), (v, jnp.asarray(1.0)))[1])
    assert c.shape == (system.m,) and system.m >= 1
    assert np.max(np.abs(c)) < 1e-13 and np.max(np.abs(cdot)) < 1e-13


def test_names_unique_and_catalog_fresh():
    # Catalog keys are unique names equal to the systems' own names; catalog() hands out a fresh dict.
    cat = systems.catalog()
    cat.pop("chain")
    assert "chain" in systems.catalog()
    assert len(NAMES) == len(set(NAMES))
    with pytest.raises(ValueError, match="unknown system"):
        systems.make("no_such_system")


# The grid of tests/test_cartesian_twins.py, so that the twins reuse these compiled runs.
GRID = {"dt": 1e-3, "steps": 300, "save_every": 30}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.slow
def test_simulate_runs_with_both_methods(defaults, name):
    # Both integrators run from the defaults, keep constrained motion on C = 0, and agree with each other (explicit
    # RK4 against the implicit variational midpoint scheme) to the latter's O(dt²) accuracy.
    system = defaults[name]
    rk4 = jl.simulate(system, system.q0, system.qdot0, method="rk4", **GRID)
    var = jl.simulate(system, system.q0, system.qdot0, method="variational", **GRID)
    S = GRID["steps"] // GRID["save_every"] + 1
    for traj in (rk4, var):
        assert traj.q.shape == traj.qdot.shape == (S, system.n)
        assert np.all(np.isfinite(traj.q)) and np.all(np.isfinite(traj.qdot))
        if system.constraints is not None:
            assert traj.multipliers.shape == (S, system.m)
            c = jax.vmap(system.constraints)(traj.q, traj.t)
            assert np.max(np.abs(c)) < 1e-10
    assert np.max(np.abs(rk4.q[-1] - rk4.q[0])) > 1e-2  # it moved
    scale = 1.0 + np.max(np.abs(rk4.qdot))
    np.testing.assert_allclose(var.q, rk4.q, rtol=0, atol=2e-6 * scale)
    np.testing.assert_allclose(var.qdot, rk4.qdot, rtol=0, atol=1e-5 * scale)


@pytest.mark.slow
def test_parameters_are_data_not_structure():
    # A new parameter value reuses the compiled function: the params are pytree leaves, not static structure.
    traces = []

    @jax.jit
    def acc_of(L, C, q, v):
        traces.append(1)
        return jl.accelerations(L, C)(q, v, 0.0)

    def acc(system):
        return acc_of(system.lagrangian, system.constraints, system.q0, system.qdot0)

    for make in (
        lambda s: systems.double_pendulum(m1=s, l2=2 * s),
        lambda s: systems.planets(G=s),
        lambda s: systems.charged_particle(q=s, B=(0.0, s, 1.0)),
        lambda s: systems.chain(N=3, m=(1.0, s, 1.0)),
        lambda s: systems.driven_pendulum_cartesian(A=0.1 * s),
    ):
        traces.clear()
        a1, a2 = acc(make(1.0)), acc(make(1.5))
        assert len(traces) == 1 and not np.allclose(a1, a2)


def test_factories_accept_traced_parameters():
    # Factories run inside jax.grad (as a jl.fit model does): ∂E/∂m₂ of the double pendulum's energy equals the
    # closed form ½ (l₁² θ̇₁² + l₂² θ̇₂² + 2 l₁ l₂ cos(θ₁ − θ₂) θ̇₁ θ̇₂) − g (l₁ cos θ₁ + l₂ cos θ₂).
    th, w = (1.1, -0.6), (0.7, -0.4)
    l1, l2, g = 1.2, 0.8, 9.7

    def energy(m2):
        system = systems.double_pendulum(m1=1.0, m2=m2, l1=l1, l2=l2, g=g, theta0=th, thetadot0=w)
        return jl.energy(system)(system.q0, system.qdot0, 0.0)

    dE = jax.jit(jax.grad(energy))(0.9)
    T2 = 0.5 * (l1**2 * w[0] ** 2 + l2**2 * w[1] ** 2 + 2 * l1 * l2 * np.cos(th[0] - th[1]) * w[0] * w[1])
    np.testing.assert_allclose(dE, T2 - g * (l1 * np.cos(th[0]) + l2 * np.cos(th[1])), rtol=1e-13)


@pytest.mark.parametrize(
    "factory, kwargs, match",
    [
        (systems.plane_pendulum, {"l": -1.0}, "l must be positive"),
        (systems.double_pendulum, {"m2": 0.0}, "m2 must be positive"),
        (systems.chain, {"N": 0}, "N must be a positive int"),
        (systems.chain, {"N": 3, "l": (1.0, 1.0)}, "must have 3 values"),
        (systems.planets, {"e": (0.1, 1.2, 0.0)}, "eccentricity"),
        (systems.charged_particle, {"B": (0.0, 1.0)}, "3-vector"),
        (systems.charged_particle, {"potentials": lambda r, t: (0.0, r), "E": (1.0, 0.0, 0.0)}, "not both"),
        (systems.free_particle, {"q0": (1.0, 2.0)}, r"q0 must have shape \(3,\)"),
    ],
)
def test_bad_parameters_raise(factory, kwargs, match):
    # Bad physical parameters are rejected with a ValueError that names them.
    with pytest.raises(ValueError, match=match):
        factory(**kwargs)
