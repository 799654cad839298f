"""Pictures of a slicing (and of a built part), rendered headlessly to PNG.

Everything draws on a bare :class:`matplotlib.figure.Figure` with the Agg
canvas: no pyplot, no display, no global backend switch, so it runs on a
server, in CI and inside other programs. matplotlib is imported only here,
and this module is imported only by ``thicklayer preview``.

All coordinates are millimetres in the build frame (z = build direction).

Pictures
--------
* :func:`render_contours`: every layer's contours over the cloud, in 3D.
* :func:`render_votes`: a few layers in plan view, with their votes
  (paper, section 4) sized and coloured by weight, and the fitted contours.
* :func:`render_deviation`: the part's surface coloured by its distance
  from the cloud.
* :func:`render_sides`: one vertical section through parts built with
  different side shapes, against the cloud's points near that plane.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

#: Pixels per inch of the saved PNGs (figures are 6-8 inches wide).
DPI = 100

#: At most this many cloud points are drawn (an even, fixed-seed subsample).
MAX_CLOUD_POINTS = 12_000

#: About this many triangles are drawn for a part coloured from cloud points (mplot3d draws ~50k/s).
MAX_DRAWN_FACES = 40_000


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    path = Path(path)
    fig.savefig(path, format="png", dpi=DPI)
    return path


def _subsample(points: np.ndarray, m: int, seed: int = 0) -> np.ndarray:
    if len(points) <= m:
        return points
    idx = np.random.default_rng(seed).choice(len(points), m, replace=False)
    return points[np.sort(idx)]


def _equal_3d(ax, pts: np.ndarray) -> None:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-9))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


def _layer_colours(n: int):
    from matplotlib import colormaps
    cmap = colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.05, 0.95, max(n, 1))]


def render_contours(points: np.ndarray, layers: Sequence, path, *, title: str | None = None,
                    elev: float = 18.0, azim: float = -60.0) -> Path:
    """Every layer's contours over the cloud, in 3D.

    Parameters
    ----------
    points : (n, 3) float64, mm
        The cloud in the build frame (a subsample of ``MAX_CLOUD_POINTS`` is drawn).
    layers : sequence of Layer
        Sliced layers (``layer.z``, ``layer.contours``).
    path : path-like
        PNG to write.
    title : str, optional
    elev, azim : float, degrees
        View direction.

    Returns
    -------
    Path
    """
    pts = np.asarray(points, float)
    fig = _figure(6.4, 6.0)
    ax = fig.add_subplot(projection="3d")
    sub = _subsample(pts, MAX_CLOUD_POINTS)
    ax.scatter(sub[:, 0], sub[:, 1], sub[:, 2], s=0.3, c="0.55", alpha=0.35, linewidths=0, depthshade=False)
    for colour, layer in zip(_layer_colours(len(layers)), layers):
        for c in layer.contours:
            p = c.sample(400, endpoint=True)
            if c.closed:
                p = np.vstack([p, p[:1]]) if not np.allclose(p[0], p[-1]) else p
            ax.plot(p[:, 0], p[:, 1], np.full(len(p), layer.z), color=colour, lw=1.6,
                    ls="-" if c.closed else ":")
    ax.view_init(elev=elev, azim=azim)
    _equal_3d(ax, pts)
    n = sum(len(L.contours) for L in layers)
    ax.set_title(title or f"{len(layers)} layers, {n} contours (dotted: open)", fontsize=10)
    return _save(fig, path)


def pick_layers(layers: Sequence, count: int = 4) -> list:
    """Up to ``count`` layers with votes, evenly spread over the height."""
    with_votes = [L for L in layers if L.votes is not None and len(L.votes)]
    if len(with_votes) <= count:
        return with_votes
    idx = np.unique(np.round(np.linspace(0, len(with_votes) - 1, count)).astype(int))
    return [with_votes[i] for i in idx]


def render_votes(layers: Sequence, path, *, count: int = 4, title: str | None = None) -> Path:
    """A few layers in plan view: votes (size and colour = weight) and the fitted contours.

    Parameters
    ----------
    layers : sequence of Layer
        Sliced with ``keep_votes=True`` (``layer.votes.positions`` (v, 2) mm,
        ``layer.votes.weights`` (v,)).
    path : path-like
        PNG to write.
    count : int
        How many layers to show (chosen by :func:`pick_layers`).

    Returns
    -------
    Path
    """
    chosen = pick_layers(layers, count)
    cols = 2 if len(chosen) > 1 else 1
    rows = max(1, -(-len(chosen) // cols))
    fig = _figure(4.0 * cols, 3.7 * rows)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    scatter = None
    for ax, layer in zip(axes, chosen):
        v = layer.votes
        order = np.argsort(v.weights)  # heavy votes on top
        pos, w = v.positions[order], v.weights[order]
        scatter = ax.scatter(pos[:, 0], pos[:, 1], s=2.0 + 10.0 * w, c=w, cmap="viridis", vmin=0.0, vmax=1.0,
                             linewidths=0)
        for c in layer.contours:
            p = c.sample(600, endpoint=True)
            ax.plot(p[:, 0], p[:, 1], color="crimson", lw=0.9, ls="--" if c.hole else "-")
        ax.set_aspect("equal")
        ax.set_title(f"layer {layer.index}, z = {layer.z:.1f} mm: {len(v):,} votes, "
                     f"{len(layer.contours)} contour(s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("x (mm)", fontsize=7)
        ax.set_ylabel("y (mm)", fontsize=7)
    for ax in axes[len(chosen):]:
        ax.set_axis_off()
    if not chosen:
        axes[0].text(0.5, 0.5, "no layer has votes", ha="center", va="center", transform=axes[0].transAxes)
    if scatter is not None:
        fig.colorbar(scatter, ax=list(axes[:len(chosen)]), shrink=0.8, label="vote weight")
    fig.suptitle(title or "votes (dots) and fitted contours (red; dashed: holes)", fontsize=10)
    return _save(fig, path)


def render_deviation(vertices: np.ndarray, faces: np.ndarray, deviation: np.ndarray, path, *,
                     points: np.ndarray | None = None, limit: float | None = None, title: str | None = None,
                     elev: float = 18.0, azim: float = -60.0) -> Path:
    """The part's surface coloured by its distance from the cloud.

    Parameters
    ----------
    vertices : (v, 3) float64, mm
        Part mesh, build frame.
    faces : (f, 3) int
        Triangles.
    deviation : (n,), (v,) or (f,) float64, mm
        With ``points``: the distance of each cloud point to the part (the
        deviation report's ``distances``); every face gets the mean of its
        four nearest points' values, after long faces are split so that the
        colour stays local. Without: one value per vertex or per face; signed
        values (outside positive) are drawn on a diverging scale.
    points : (n, 3) float64, mm, optional
        The cloud, build frame.
    limit : float, mm, optional
        Colour-scale limit; default the 98th percentile of ``|deviation|``.

    Returns
    -------
    Path
    """
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    dev = np.asarray(deviation, float)
    tri = vertices[faces]
    if points is not None:
        from scipy.spatial import cKDTree

        from .planning.deviation import split_long
        diag = float(np.linalg.norm(np.ptp(vertices, axis=0)))
        area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        edge = max(diag / 120.0, np.sqrt(area / MAX_DRAWN_FACES), 1e-6)
        pieces = split_long(tri, edge)
        for _ in range(4):  # halving long edges makes slivers: widen the edge until the count is right
            if len(pieces) <= 2 * MAX_DRAWN_FACES:
                break
            edge *= np.sqrt(len(pieces) / MAX_DRAWN_FACES)
            pieces = split_long(tri, edge)
        tri = pieces
        _, idx = cKDTree(np.asarray(points, float)).query(tri.mean(axis=1), k=min(4, len(dev)))
        per_face = dev[idx].reshape(len(tri), -1).mean(axis=1)
    elif len(dev) == len(vertices):
        per_face = dev[faces].mean(axis=1)
    else:
        per_face = dev
    signed = bool(np.any(per_face < 0))
    lim = limit if limit is not None else float(np.quantile(np.abs(per_face), 0.98)) if len(per_face) else 1.0
    lim = max(lim, 1e-6)
    cmap = colormaps["coolwarm" if signed else "magma_r"]
    norm = Normalize(-lim if signed else 0.0, lim)
    # a little Lambert shading so the shape reads, kept light so the colour stays readable
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    light = np.array([-0.4, -0.6, 0.7]) / np.linalg.norm([-0.4, -0.6, 0.7])
    shade = 0.75 + 0.25 * np.abs(nrm @ light)
    rgba = cmap(norm(per_face))
    rgba[:, :3] *= shade[:, None]
    fig = _figure(6.8, 6.0)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(tri, facecolors=rgba, edgecolors=rgba, linewidths=0.2))
    ax.view_init(elev=elev, azim=azim)
    _equal_3d(ax, vertices)
    fig.colorbar(ScalarMappable(norm, cmap), ax=ax, shrink=0.6,
                 label="distance to the cloud (mm)" + (", + outside" if signed else ""))
    ax.set_title(title or "part coloured by its deviation from the cloud", fontsize=10)
    return _save(fig, path)


def render_sides(sections: dict, cloud_points: np.ndarray, plane_heights: Sequence[float], path, *,
                 title: str | None = None) -> Path:
    """One vertical section through parts with different sides, against the cloud.

    Parameters
    ----------
    sections : dict of str -> list of (m, 2) float64, mm
        For each side shape (e.g. ``"vertical"``), the section polylines of
        its part in the section plane, as (horizontal, z) coordinates.
    cloud_points : (n, 2) float64, mm
        Cloud points near the section plane, as (horizontal, z).
    plane_heights : sequence of float, mm
        Slab boundaries, drawn as thin lines.

    Returns
    -------
    Path
    """
    names = list(sections)
    fig = _figure(3.2 * max(len(names), 1), 4.3)
    axes = fig.subplots(1, max(len(names), 1), squeeze=False, sharey=True).ravel()
    cp = np.asarray(cloud_points, float)
    for ax, name in zip(axes, names):
        for z in plane_heights:
            ax.axhline(z, color="0.85", lw=0.6, zorder=0)
        for poly in sections[name]:
            poly = np.asarray(poly, float)
            ax.fill(poly[:, 0], poly[:, 1], color="#f2b36b", alpha=0.6, lw=0)
            ax.plot(poly[:, 0], poly[:, 1], color="#a35a00", lw=1.0)
        if len(cp):
            ax.scatter(cp[:, 0], cp[:, 1], s=0.6, c="k", linewidths=0)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("mm", fontsize=7)
    fig.suptitle(title or "section through the part (orange) and the scan (black)", fontsize=9)
    return _save(fig, path)


def section_polylines(vertices: np.ndarray, faces: np.ndarray, origin, normal,
                      axes: tuple[int, int] = (0, 1)) -> list[np.ndarray]:
    """Where a plane cuts a mesh: polylines, as 2D coordinates along ``axes``.

    Parameters
    ----------
    vertices : (v, 3) float64, mm
    faces : (f, 3) int
    origin, normal : (3,) array_like
        The cutting plane.
    axes : pair of int
        Which coordinates of the 3D section points to keep (e.g. ``(1, 2)``
        for (y, z) on a plane x = const).

    Returns
    -------
    list of (m, 2) float64, mm
        Closed polylines repeat their first point at the end (ready to draw or fill).
    """
    from .core.analytic import chain_segments
    from .kernel.mesh_tools import plane_section

    seg = plane_section(vertices, faces, origin, normal)
    if not len(seg):
        return []
    seg2 = np.asarray(seg, float)[:, :, list(axes)]
    scale = float(np.ptp(vertices, axis=0).max()) or 1.0
    return [np.vstack([p, p[:1]]) if closed else p for p, closed in chain_segments(seg2, 1e-7 * scale)]
