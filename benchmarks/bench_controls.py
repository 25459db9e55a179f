"""The cost of ``controls=``: the held-input double pendulum against a no-input run and a hand-written scan.

In one process, side by side, alternating, on the double pendulum (unit masses and rods) with two joint torques,
``K = 50`` knots each held over ``steps / K`` steps, classical RK4, final state only:

- ``no input``: ``jl.simulate(L, q0, q̇0, dt, steps, save_every=steps)``, no forces;
- ``controls (K, k)``: the same with ``forces=Q(q, q̇, t, u) = u`` and ``controls=U`` shared by the batch;
- ``controls (B, K, k)``: one control sequence per trajectory;
- ``hand-written``: the closed-form ``q̈ = M⁻¹(f₀ + u)`` in a ``lax.scan`` RK4, the knot read as ``U[k // hold]``
  by step count, vmapped over the batch.

Then the single-trajectory gradient ``jax.value_and_grad`` of a terminal loss with respect to ``U`` (300 steps),
the engine against the hand-written scan. ``per step`` figures are the best of a few calls; the machine is shared,
so read the ratios (the load is printed).

Run: ``python benchmarks/bench_controls.py [B] [steps]``.
"""

import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxlagrange as jl  # noqa: E402

G = 9.81


def L(q, v, t):
    c = jnp.cos(q[0] - q[1])
    return v[0] ** 2 + 0.5 * v[1] ** 2 + c * v[0] * v[1] + 2 * G * jnp.cos(q[0]) + G * jnp.cos(q[1])


def torque(q, v, t, u):
    return u


def eom(q, v, u):
    c, s = jnp.cos(q[0] - q[1]), jnp.sin(q[0] - q[1])
    f1 = -s * v[1] ** 2 - 2 * G * jnp.sin(q[0]) + u[0]
    f2 = s * v[0] ** 2 - G * jnp.sin(q[1]) + u[1]
    den = 2 - c * c
    return jnp.stack([(f1 - c * f2) / den, (2 * f2 - c * f1) / den])


def hand_written(q0, v0, U, dt, steps):
    hold = steps // U.shape[-2]

    def one(q, v, U):
        def step(c, k):
            q, v = c
            u = U[k // hold]
            k1q, k1v = v, eom(q, v, u)
            k2q, k2v = v + 0.5 * dt * k1v, eom(q + 0.5 * dt * k1q, v + 0.5 * dt * k1v, u)
            k3q, k3v = v + 0.5 * dt * k2v, eom(q + 0.5 * dt * k2q, v + 0.5 * dt * k2v, u)
            k4q, k4v = v + dt * k3v, eom(q + dt * k3q, v + dt * k3v, u)
            q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
            v = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            return (q, v), None

        return jax.lax.scan(step, (q, v), jnp.arange(steps))[0]

    return jax.vmap(one, in_axes=(0, 0, None if U.ndim == 2 else 0))(q0, v0, U)


def best(f, reps=3):
    jax.block_until_ready(f())
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    B = int(sys.argv[1]) if len(sys.argv) > 1 else 2048
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
    K, dt = 50, 1e-3
    rng = np.random.default_rng(0)
    q0 = jnp.asarray(rng.uniform(-1, 1, (B, 2)))
    v0 = jnp.zeros((B, 2))
    U = jnp.asarray(rng.uniform(-2, 2, (K, 2)))
    Ub = jnp.asarray(rng.uniform(-2, 2, (B, K, 2)))
    print(f"double pendulum, batch {B}, {steps} RK4 steps, {K} knots; load {os.getloadavg()[0]:.1f}")
    hw = jax.jit(hand_written, static_argnums=(3, 4))
    runs = {
        "no input": lambda: jl.simulate(L, q0, v0, dt=dt, steps=steps, save_every=steps).q,
        "controls (K, k)": lambda: jl.simulate(
            L, q0, v0, dt=dt, steps=steps, save_every=steps, forces=torque, controls=U
        ).q,
        "controls (B, K, k)": lambda: jl.simulate(
            L, q0, v0, dt=dt, steps=steps, save_every=steps, forces=torque, controls=Ub
        ).q,
        "hand-written (K, k)": lambda: hw(q0, v0, U, dt, steps)[0],
        "hand-written (B, K, k)": lambda: hw(q0, v0, Ub, dt, steps)[0],
    }
    # the engine agrees with the hand-written scan
    np.testing.assert_allclose(runs["controls (K, k)"]()[:, -1], runs["hand-written (K, k)"](), atol=1e-10)
    np.testing.assert_allclose(runs["controls (B, K, k)"]()[:, -1], runs["hand-written (B, K, k)"](), atol=1e-10)
    times = {name: [] for name in runs}
    for _ in range(2):  # alternate the routes, so that a change of load hits them alike
        for name, f in runs.items():
            times[name].append(best(f, reps=2))
    base = min(times["no input"])
    for name, ts in times.items():
        t = min(ts)
        print(f"  {name:24s} {B * steps / t / 1e6:6.2f} M steps/s   {t / base:5.2f}× the no-input run")

    # the gradient of one trajectory with respect to U
    n_steps = 300

    def loss_engine(U):
        tr = jl.simulate(L, jnp.zeros(2), jnp.zeros(2), dt=0.01, steps=n_steps, save_every=n_steps,
                         forces=torque, controls=U)
        return jnp.sum((tr.q[-1] - jnp.pi) ** 2)

    def loss_hand(U):
        q, _ = hand_written(jnp.zeros((1, 2)), jnp.zeros((1, 2)), U, 0.01, n_steps)
        return jnp.sum((q[0] - jnp.pi) ** 2)

    print(f"gradient w.r.t. U (K = {K}), one trajectory, {n_steps} steps; load {os.getloadavg()[0]:.1f}")
    for name, fn in (("engine", loss_engine), ("hand-written", loss_hand)):
        g = jax.jit(jax.value_and_grad(fn))
        t = time.perf_counter()
        jax.block_until_ready(g(U))
        first = time.perf_counter() - t
        print(f"  {name:14s} compile + first call {first:6.2f} s, then {best(lambda g=g: g(U), reps=5) * 1e3:7.2f} ms")


if __name__ == "__main__":
    main()
