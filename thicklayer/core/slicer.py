"""Direct slicing of a point cloud: surfels -> votes -> contours (the whole method).

>>> from thicklayer.core.io import cloud_from_array
>>> result = slice_cloud(cloud_from_array(points), layer_height=5.0)   # doctest: +SKIP
>>> [len(layer.contours) for layer in result.layers]                   # doctest: +SKIP

Every parameter left ``None`` in :class:`SliceParams` is derived from the
cloud (point spacing ``s`` and noise ``nu``, see :mod:`thicklayer.core.stats`);
``Slicer.resolved`` holds the values actually used.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..children import as_worker
from ..errors import InputError
from ..progress import ProgressFn, default_workers, report
from .checks import check_surface_like
from .contours import fit_layer
from .limits import PARAM_RANGES, neighbours_refusal, refusal
from .stats import noise_profile, point_spacing
from .surfels import Surfels, fit_surfels, incidence_weights
from .types import Cloud, Layer, SliceResult, Votes
from .voting import cast_votes, face_in_plane


@dataclass(frozen=True)
class SliceParams:
    """Parameters of the direct slicer; ``None`` means derived from the cloud.

    Attributes
    ----------
    neighbours : int
        Points per surfel fit (paper: m = 20). Default ``20 (1 + 75 (nu/s)^2)``:
        20 on clean clouds, 80 (the most) at a noise of 0.2 spacings.
    attenuation : float
        Width of the Gaussian neighbour weights, as a fraction of the
        neighbourhood radius (default 0.7).
    ridge : float
        Damping of the quadric's normal-direction terms (default grows with noise).
    band : float, mm
        Points within this distance of a plane vote on it. Default: the
        median surfel radius (the surfels are models of that neighbourhood),
        0.7 of it when the neighbourhood was enlarged for noise.
    reach : float
        Votes farther than ``reach`` surfel radii from their point are dropped (2).
    max_normal_z : float
        Near-horizontal surfels, ``|n_z|`` above this, do not vote (0.995, i.e. 5.7 deg).
    separation : float, mm
        Votes farther apart than this belong to different contours (MST cut).
        Default: 4 x the 90th-percentile point spacing, at least 1.5 mm.
    min_feature : float, mm
        Groups smaller than this are dropped. Default: the separation.
    min_weight : float
        Groups whose total vote weight is below this are dropped (default 3).
    pole_spacing : float, mm
        Arc length per B-spline control point. Default: 2.5 x point spacing,
        at least 1 mm, times ``1 + 4 nu/s`` on noisy clouds.
    smooth : float
        Fairness weight of the B-spline fit (dimensionless, 1e-4).
    close_gaps : bool
        Close open contours (gaps left by an open scan) with the periodic
        fit across the gap. Off by default: open contours are reported as open.
    voter_spacing : float, mm
        Surfels are fitted (and votes cast) at one point per voxel of this
        size; their neighbourhoods still use every point. A dense noisy scan
        needs large neighbourhoods but not a surfel at every point. Default:
        half the neighbourhood radius, ``s sqrt(k / pi) / 2``, when k > 24;
        0 (every point) otherwise.
    incidence_power : float
        Where the cloud records the scanner's view direction at each point
        (``Cloud.views``: merged range scans), every point's weight in the
        surfel fits is ``|n . v| ** incidence_power``: points seen at grazing
        incidence are placed worse and, on triangulation scanners, outside
        the surface (see :func:`~thicklayer.core.surfels.incidence_weights`).
        Default 2; 0 weighs every point alike.
    """

    neighbours: int | None = None
    attenuation: float = 0.7
    ridge: float | None = None
    band: float | None = None
    reach: float = 2.0
    max_normal_z: float = 0.995
    separation: float | None = None
    min_feature: float | None = None
    min_weight: float = 3.0
    pole_spacing: float | None = None
    smooth: float = 1e-4
    close_gaps: bool = False
    voter_spacing: float | None = None
    incidence_power: float = 2.0


def voxel_subsample(points: np.ndarray, cell: float) -> np.ndarray:
    """Indices of one point per voxel of side ``cell`` (the lowest index), sorted; all if cell is tiny."""
    n = len(points)
    if not cell > 0:
        return np.arange(n)
    key = np.floor((points - points.min(0)) / cell).astype(np.int64)
    dims = key.max(0) + 1
    if float(dims[0]) * dims[1] * dims[2] >= 2 ** 62:
        return np.arange(n)
    flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
    _, first = np.unique(flat, return_index=True)
    if len(first) > 0.8 * n:  # hardly any reduction: keep every point
        return np.arange(n)
    return np.sort(first)


def slab_boundaries(zmin: float, zmax: float, h: float, z0: float) -> np.ndarray:
    """Slab boundaries ``z0 + i h`` covering [zmin, zmax] (at least one slab), mm."""
    i0 = math.floor((zmin - z0) / h + 1e-9)
    i1 = max(math.ceil((zmax - z0) / h - 1e-9), i0 + 1)
    return z0 + np.arange(i0, i1 + 1, dtype=float) * h


def plane_heights(zmin: float, zmax: float, layer_height: float | None = None,
                  layers: int | None = None, z_start: float | None = None) -> np.ndarray:
    """Mid-layer slicing planes: ``zmin + (i + 1/2) h`` inside [zmin, zmax].

    ``z_start`` (mm, build frame) puts a slab boundary there instead of at
    ``zmin``: the planes are the mid-heights of the slabs of
    :func:`slab_boundaries` from ``z_start``, those inside [zmin, zmax]
    (with ``layers``, ``h`` spans from the lower of the two).
    """
    if z_start is not None:
        if not math.isfinite(z_start):
            raise InputError(f"--z-start must be a number of mm, got {z_start}")
        if layers is not None:
            plane_heights(zmin, zmax, layers=layers)  # the same checks of the count
            h = (zmax - min(z_start, zmin)) / int(layers)
        else:
            plane_heights(zmin, zmax, layer_height)  # the same checks of the layer height
            h = float(layer_height)
        z = slab_boundaries(zmin, zmax, h, z_start)[:-1] + 0.5 * h
        z = z[(z >= zmin) & (z <= zmax)]
        if len(z) == 0:
            raise InputError(f"no slab of {h:g} mm from --z-start {z_start:g} has its mid-plane inside the part "
                             f"(z {zmin:.4g} to {zmax:.4g} mm)", hint="give a thinner layer or another --z-start")
        return z
    extent = zmax - zmin
    if layers is not None:
        if int(layers) != layers or layers < 1:
            raise InputError(f"--layers must be a whole number >= 1, got {layers}")
        h = extent / int(layers)
        count = int(layers)
    elif layer_height is not None:
        if not (layer_height > 0) or not math.isfinite(layer_height):
            raise InputError(f"--layer-height must be a positive number of mm, got {layer_height}")
        if layer_height > extent:
            raise InputError(
                f"layer height {layer_height:g} mm is larger than the part ({extent:.3g} mm along the build axis)",
                hint=f"use at most {extent:.3g} mm, or --layers N")
        h = float(layer_height)
        count = int(math.floor(extent / h + 1e-9))
        count = max(count, 1)
    else:
        raise InputError("give a layer height (--layer-height MM) or a layer count (--layers N)")
    return zmin + (np.arange(count) + 0.5) * h


#: Share of the local-fit residuals beyond 3 robust sigma (stats.noise_profile)
#: above which a noisy cloud counts as merged views that disagree. Gaussian
#: noise: 0.0027; the merged Stanford bunny scans: 0.039.
HEAVY_TAILS = 0.01
#: Cauchy constant of the robust surfel fit, in robust sigma (95 % efficiency
#: under Gaussian noise; a view 5 sigma off the consensus keeps 18 % weight).
ROBUST_C = 2.385
#: scanned points looked at to tell whether the surface crosses a plane (Slicer._crossed)
CROSSING_NEIGHBOURS = 12


class Slicer:
    """Holds a cloud's surfels so that any number of planes can be sliced.

    Parameters
    ----------
    cloud : Cloud
        In the build frame (slicing planes are z = const).
    params : SliceParams, optional
    progress : callable(stage, done, total), optional

    Attributes
    ----------
    robust : float
        Cauchy constant of the surfel fit (:func:`~thicklayer.core.surfels.fit_surfels`),
        0 for plain weighted least squares. Derived, not a parameter: on
        (``ROBUST_C``) for noisy clouds (more than 24 neighbours) whose
        local-fit residuals have heavy tails (``noise_tail`` above
        ``HEAVY_TAILS``: merged views that disagree) and that carry no view
        directions; with views, the incidence weighting does that job
        (see ``SliceParams.incidence_power``).
    """

    def __init__(self, cloud: Cloud, params: SliceParams | None = None, progress: ProgressFn = None):
        self.cloud = cloud
        self.progress = progress
        self._given = params or SliceParams()
        self.timings: dict[str, float] = {}
        t = time.perf_counter()
        pts = np.asarray(cloud.points, float)
        if len(pts) < 30:
            raise InputError(f"{cloud.source}: only {len(pts)} points; at least 30 are needed to slice")
        self.tree = cKDTree(pts)
        self.spacing = point_spacing(pts, self.tree)
        self.spacing90 = point_spacing(pts, self.tree, quantile=0.9)
        self.noise, self.noise_tail = noise_profile(pts, self.tree)
        check_surface_like(pts, self.tree, self.spacing, self.noise, cloud.source)
        self.timings["stats"] = time.perf_counter() - t
        self.params = self._resolve(self._given)
        self._surfels: Surfels | None = None
        self._band: float | None = None
        self._point_weights: np.ndarray | None = None
        self._surfel_area: float | None = None
        self.voters = voxel_subsample(pts, self.params.voter_spacing)
        order = np.argsort(pts[self.voters, 2], kind="stable")
        self._order = order
        self._zsorted = pts[self.voters[order], 2]

    # -- parameters ---------------------------------------------------------
    def _resolve(self, p: SliceParams) -> SliceParams:
        for field in PARAM_RANGES:  # given values only: None is derived from the cloud below
            value = getattr(p, field)
            why = None if value is None else refusal(field, value, f"SliceParams.{field}")
            if why:
                raise InputError(f"{self.cloud.source}: {why}", hint=f"leave {field} out (None) for the default")
        too_many = neighbours_refusal(p.neighbours, len(self.cloud.points), "SliceParams.neighbours")
        if too_many:
            raise InputError(f"{self.cloud.source}: {too_many[0]}", hint=too_many[1])
        s = max(self.spacing, 1e-9)
        ratio = self.noise / s
        k = p.neighbours
        if k is None:
            # the surfel averages the noise over its k points: grow k with the
            # squared noise-to-spacing ratio (20 when clean, 80 at ratio 0.2)
            k = int(np.clip(round(20 * (1 + 75 * ratio * ratio)), 20, 80))
        ridge = p.ridge
        if ridge is None:
            ridge = 1e-6 + 10.0 * ratio * ratio
        # floors: contours closer than 1.5 mm, or detail finer than 1 mm of
        # arc, do not matter for slabs 5-50 mm thick and only cost time on
        # very dense clouds
        sep = p.separation if p.separation is not None else max(4.0 * max(self.spacing90, s), 1.5)
        pole = p.pole_spacing if p.pole_spacing is not None else max(2.5 * s, 1.0) * (1 + 4 * min(ratio, 1.0))
        mf = p.min_feature if p.min_feature is not None else sep
        # merged multi-view scans: where views overlap they disagree by more
        # than their noise (registration error, grazing-angle bias), which
        # shows as residuals with heavy tails. Without the views' directions
        # to weigh them by, the surfels are fitted robustly, to the views
        # that agree (bunny scans without views, 50 planes: contour ->
        # reference p95 0.197 -> 0.175 mm)
        weighed = self.cloud.views is not None and p.incidence_power > 0
        self.robust = ROBUST_C if (k > 24 and self.noise_tail > HEAVY_TAILS and not weighed) else 0.0
        vs = p.voter_spacing
        if vs is None:
            # clean clouds: every point votes (sparse votes leave gaps in the
            # contours); noisy dense clouds: large neighbourhoods, fewer voters
            # (not fewer still for the robust fit's second solve: at 3/4 of
            # the radius the 40k-point bunny sample's sections broke open)
            vs = s * np.sqrt(k / np.pi) / 2.0 if k > 24 else 0.0
        return replace(p, neighbours=k, ridge=ridge, separation=sep, pole_spacing=pole, min_feature=mf,
                       voter_spacing=float(vs))

    @property
    def resolved(self) -> dict:
        d = asdict(self.params)
        d["band"] = self.band
        d.update(point_spacing_mm=self.spacing, noise_mm=self.noise, noise_tail_share=self.noise_tail,
                 robust=self.robust, voters=int(len(self.voters)))
        return d

    # -- surfels ------------------------------------------------------------
    @property
    def surfels(self) -> Surfels:
        if self._surfels is None:
            t = time.perf_counter()
            self._surfels = fit_surfels(self.cloud.points, k=self.params.neighbours,
                                        attenuation=self.params.attenuation, ridge=self.params.ridge,
                                        tree=self.tree, progress=self.progress,
                                        centres=None if len(self.voters) == len(self.cloud.points) else self.voters,
                                        point_weights=self.point_weights, robust=self.robust)
            self.timings["surfels"] = time.perf_counter() - t
        return self._surfels

    @property
    def point_weights(self) -> np.ndarray | None:
        """Per-point confidence in the surfel fits (incidence angle), or None (all alike)."""
        views = self.cloud.views
        if views is None or not self.params.incidence_power > 0:
            return None
        if self._point_weights is None:
            t = time.perf_counter()
            self._point_weights = incidence_weights(self.cloud.points, views, normals=self.cloud.normals,
                                                    tree=self.tree, power=self.params.incidence_power)
            self.timings["incidence"] = time.perf_counter() - t
        return self._point_weights

    @property
    def band(self) -> float:
        if self.params.band is not None:
            return float(self.params.band)
        if self._band is None:  # once: every plane's votes_at asks for it
            # large neighbourhoods (noisy clouds) are there to average the noise;
            # the votes need not come from that far: farther votes extrapolate
            # the surfel more (measured on the bunny scans: p95 0.224 -> 0.213 mm)
            scale = 1.0 if self.params.neighbours <= 24 else 0.7
            self._band = scale * float(np.median(self.surfels.radius))
        return self._band

    # -- slicing ------------------------------------------------------------
    def _participants(self, z: float) -> np.ndarray:
        """Surfels within the band around the plane ``z`` (indices into :attr:`surfels`)."""
        lo, hi = np.searchsorted(self._zsorted, [z - self.band, z + self.band])
        return self._order[lo:hi]

    def votes_at(self, z: float) -> Votes:
        votes = cast_votes(self.surfels, self._participants(z), float(z), max_normal_z=self.params.max_normal_z,
                           reach=self.params.reach)
        votes.source = self.voters[votes.source]  # cloud point indices
        return votes

    def notes_at(self, z: float) -> list[str]:
        """What is worth saying about the plane ``z``: a near-horizontal face it runs through."""
        surf = self.surfels
        band = self.band
        if self._surfel_area is None:
            # each surfel stands for the surface area of its voxel's points:
            # k points within radius r, and len(cloud) / len(voters) points per voter
            per_point = float(np.median(np.pi * surf.radius ** 2)) / self.params.neighbours
            self._surfel_area = per_point * len(self.cloud.points) / len(self.voters)
        face = face_in_plane(surf, self._participants(z), float(z), max_normal_z=self.params.max_normal_z,
                             area_per_surfel=self._surfel_area)
        if face is None:
            return []
        flo, fhi = face["z_range"]
        return [f"plane z {z:.2f} mm runs through a near-horizontal face (within "
                f"{math.degrees(math.acos(self.params.max_normal_z)):.1f} deg of the plane, about "
                f"{face['area']:.0f} mm^2 of it between z {flo:.2f} and {fhi:.2f} mm): such a face casts "
                "no votes and its section is set by the scan's noise, so contours there may be open or "
                f"missing; a plane below z {flo - band:.2f} or above z {fhi + band:.2f} mm cuts clear of it "
                "(another start height, layer height or layer count moves the planes)"]

    def _support(self, z: float):
        """For points (x, y) of the plane ``z``: the distance to the nearest scanned point, mm (3D)."""
        reach = 1.5 * self.params.separation  # beyond what fit_layer asks about

        def distance(xy: np.ndarray) -> np.ndarray:
            return self.tree.query(_on_plane(xy, z), distance_upper_bound=reach)[0]

        return distance

    def _crossed(self, z: float):
        """For points (x, y) of the plane ``z``: whether the scan there has points on both sides of it.

        Among the ``CROSSING_NEIGHBOURS`` scanned points nearest (x, y, z)
        within the separation, one at or above z and one at or below: the
        scanned surface crosses the plane there. Past a flat end face
        (the plane 0.1-0.5 mm below a drum's base) every point is on one
        side: votes there extrapolate the wall's surfels beyond the end.
        """
        reach = self.params.separation
        pz = self.cloud.points[:, 2]

        def crossed(xy: np.ndarray) -> np.ndarray:
            d, i = self.tree.query(_on_plane(xy, z), k=CROSSING_NEIGHBOURS, distance_upper_bound=reach)
            ok = np.isfinite(d)
            h = pz[np.where(ok, i, 0)] - float(z)
            return (ok & (h >= 0)).any(axis=1) & (ok & (h <= 0)).any(axis=1)

        return crossed

    def _slice_one(self, z: float, keep_votes: bool):
        p = self.params
        t0 = time.perf_counter()
        votes = self.votes_at(z)
        notes = self.notes_at(z)
        t1 = time.perf_counter()
        contours = fit_layer(votes, separation=p.separation, min_feature=p.min_feature,
                             min_weight=p.min_weight, pole_spacing=p.pole_spacing,
                             close_gaps=p.close_gaps, smooth=p.smooth, support=self._support(z),
                             crossed=self._crossed(z))
        t2 = time.perf_counter()
        return contours, (votes if keep_votes else None), notes, t1 - t0, t2 - t1

    def slice_at(self, z_values, keep_votes: bool = False, workers: int | None = None) -> list[Layer]:
        """Contours at the heights ``z_values`` (mm, build frame).

        Layers are independent once the surfels exist, so with ``workers`` > 1
        (default: ``THICKLAYER_WORKERS`` or the CPU count, at most 4) they are
        sliced in forked worker processes; results do not depend on it.
        """
        z_values = np.atleast_1d(np.asarray(z_values, float))
        self.surfels  # computed once, before any fork
        if workers is None:
            workers = default_workers()
        n = len(z_values)
        results = []
        use_pool = workers > 1 and n >= 4 and "fork" in mp.get_all_start_methods()
        if use_pool:
            global _ACTIVE
            _ACTIVE = (self, keep_votes)
            try:
                with mp.get_context("fork").Pool(min(workers, n), initializer=as_worker,
                                                 initargs=(os.getpid(),)) as pool:
                    chunk = max(1, n // (8 * workers))
                    for i, r in enumerate(pool.imap(_slice_in_worker, z_values, chunksize=chunk)):
                        results.append(r)
                        report(self.progress, "contours", i + 1, n)
            finally:
                _ACTIVE = None
        else:
            for i, z in enumerate(z_values):
                results.append(self._slice_one(float(z), keep_votes))
                report(self.progress, "contours", i + 1, n)
        layers = [Layer(i, float(z), r[0], r[1], notes=r[2]) for i, (z, r) in enumerate(zip(z_values, results))]
        self.timings["voting"] = self.timings.get("voting", 0.0) + sum(r[3] for r in results)
        self.timings["fitting"] = self.timings.get("fitting", 0.0) + sum(r[4] for r in results)
        return layers


_ACTIVE: tuple | None = None


def _on_plane(xy: np.ndarray, z: float) -> np.ndarray:
    """Points (x, y) of the plane ``z`` as 3D points of the build frame."""
    return np.column_stack([xy, np.full(len(xy), float(z))])


def _slice_in_worker(z: float):
    slicer, keep_votes = _ACTIVE
    return slicer._slice_one(float(z), keep_votes)


def slice_cloud(cloud: Cloud, *, layer_height: float | None = None, layers: int | None = None,
                z_values=None, params: SliceParams | None = None, progress: ProgressFn = None,
                keep_votes: bool = False, z_start: float | None = None) -> SliceResult:
    """Slice a cloud into layers of smooth closed B-spline contours.

    Parameters
    ----------
    cloud : Cloud
        Build frame, mm.
    layer_height : float, mm, optional
        Planes at ``zmin + (i + 1/2) layer_height``.
    layers : int, optional
        Number of evenly spaced planes (instead of ``layer_height``).
    z_values : array of float, mm, optional
        Explicit plane heights (instead of both).
    params : SliceParams, optional
    keep_votes : bool
        Keep each layer's votes (for previews and diagnostics).
    z_start : float, mm, optional
        A slab boundary there instead of at the cloud's bottom
        (:func:`plane_heights`).

    Returns
    -------
    SliceResult
    """
    t = time.perf_counter()
    slicer = Slicer(cloud, params, progress)
    z = cloud.points[:, 2]
    if z_values is None:
        z_values = plane_heights(float(z.min()), float(z.max()), layer_height, layers, z_start)
    result_layers = slicer.slice_at(z_values, keep_votes=keep_votes)
    slicer.timings["total"] = time.perf_counter() - t
    # voting/fitting are summed over worker processes (CPU time, not wall time)
    return SliceResult(result_layers, params=slicer.resolved, frame=cloud.frame_dict(),
                       timings=dict(slicer.timings))
