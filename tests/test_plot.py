"""Figures and animations: what is drawn is the physics (closed forms), and the files are real pictures."""

import importlib.util
import os
from pathlib import Path

import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
from PIL import Image

import jaxlagrange as jl
from jaxlagrange._plot import plot_fit

USER = Path(__file__).resolve().parent / "data" / "user_systems.py"


@pytest.fixture(scope="module")
def user():
    spec = importlib.util.spec_from_file_location("user_systems_for_plot_tests", USER)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def double_pendulum(user):
    system = user.double_pendulum()
    q0 = jnp.stack([system.q0, system.q0 + jnp.array([1e-3, 0.0]), system.q0 - jnp.array([0.0, 1e-3])])
    traj = jl.simulate(system, q0, jnp.zeros_like(q0), dt=5e-3, steps=400, save_every=4)
    return system, traj


def _energy_axes(fig):
    return next(ax for ax in fig.axes if ax.get_xlabel() == "t")


@pytest.mark.slow
def test_summary_figure_draws_the_closed_form_physics(double_pendulum, tmp_path):
    # The energy panel is (h − h0)/|h0| of the closed-form double-pendulum energy; the path panel is the bob
    # positions l1 (sin θ1, −cos θ1) and that plus l2 (sin θ2, −cos θ2); a batch of 3 gives 3 curves per coordinate.
    system, traj = double_pendulum
    backend = matplotlib.get_backend()
    path = tmp_path / "dp.png"
    fig = jl.plot_trajectory(system, traj, path)
    assert matplotlib.get_backend() == backend  # the user's pyplot backend is left alone
    q, v = np.asarray(traj.q[0]), np.asarray(traj.qdot[0])
    a, b, da, db = q[:, 0], q[:, 1], v[:, 0], v[:, 1]
    E = da**2 + 0.5 * db**2 + da * db * np.cos(a - b) - 2 * 9.81 * np.cos(a) - 9.81 * np.cos(b)
    ax_e = _energy_axes(fig)
    np.testing.assert_allclose(ax_e.lines[0].get_ydata(), (E - E[0]) / abs(E[0]), atol=1e-12)
    assert "energy error" in ax_e.get_title()
    coord_axes = [ax for ax in fig.axes if ax.get_ylabel() in ("theta1", "theta2")]
    assert len(coord_axes) == 2 and all(len(ax.lines) == 3 for ax in coord_axes)
    ax_p = next(ax for ax in fig.axes if "paths" in ax.get_title())
    path_lines = [ln for ln in ax_p.lines if ln.get_label().startswith("point")]
    np.testing.assert_allclose(path_lines[0].get_xydata(), np.stack([np.sin(a), -np.cos(a)], -1), atol=1e-12)
    np.testing.assert_allclose(
        path_lines[1].get_xydata(), np.stack([np.sin(a) + np.sin(b), -np.cos(a) - np.cos(b)], -1), atol=1e-12
    )
    assert path.stat().st_size > 30_000
    with Image.open(path) as im:
        assert im.format == "PNG" and np.unique(np.asarray(im.convert("L"))).size > 20  # not a blank canvas
    assert os.listdir(tmp_path) == ["dp.png"]  # written atomically, no temporary left


@pytest.mark.slow
def test_helix_of_a_charged_particle(user, tmp_path):
    # Uniform B ẑ: the particle from (0.5, 0, 0) with v = (0, 1, 0.3) circles the axis (1, 0) with the cyclotron
    # radius m v⊥/(e B) = 0.5 while drifting along z at 0.3: a helix, drawn in 3-D.
    system = user.charged_particle()
    traj = jl.simulate(system, system.q0, system.qdot0, dt=1e-2, steps=400, save_every=4)
    fig = jl.plot_trajectory(system, traj, tmp_path / "helix.png")
    ax_p = next(ax for ax in fig.axes if ax.name == "3d")
    x, y, z = ax_p.lines[0].get_data_3d()
    np.testing.assert_allclose(np.hypot(x - 1.0, y), 0.5, atol=1e-6)
    np.testing.assert_allclose(z, 0.3 * np.asarray(traj.t), atol=1e-9)


def test_non_conservative_system_shows_the_energy_function(user):
    # L = ½ m ẋ² − ½ k x² + F x cos(w t): the panel shows h = ½ m ẋ² + ½ k x² − F x cos(w t) itself, labelled as
    # not conserved; without positions there is no path panel.
    system = user.driven_oscillator()
    traj = jl.simulate(system, system.q0, system.qdot0, dt=1e-2, steps=200)
    fig = jl.plot_trajectory(system.lagrangian, traj)  # a plain Lagrangian works too
    assert len(fig.axes) == 2
    x, v, t = np.asarray(traj.q[:, 0]), np.asarray(traj.qdot[:, 0]), np.asarray(traj.t)
    ax_e = _energy_axes(fig)
    np.testing.assert_allclose(
        ax_e.lines[0].get_ydata(), 0.5 * v**2 + 0.5 * x**2 - 0.5 * x * np.cos(1.3 * t), atol=1e-12
    )
    assert "not conserved: L depends on t" in ax_e.get_title()


@pytest.mark.slow
def test_animation_frames(double_pendulum, user, tmp_path):
    # A GIF with the requested number of frames, evenly subsampled; the pendulum moves, so frames differ.
    system, traj = double_pendulum
    path = tmp_path / "dp.gif"
    assert jl.animate(system, traj, path, frames=15) == 15
    with Image.open(path) as im:
        assert im.format == "GIF" and im.n_frames == 15
        im.seek(0)
        first = np.asarray(im.convert("RGB")).astype(int)
        im.seek(14)
        last = np.asarray(im.convert("RGB")).astype(int)
    assert np.mean(np.any(first != last, axis=-1)) > 0.001
    # More frames asked than saved states: one frame per state.
    short = jl.simulate(system, system.q0, system.qdot0, dt=1e-2, steps=6)
    assert jl.animate(system, short, tmp_path / "short.gif", frames=100) == 7
    # A 3-D system animates in an mplot3d view.
    cp = user.charged_particle()
    tr = jl.simulate(cp, cp.q0, cp.qdot0, dt=2e-2, steps=100, save_every=5)
    assert jl.animate(cp, tr, tmp_path / "helix.gif", frames=10) == 10
    assert sorted(os.listdir(tmp_path)) == ["dp.gif", "helix.gif", "short.gif"]


def test_animation_needs_positions(user, tmp_path):
    system = user.driven_oscillator()
    traj = jl.simulate(system, system.q0, system.qdot0, dt=1e-2, steps=4)
    with pytest.raises(ValueError, match="positions"):
        jl.animate(system, traj, tmp_path / "x.gif")
    with pytest.raises(ValueError, match="positions"):
        jl.animate(system.lagrangian, traj, tmp_path / "x.gif")
    assert not (tmp_path / "x.gif").exists()


def test_formats_are_refused_before_drawing(double_pendulum, tmp_path, monkeypatch):
    # An unknown or missing picture extension, and an animation not named .gif, are refused before anything is
    # computed (the diagnostics would fail the test if reached); a known vector format is written as that format.
    import jaxlagrange._plot as jlplot

    system, traj = double_pendulum

    def reached(*args, **kwargs):
        raise AssertionError("drawing started before the format was checked")

    with monkeypatch.context() as m:
        m.setattr(jlplot, "_flat_batch", reached)
        with pytest.raises(ValueError, match=r"unknown picture format '\.xyz'.*\.png"):
            jl.plot_trajectory(system, traj, tmp_path / "p.xyz")
        with pytest.raises(ValueError, match="no extension"):
            jl.plot_trajectory(system, traj, tmp_path / "p")
        with pytest.raises(ValueError, match="GIF only"):
            jl.animate(system, traj, tmp_path / "a.mp4")
    assert os.listdir(tmp_path) == []
    jl.plot_trajectory(system, traj, tmp_path / "p.svg")
    assert (tmp_path / "p.svg").read_text().lstrip().startswith("<?xml") and "<svg" in (tmp_path / "p.svg").read_text()


def test_fit_figure_shows_the_losses_and_both_trajectories(user, tmp_path):
    # The loss panel is the history plus the final loss on a log axis; the coordinate panels draw the observed q of
    # trajectory 0 and the refitted q_fit exactly as given (here x = cos t against a slightly slower cos 0.99 t).
    system = user.driven_oscillator()
    t = np.linspace(0.0, 2.0, 21)
    observed = jl.Trajectory(t, np.stack([np.cos(t), np.cos(1.1 * t)])[..., None], None)
    q_fit = np.cos(0.99 * t)[:, None]
    losses = np.array([1.0, 0.1, 1e-3])
    result = jl.FitResult(
        params={"k": 1.0}, losses=losses, loss=1e-5, steps=3, wall_time=0.1, grad_norm={"k": 0.0}, initial_states=None
    )
    path = tmp_path / "fit.png"
    fig = plot_fit(system, observed, q_fit, result, path, title="a fit")
    ax_loss = next(ax for ax in fig.axes if ax.get_ylabel() == "loss")
    assert ax_loss.get_yscale() == "log"
    np.testing.assert_array_equal(ax_loss.lines[0].get_ydata(), [1.0, 0.1, 1e-3, 1e-5])
    ax_x = next(ax for ax in fig.axes if ax.get_ylabel() == "x")
    observed_line, fitted_line = ax_x.lines
    np.testing.assert_array_equal(observed_line.get_xydata(), np.stack([t, np.cos(t)], -1))
    np.testing.assert_array_equal(fitted_line.get_xydata(), np.stack([t, np.cos(0.99 * t)], -1))
    assert "of trajectory 0" in ax_x.get_title() and fig.get_suptitle() == "a fit"
    with Image.open(path) as im:
        assert im.format == "PNG"
