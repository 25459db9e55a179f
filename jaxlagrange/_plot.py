"""Pictures of trajectories: a summary figure (``plot_trajectory``), a GIF animation (``animate``) and the figure
of a fit (``plot_fit``).

Both draw through the system's ``positions(q, t) -> (k, d)`` map (``d`` = 2 or 3) and its ``links``. They build
``matplotlib.figure.Figure`` objects directly and render them with the Agg canvas, so they work headless and never
switch the user's pyplot backend. GIFs are written with Pillow (no ffmpeg).
"""

from __future__ import annotations

import os

import numpy as np

from ._diagnostics import conservation, energies, point_positions, relative_energy_error
from ._io import atomic_write
from ._system import System

_BATCH_STYLE = {"lw": 0.8, "alpha": 0.55}


def _energy_color(b: int, B: int) -> str:
    # One run: energy in red; a batch: the same colour per element as in the coordinate panels.
    return "C3" if B == 1 else f"C{b % 10}"


def _flat_batch(traj, max_curves: int):
    """The trajectory with its batch axes flattened to one, keeping the first ``max_curves`` elements."""
    q, qdot = np.asarray(traj.q), np.asarray(traj.qdot)
    S, n = q.shape[-2:]
    q, qdot = q.reshape(-1, S, n)[:max_curves], qdot.reshape(-1, S, n)[:max_curves]
    return type(traj)(np.asarray(traj.t), q, qdot, None)


def _coord_names(system, n: int) -> list[str]:
    coords = tuple(getattr(system, "coords", ()) or ())
    return list(coords) if len(coords) == n else [f"q{i + 1}" for i in range(n)]


def _positions(system):
    return system.positions if isinstance(system, System) else None


def _points(system, traj) -> np.ndarray:
    """``(B, S, k, d)`` Cartesian points of a flattened trajectory."""
    P = point_positions(system.positions, traj)
    if P.ndim != 4 or P.shape[-1] not in (2, 3):
        raise ValueError(f"positions(q, t) must return shape (k, 2) or (k, 3), got {P.shape[2:]}")
    return P


def _view(P: np.ndarray) -> tuple[np.ndarray, str]:
    """Points to draw and a note: 3-D motion that stays near a plane z = const (orbits of low inclination) reads
    better seen from above, so it is projected onto x-y; truly 3-D motion keeps its 3-D view."""
    if P.shape[-1] == 2:
        return P, ""
    pts = P.reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=-1)]
    if pts.size == 0:
        return P, ""
    extent = pts.max(axis=0) - pts.min(axis=0)
    if extent[2] <= 0.25 * max(extent[0], extent[1]):
        return P[..., :2], ", seen from above"
    return P, ""


def _uses_origin(links) -> bool:
    return any(-1 in pair for pair in links)


def _mark_origin(ax, d: int, links, lims) -> None:
    """The fixed origin: a pivot square when rods hang from it, else a faint cross (the sun, the nucleus, the axis
    of a field sit there in the catalog's systems) when it lies inside the view."""
    if not _uses_origin(links) and not all(lo <= 0.0 <= hi for lo, hi in lims):
        return
    style = {"marker": "s", "color": "k", "ms": 5} if _uses_origin(links) else {"marker": "+", "color": "0.4", "ms": 9}
    ax.plot(*np.zeros((1, d)).T, ls="none", **style)


def _link_xyz(frame: np.ndarray, link) -> np.ndarray:
    """``(2, d)`` end points of a rod; index ``-1`` is the fixed origin."""
    origin = np.zeros(frame.shape[-1])
    return np.stack([origin if i == -1 else frame[i] for i in link])


def _limits(P: np.ndarray, with_origin: bool, margin: float = 0.08):
    """A cube (square in 2-D) containing every drawn point, so distances look true."""
    pts = P.reshape(-1, P.shape[-1])
    pts = pts[np.all(np.isfinite(pts), axis=-1)]
    if with_origin or pts.size == 0:
        pts = np.concatenate([pts, np.zeros((1, P.shape[-1]))])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center, half = 0.5 * (lo + hi), 0.5 * np.max(hi - lo)
    half = (half if half > 0 else 1.0) * (1 + margin)
    return [(c - half, c + half) for c in center]


def _set_limits(ax, lims) -> None:
    ax.set_xlim(*lims[0])
    ax.set_ylim(*lims[1])
    if len(lims) == 3:
        ax.set_zlim(*lims[2])
        ax.set_box_aspect((1, 1, 1), zoom=0.9)
    else:
        ax.set_aspect("equal", adjustable="box")


def _label_axes(ax, d: int) -> None:
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if d == 3:
        ax.set_zlabel("z")


def figure_format(path) -> str:
    """The picture format of ``path`` from its extension (``png``, ``pdf``, ``svg``, ... any format matplotlib
    writes); ``ValueError`` for a missing or unknown extension, so a bad name is refused before anything is drawn."""
    from matplotlib.backend_bases import FigureCanvasBase

    known = FigureCanvasBase.get_supported_filetypes()
    ext = os.path.splitext(os.fspath(path))[1].lstrip(".").lower()
    if ext not in known:
        what = f"unknown picture format '.{ext}'" if ext else "no extension to tell the picture format"
        raise ValueError(f"{os.fspath(path)!r} has {what}: use one of {', '.join('.' + e for e in sorted(known))}")
    return ext


def animation_format(path) -> str:
    """``"gif"``, the one format ``animate`` writes (with Pillow, no ffmpeg); ``ValueError`` for any other name, so
    that a file called ``.mp4`` never holds a GIF."""
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext != ".gif":
        raise ValueError(f"{os.fspath(path)!r}: animations are written as GIF only; name the file FILE.gif")
    return "gif"


def plot_trajectory(system, traj, path=None, *, max_curves: int = 8, title: str | None = None, dpi: int = 110):
    """A summary figure of ``traj``; saved to ``path`` (PNG, or any format matplotlib knows) when given.

    Panels: the generalized coordinates ``q_i(t)``; the energy function ``h = q̇·∂L/∂q̇ − L`` as the relative
    error ``(h − h0)/|h0|`` when the system conserves it (``∂L/∂t = 0``, no forces, ``∂C/∂t = 0``), else ``h(t)``
    itself; and, when ``system`` is a ``jl.System`` with ``positions``, the Cartesian paths of its points with the
    final configuration drawn with its ``links``. A batch shows its first ``max_curves`` elements, element 0 bold.

    Returns the ``matplotlib.figure.Figure``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fmt = None if path is None else figure_format(path)
    flat = _flat_batch(traj, max_curves)
    t, q = flat.t, flat.q
    B, S, n = q.shape
    names = _coord_names(system, n)
    cons = conservation(system, q[0, 0], flat.qdot[0, 0])
    E = energies(system, flat)
    positions = _positions(system)

    fig = Figure(figsize=(12.0, 6.5) if positions is not None else (7.5, 6.5), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    if positions is not None:
        outer = fig.add_gridspec(1, 2, width_ratios=(1.15, 1.0))
        left = outer[0, 0].subgridspec(min(n, 4) + 1 if n <= 4 else 2, 1)
    else:
        left = fig.add_gridspec(min(n, 4) + 1 if n <= 4 else 2, 1)

    coord_axes = []
    if n <= 4:
        for i in range(n):
            ax = fig.add_subplot(left[i, 0], sharex=coord_axes[0] if coord_axes else None)
            for b in range(B):
                ax.plot(
                    t, q[b, :, i], color="C0" if b == 0 else f"C{b % 10}", **({"zorder": 3} if b == 0 else _BATCH_STYLE)
                )
            ax.set_ylabel(names[i])
            coord_axes.append(ax)
    else:
        ax = fig.add_subplot(left[0, 0])
        for i in range(n):
            ax.plot(t, q[0, :, i], label=names[i], color=f"C{i % 10}")
        ax.set_ylabel("q")
        ax.legend(fontsize="small", ncol=max(1, n // 12), loc="upper left", bbox_to_anchor=(1.0, 1.0))
        coord_axes.append(ax)
    coord_axes[0].set_title("generalized coordinates" + (f" (batch of {B} shown)" if B > 1 else ""))

    ax_e = fig.add_subplot(left[-1, 0], sharex=coord_axes[0])
    if cons.energy:
        err, relative = relative_energy_error(E)
        for b in range(B):
            ax_e.plot(t, err[b], color=_energy_color(b, B), **({"zorder": 3} if b == 0 else _BATCH_STYLE))
        ax_e.set_ylabel("(h − h₀)/|h₀|" if relative else "h − h₀")
        ax_e.set_title(f"energy error, max {np.max(np.abs(err)):.2e}")
        ax_e.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    else:
        for b in range(B):
            ax_e.plot(t, E[b], color=_energy_color(b, B), **({"zorder": 3} if b == 0 else _BATCH_STYLE))
        ax_e.set_ylabel("h")
        ax_e.set_title(f"energy function h (not conserved: {cons.why_not})")
    ax_e.set_xlabel("t")
    for ax in coord_axes:
        ax.tick_params(labelbottom=False)

    if positions is not None:
        P, view = _view(_points(system, flat))
        k, d = P.shape[-2:]
        links = tuple(system.links)
        ax_p = fig.add_subplot(outer[0, 1], projection="3d" if d == 3 else None)
        for b in range(1, B):
            for j in range(k):
                ax_p.plot(*P[b, :, j].T, color="0.6", lw=0.6, alpha=0.5)
        for j in range(k):
            ax_p.plot(*P[0, :, j].T, color=f"C{j % 10}", lw=1.0, label=f"point {j}")
        final = P[0, -1]
        for link in links:
            ax_p.plot(*_link_xyz(final, link).T, color="k", lw=2.0)
        ax_p.plot(*final.T, "o", color="k", ms=6, ls="none")
        lims = _limits(P, _uses_origin(links))
        _mark_origin(ax_p, d, links, lims)
        _set_limits(ax_p, lims)
        _label_axes(ax_p, d)
        ax_p.set_title(f"paths of the points\n(final configuration in black{view})")
        if k <= 8:
            ax_p.legend(fontsize="small", loc="upper right")

    name = getattr(system, "name", "") or "trajectory"
    fig.suptitle(title if title is not None else f"{name}: t = {t[0]:g} → {t[-1]:g}, {S} saved states")
    if path is not None:
        atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi))
    return fig


def plot_fit(system, observed, q_fit, result, path=None, *, title: str | None = None, dpi: int = 110):
    """A figure of a fit: the loss history (log scale) beside the observed coordinates of trajectory 0 and the
    refitted model's ``q_fit``; saved to ``path`` when given.

    Args:
      system: the fitted model (a ``jl.System`` names the coordinates; any Lagrangian gets ``q1, q2, ...``).
      observed: the ``jl.Trajectory`` that was fitted, ``t (S,)``, ``q (..., S, n)``.
      q_fit: ``(S, n)``, the refitted model's coordinates at ``observed.t`` (one run from the first state).
      result: the ``jl.FitResult``.

    Returns the ``matplotlib.figure.Figure`` (drawn on the Agg canvas, so pyplot's state is never touched).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fmt = None if path is None else figure_format(path)
    t = np.asarray(observed.t, dtype=float)
    q = np.asarray(observed.q)
    S, n = q.shape[-2:]
    q_obs = q.reshape(-1, S, n)[0]
    q_fit = np.asarray(q_fit)
    names = _coord_names(system, n)
    rows = min(n, 4)
    fig = Figure(figsize=(12.0, 2.2 + 1.8 * rows), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows, 2, width_ratios=(1.0, 1.3))
    ax = fig.add_subplot(grid[:, 0])
    losses = np.append(np.asarray(result.losses, dtype=float), result.loss)
    ax.semilogy(np.arange(losses.size), losses, color="C3")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("loss")
    ax.set_title(f"loss: {losses[0]:.3g} → {result.loss:.3g}")
    ax.grid(True, which="both", alpha=0.3)
    axes = []
    for i in range(rows):
        a = fig.add_subplot(grid[i, 1], sharex=axes[0] if axes else None)
        a.plot(t, q_obs[:, i], color="0.2", lw=3.0, alpha=0.35, label="observed")
        a.plot(t, q_fit[:, i], color="C0", lw=1.2, ls="--", label="refitted")
        a.set_ylabel(names[i])
        axes.append(a)
    for a in axes[:-1]:
        a.tick_params(labelbottom=False)
    axes[-1].set_xlabel("t")
    axes[0].legend(fontsize="small", loc="upper right")
    shown = f" (first {rows} of {n} coordinates)" if n > rows else ""
    batch = " of trajectory 0" if q.reshape(-1, S, n).shape[0] > 1 else ""
    axes[0].set_title(f"observed vs one run of the refitted model{batch}{shown}")
    if title is not None:
        fig.suptitle(title)
    if path is not None:
        atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi))
    return fig


def animate(
    system,
    traj,
    path,
    *,
    frames: int = 100,
    fps: float = 20.0,
    trail: float = 0.15,
    max_curves: int = 8,
    size: float = 4.5,
    dpi: int = 80,
) -> int:
    """Write an animated GIF of ``traj`` to ``path`` (named ``*.gif``: GIF is the one format written) through
    ``system.positions`` and ``system.links``.

    Each frame draws the rods (``links``; ``-1`` is the fixed origin) and the points, with a trail over the last
    ``trail`` fraction of the run and the whole path faint behind, so pendulums show their rods and masses, orbits
    their ellipses and a charged particle its helix (3-D systems in an ``mplot3d`` view). At most ``frames`` frames,
    evenly subsampled from the saved states; a batch overlays its first ``max_curves`` elements.

    Returns the number of frames written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image

    animation_format(path)
    if not isinstance(system, System) or system.positions is None:
        raise ValueError("animate needs a jl.System with a positions(q, t) map to draw")
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    flat = _flat_batch(traj, max_curves)
    P, _ = _view(_points(system, flat))
    B, S, k, d = P.shape
    links = tuple(system.links)
    t = flat.t
    idx = np.unique(np.linspace(0, S - 1, min(frames, S)).round().astype(int))
    trail_len = max(1, round(trail * S))

    fig = Figure(figsize=(size, size), dpi=dpi, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d" if d == 3 else None)
    lims = _limits(P, _uses_origin(links))
    _set_limits(ax, lims)
    _label_axes(ax, d)
    if d == 2:
        ax.grid(alpha=0.3)
    for j in range(k):
        ax.plot(*P[0, :, j].T, color=f"C{j % 10}", lw=0.7, alpha=0.3)
    _mark_origin(ax, d, links, lims)

    def line(**style):
        return ax.plot(*np.zeros((d, 0)), animated=True, **style)[0]

    # Batch elements 1.. as grey rods and masses only; element 0 with its trail, drawn last so it stays on top.
    rods = [[line(color="k" if b == 0 else "0.55", lw=2.0 if b == 0 else 1.0) for _ in links] for b in range(B)]
    trails = [[line(color=f"C{j % 10}", lw=1.4) for j in range(k)]] + [[] for _ in range(1, B)]
    masses = [line(marker="o", ls="none", color="k" if b == 0 else "0.45", ms=7 if b == 0 else 4) for b in range(B)]
    name = system.name or "trajectory"
    title = ax.set_title(f"{name}   t = {t[-1]:.2f}")  # the layout below leaves room for it
    dynamic = [a for b in reversed(range(B)) for a in (*rods[b], *trails[b], masses[b])] + [title]
    # Blitting: draw the static parts (axes, faint paths) once with the layout fixed, then per frame only the moving
    # artists over a copy of that background.
    canvas.draw()
    fig.set_layout_engine("none")
    title.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    def set_line(artist, xyz):
        if d == 3:
            artist.set_data_3d(*xyz.T)
        else:
            artist.set_data(*xyz.T)

    images = []
    for i in idx:
        lo = max(0, i - trail_len)
        for b in range(B):
            for artist, link in zip(rods[b], links):
                set_line(artist, _link_xyz(P[b, i], link))
            for j, artist in enumerate(trails[b]):
                set_line(artist, P[b, lo : i + 1, j])
            set_line(masses[b], P[b, i])
        title.set_text(f"{name}   t = {t[i]:.2f}")
        canvas.restore_region(background)
        for artist in dynamic:
            ax.draw_artist(artist)
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy()))

    # One palette for all frames, from a few frames side by side: colors stay steady and the file small.
    sample = [images[j] for j in np.unique(np.linspace(0, len(images) - 1, 4).astype(int))]
    montage = Image.new("RGB", (sample[0].width * len(sample), sample[0].height), "white")
    for j, im in enumerate(sample):
        montage.paste(im, (j * im.width, 0))
    palette = montage.quantize(colors=96, method=Image.Quantize.FASTOCTREE)
    images = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    duration = round(1000.0 / fps)

    def write(f):
        images[0].save(f, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)

    atomic_write(path, write)
    return len(images)
