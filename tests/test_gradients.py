"""Differentiating through ``jl.simulate``: reverse and forward mode against central finite differences, both
integrators, constrained runs, ``t0``, vmap/grad commutation, checkpointing invariance and its memory bound."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.tree_util import Partial

import jaxlagrange as jl

pytestmark = pytest.mark.timeout(300)

METHODS = ["rk4", "variational"]


def driven_double_pendulum(p, q, v, t):
    # double pendulum by angles plus a drive torque A cos(ωt) on the first angle, so L depends on t explicitly
    m1, m2, l1, l2, g, A, w = (p[k] for k in ("m1", "m2", "l1", "l2", "g", "A", "w"))
    return (
        0.5 * (m1 + m2) * l1**2 * v[0] ** 2
        + 0.5 * m2 * l2**2 * v[1] ** 2
        + m2 * l1 * l2 * jnp.cos(q[0] - q[1]) * v[0] * v[1]
        + (m1 + m2) * g * l1 * jnp.cos(q[0])
        + m2 * g * l2 * jnp.cos(q[1])
        + A * jnp.cos(w * t) * q[0]
    )


P_DP = {"m1": 1.0, "m2": 1.3, "l1": 0.9, "l2": 1.1, "g": 9.81, "A": 0.5, "w": 2.0}
Q0_DP = jnp.array([1.1, -0.7])
V0_DP = jnp.array([0.0, 0.0])  # from rest: gradients must stay finite at zero velocity
STEPS = 300  # ≥ 256, so the default checkpointing is what gets differentiated


def dp_loss(method, p, q0, v0, t0):
    tr = jl.simulate(
        Partial(driven_double_pendulum, p), q0, v0, dt=0.01, steps=STEPS, t0=t0, method=method, save_every=STEPS
    )
    q, v = tr.q[-1], tr.qdot[-1]
    return jnp.sum(jnp.sin(q)) + 0.1 * jnp.dot(v, v)


def cartesian_pendulum(p, q, v, t):
    # plane pendulum in Cartesian coordinates (x, y), y up, with a horizontal drive force A cos(ωt)
    return 0.5 * p["m"] * jnp.dot(v, v) - p["m"] * p["g"] * q[1] + p["A"] * jnp.cos(p["w"] * t) * q[0]


def rod(p, q, t):
    return jnp.array([q[0] ** 2 + q[1] ** 2 - p["l"] ** 2])


P_CP = {"m": 0.7, "g": 9.81, "l": 1.2, "A": 0.3, "w": 1.5, "theta0": 0.8, "omega0": 0.5}


def cp_loss(method, p, t0):
    # the initial state is on the circle for every parameter value: q0 = ℓ (sin θ0, −cos θ0), q̇0 = ℓ ω0 (cos θ0, sin θ0)
    th, om, length = p["theta0"], p["omega0"], p["l"]
    q0 = length * jnp.array([jnp.sin(th), -jnp.cos(th)])
    v0 = length * om * jnp.array([jnp.cos(th), jnp.sin(th)])
    tr = jl.simulate(
        Partial(cartesian_pendulum, p),
        q0,
        v0,
        dt=0.01,
        steps=STEPS,
        t0=t0,
        method=method,
        constraints=Partial(rod, p),
        save_every=STEPS,
    )
    q, v = tr.q[-1], tr.qdot[-1]
    return q[0] + 0.3 * q[1] + 0.2 * v[0] - 0.1 * v[1]


def central_difference(f, x, h):
    """Fourth-order central difference ``(8(f(x+h) − f(x−h)) − (f(x+2h) − f(x−2h))) / 12h``."""
    return (8 * (f(x + h) - f(x - h)) - (f(x + 2 * h) - f(x - 2 * h))) / (12 * h)


def fd_gradient(f, args, h=1e-4):
    """Finite-difference gradient of scalar ``f(*args)`` with respect to every leaf of every argument."""
    flat, treedef = jax.tree_util.tree_flatten(args)
    out = []
    for i, leaf in enumerate(flat):
        leaf = np.asarray(leaf, dtype=float)
        g = np.zeros(leaf.shape)
        for j in np.ndindex(leaf.shape):
            step = h * max(1.0, abs(float(leaf[j])))

            def f_of(s, i=i, j=j, leaf=leaf):
                new = list(flat)
                x = np.array(leaf)
                x[j] = s
                new[i] = jnp.asarray(x)
                return float(f(*jax.tree_util.tree_unflatten(treedef, new)))

            g[j] = central_difference(f_of, float(leaf[j]), step)
        out.append(g)
    return jax.tree_util.tree_unflatten(treedef, out)


def assert_close_rel(ad, fd, rtol):
    for a, b in zip(jax.tree_util.tree_leaves(ad), jax.tree_util.tree_leaves(fd)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.all(np.isfinite(a))
        scale = max(np.max(np.abs(b)), 1e-3)
        assert np.max(np.abs(a - b)) <= rtol * scale, (a, b)


@pytest.fixture(scope="module")
def dp_functions():
    return {
        m: (jax.jit(Partial(dp_loss, m)), jax.jit(jax.grad(Partial(dp_loss, m), argnums=(0, 1, 2, 3)))) for m in METHODS
    }


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.slow
def test_grad_params_state_t0_match_finite_differences(method, dp_functions):
    # reverse mode through the integrator = derivative of the discrete flow, as central differences see it
    f, g = dp_functions[method]
    args = (P_DP, Q0_DP, V0_DP, jnp.asarray(0.3))
    ad = g(*args)
    fd = fd_gradient(f, args)
    assert_close_rel(ad, fd, 1e-6)
    assert abs(float(ad[3])) > 1e-3  # the drive makes the final state depend on t0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.slow
def test_grad_constrained_matches_finite_differences(method):
    # the multiplier-constrained Cartesian pendulum: parameters of L, of the constraint, of the initial state, and t0
    f = jax.jit(Partial(cp_loss, method))
    g = jax.jit(jax.grad(Partial(cp_loss, method), argnums=(0, 1)))
    args = (P_CP, jnp.asarray(0.2))
    assert_close_rel(g(*args), fd_gradient(f, args), 1e-6)


@pytest.mark.slow
def test_forward_mode_matches_finite_differences_and_reverse_mode(dp_functions):
    # jvp along a direction = the directional finite difference, and ⟨grad, u⟩ (reverse) = jvp (forward)
    f, g = dp_functions["rk4"]
    args = (P_DP, Q0_DP, V0_DP, jnp.asarray(0.3))
    rng = np.random.default_rng(0)
    u = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.standard_normal(np.shape(x))), args)
    _, jvp = jax.jit(lambda a, u: jax.jvp(f, a, u))(args, u)
    fd = central_difference(lambda s: float(f(*jax.tree_util.tree_map(lambda a, b: a + s * b, args, u))), 0.0, 1e-4)
    rev = sum(float(jnp.sum(a * b)) for a, b in zip(jax.tree_util.tree_leaves(g(*args)), jax.tree_util.tree_leaves(u)))
    assert abs(float(jvp) - fd) <= 1e-6 * abs(fd)
    assert abs(float(jvp) - rev) <= 1e-10 * abs(rev)


@pytest.mark.slow
def test_forward_mode_constrained_variational():
    # jacfwd through the constrained variational integrator equals finite differences in the initial angle
    f = jax.jit(Partial(cp_loss, "variational"))

    def of_theta(th):
        return f({**P_CP, "theta0": th}, jnp.asarray(0.2))

    d_fwd = float(jax.jit(jax.jacfwd(of_theta))(jnp.asarray(P_CP["theta0"])))
    fd = central_difference(lambda s: float(of_theta(jnp.asarray(s))), P_CP["theta0"], 1e-4)
    assert abs(d_fwd - fd) <= 1e-6 * abs(fd)


def anharmonic(p, q, v, t):
    # a quartic oscillator, cheap to compile
    return 0.5 * jnp.dot(v, v) - 0.5 * p * jnp.dot(q, q) - 0.25 * jnp.sum(q**4)


@pytest.mark.slow
def test_vmap_of_grad_equals_grad_of_vmap():
    # per-sample gradients by vmap(grad) equal the gradient of the summed batch loss, grad(sum ∘ vmap)
    def loss(k, q0):
        tr = jl.simulate(Partial(anharmonic, k), q0, jnp.zeros(2), dt=0.01, steps=50, save_every=50)
        return jnp.sum(tr.q[-1] ** 2)

    ks = jnp.array([0.8, 1.0, 1.4])
    q0s = jnp.array([[1.0, -0.5], [0.3, 0.2], [2.0, 1.0]])
    a = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1))))(ks, q0s)
    b = jax.jit(jax.grad(lambda k, q: jnp.sum(jax.vmap(loss)(k, q)), argnums=(0, 1)))(ks, q0s)
    for x, y in zip(a, b):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-14)


@pytest.mark.slow
@pytest.mark.parametrize("save_every", [1, 293])
def test_checkpointing_changes_memory_not_gradients(save_every):
    # checkpointed reverse mode recomputes the same forward pass: gradients agree to rounding for every plan
    def loss(p, q0, checkpoint):
        tr = jl.simulate(
            Partial(anharmonic, p), q0, jnp.zeros(2), dt=0.01, steps=293, save_every=save_every, checkpoint=checkpoint
        )
        return jnp.sum(tr.q**2) + jnp.sum(tr.qdot[..., -1, :])

    args = (jnp.asarray(1.3), jnp.array([0.5, -1.0]))
    ref = jax.grad(loss, argnums=(0, 1))(*args, False)
    # 293 steps is prime, so both plans leave a remainder: √293 → segments of 17 steps, and segments of 7
    for ck in (None, 7):
        got = jax.grad(loss, argnums=(0, 1))(*args, ck)
        for x, y in zip(got, ref):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-13)


def test_checkpoint_option_rejects_bad_values():
    with pytest.raises(ValueError, match="checkpoint"):
        jl.simulate(Partial(anharmonic, 1.0), jnp.ones(2), jnp.zeros(2), dt=0.01, steps=10, checkpoint=-3)


MEMORY_CHILD = textwrap.dedent(
    """
    import json, resource, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import jaxlagrange as jl

    steps, batch, ckpt = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "auto"

    def L(p, q, v, t):  # double pendulum by angles
        m1, m2, l1, l2, g = p
        return (0.5 * (m1 + m2) * l1**2 * v[0] ** 2 + 0.5 * m2 * l2**2 * v[1] ** 2
                + m2 * l1 * l2 * jnp.cos(q[0] - q[1]) * v[0] * v[1]
                + (m1 + m2) * g * l1 * jnp.cos(q[0]) + m2 * g * l2 * jnp.cos(q[1]))

    def loss(p, q0, v0):
        tr = jl.simulate(jax.tree_util.Partial(L, p), q0, v0, dt=1e-3, steps=steps, save_every=steps,
                         checkpoint=None if ckpt else False)
        return jnp.sum(tr.q[:, -1] ** 2) + jnp.sum(tr.qdot[:, -1] ** 2)

    q0 = jnp.stack([jnp.linspace(0.5, 2.0, batch), jnp.linspace(-1.0, 1.0, batch)], -1)
    args = (jnp.array([1.0, 1.0, 1.0, 1.0, 9.81]), q0, jnp.zeros_like(q0))
    compiled = jax.jit(jax.grad(loss)).lower(*args).compile()
    temp = compiled.memory_analysis().temp_size_in_bytes / 2**20  # XLA's own account of the scratch buffers
    g = compiled(*args)
    g.block_until_ready()  # dispatch is asynchronous: read the peak after the computation
    # Linux carries ru_maxrss across fork/exec from the parent (a big pytest process), so prefer the peak of this
    # process's own address space, VmHWM, where /proc has it
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    try:
        with open("/proc/self/status") as f:
            peak = next(int(l.split()[1]) / 1024 for l in f if l.startswith("VmHWM:"))
    except (OSError, StopIteration):
        pass
    print(json.dumps({"peak_mb": peak, "temp_mb": temp, "finite": bool(jnp.all(jnp.isfinite(g)))}))
    """
)


@pytest.mark.slow
def test_reverse_mode_memory_is_bounded_by_checkpointing():
    # peak RSS of grad(final-state loss): flat in the step count with checkpointing, growing ∝ steps without it
    batch = 16
    runs = {"auto_1e3": (1000, "auto"), "auto_3e4": (30000, "auto"), "off_1e4": (10000, "off")}
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=false"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # each child compiles its own program: the peak includes the compile
    procs = {
        k: subprocess.Popen(
            [sys.executable, "-c", MEMORY_CHILD, str(s), str(batch), c],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for k, (s, c) in runs.items()
    }
    res = {}
    for k, p in procs.items():
        out, err = p.communicate(timeout=240)
        assert p.returncode == 0, err
        res[k] = json.loads(out.strip().splitlines()[-1])
        assert res[k]["finite"]
    base = res["auto_1e3"]["peak_mb"]
    # without checkpointing, 10⁴ steps store ~1.7 KB per pendulum and step: the measurement must see it
    assert res["off_1e4"]["peak_mb"] - base > 150, res
    # with it, 30× the steps leave the peak within the noise of compilation and allocator (≤ 1.5×, the issue's
    # bound is 2.5× for 100×) ...
    assert res["auto_3e4"]["peak_mb"] <= 1.5 * base, res
    # ... and XLA's scratch memory grows like √steps: a few MB, against hundreds without checkpointing
    assert res["auto_3e4"]["temp_mb"] <= 2 * np.sqrt(30) * max(res["auto_1e3"]["temp_mb"], 0.5), res
    assert res["auto_3e4"]["temp_mb"] < 0.05 * res["off_1e4"]["temp_mb"], res
