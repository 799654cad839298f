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
from .arguments import as_cloud, check_z_values
from .checks import check_surface_like
from .contours import fit_layer, nest
from .implicit import ImplicitSurface, plane_anchors, reconcile
from .limits import PARAM_RANGES, neighbours_refusal, refusal
from .planes import slice_heights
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
    implicit_check : bool
        Check every plane's voted contours against the zero level of the
        surfels' implicit surface (:mod:`thicklayer.core.implicit`): drop a
        contour that does not lie on the surface, and take the zero-level
        loop where the votes miss it or leave it open (near-horizontal or
        sharp geometry). On by default.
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
    implicit_check: bool = True

    def __post_init__(self):
        """Refuse a value outside its range (:data:`~thicklayer.core.limits.PARAM_RANGES`) on construction."""
        for name in PARAM_RANGES:
            value = getattr(self, name)
            why = None if value is None else refusal(name, value, f"SliceParams.{name}")
            if why:
                default = "None, derived from the cloud" if SliceParams.__dataclass_fields__[name].default is None \
                    else SliceParams.__dataclass_fields__[name].default
                raise InputError(why, hint=f"leave {name} out for the default ({default})")
        for flag in ("close_gaps", "implicit_check"):
            if not isinstance(getattr(self, flag), (bool, np.bool_)):
                default = SliceParams.__dataclass_fields__[flag].default
                raise InputError(f"SliceParams.{flag} must be True or False, got {getattr(self, flag)!r}",
                                 hint=f"leave {flag} out for the default ({default})")


def voxel_subsample(points: np.ndarray, cell: float, origin: np.ndarray | None = None,
                    reduce: bool | None = None) -> np.ndarray:
    """Indices of one point per voxel of side ``cell`` (the lowest index), sorted; all if cell is tiny.

    The grid starts at ``origin`` (default: the points' lowest corner). ``reduce`` forces the
    decision (default: keep every point when the voxels would keep more than 80 % of them);
    a part of a cloud (:mod:`thicklayer.distributed`) passes the whole cloud's origin and decision.
    """
    n = len(points)
    if not cell > 0 or reduce is False:
        return np.arange(n)
    first = voxel_firsts(points, cell, points.min(0) if origin is None else origin)
    if first is None or (reduce is None and len(first) > 0.8 * n):  # hardly any reduction: keep every point
        return np.arange(n)
    return np.sort(first)


def voxel_firsts(points: np.ndarray, cell: float, origin: np.ndarray) -> np.ndarray | None:
    """The lowest index of the points in each occupied voxel of side ``cell`` from ``origin``
    (None when the grid would be too large to number)."""
    key = np.floor((points - origin) / cell).astype(np.int64)
    lo = key.min(0)
    key -= lo
    dims = key.max(0) + 1
    if float(dims[0]) * dims[1] * dims[2] >= 2 ** 62:
        return None
    flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
    _, first = np.unique(flat, return_index=True)
    return first


#: The planes of ``slice_cloud`` (and of ``thicklayer slice``): one per slab that ``build_part`` makes,
#: at the middle of the slab's share of the part (:func:`thicklayer.core.planes.slice_heights`).
plane_heights = slice_heights


#: Share of the local-fit residuals beyond 3 robust sigma (stats.noise_profile)
#: above which a noisy cloud counts as merged views that disagree. Gaussian
#: noise: 0.0027; merged range scans of a sculpture (ten views): 0.039.
HEAVY_TAILS = 0.01
#: Cauchy constant of the robust surfel fit, in robust sigma (95 % efficiency
#: under Gaussian noise; a view 5 sigma off the consensus keeps 18 % weight).
ROBUST_C = 2.385
#: The narrowest section a loop of votes may be (Slicer.narrowest): this many times the noise, and
#: this many point spacings. A loop narrower than both is a sliver between two bands of votes of one
#: surface (views that disagree by about their noise); a thin wall, rib or blade is wider than that
#: (randomized family, ribs and blades 1.5-8 mm: kept at widths 0.7-8 mm, where the separation
#: floor, 1.5-9 mm, dropped them whole; merged range scans without views: unchanged)
SLIVER_NOISE = 3.0
SLIVER_SPACING = 1.5
#: scanned points looked at to tell whether the surface crosses a plane (Slicer._crossed)
CROSSING_NEIGHBOURS = 12


def resolve_params(p: SliceParams, spacing: float, spacing90: float, noise: float, noise_tail: float,
                   n_points: int, weighed: bool, source: str) -> tuple[SliceParams, float]:
    """Every ``None`` of ``p`` derived from the cloud's statistics, and the robust constant.

    ``spacing``, ``spacing90`` (mm) and ``noise`` (mm), ``noise_tail`` are those of
    :mod:`thicklayer.core.stats`; ``weighed``: the points carry view directions that the
    incidence weighting uses. Returns the resolved parameters and :attr:`Slicer.robust`.
    """
    # the given values are in range (SliceParams.__post_init__); None is derived below
    too_many = neighbours_refusal(p.neighbours, n_points, "SliceParams.neighbours")
    if too_many:
        raise InputError(f"{source}: {too_many[0]}", hint=too_many[1])
    s = max(spacing, 1e-9)
    ratio = noise / s
    k = p.neighbours
    if k is None:
        # the surfel averages the noise over its k points: grow k with the
        # squared noise-to-spacing ratio (20 when clean, 80 at ratio 0.2)
        k = int(np.clip(round(20 * (1 + 75 * ratio * ratio)), 20, 80))
        if k > n_points:  # a tiny cloud (cloud_from_array takes 4 points): no surfel fits
            raise InputError(f"{source}: {n_points:,} points are too few to slice: "
                             f"each surfel is fitted to its {k} nearest points",
                             hint="use a denser scan (a few hundred points at least)")
    ridge = p.ridge
    if ridge is None:
        ridge = 1e-6 + 10.0 * ratio * ratio
    # floors: contours closer than 1.5 mm, or detail finer than 1 mm of
    # arc, do not matter for slabs 5-50 mm thick and only cost time on
    # very dense clouds
    sep = p.separation if p.separation is not None else max(4.0 * max(spacing90, s), 1.5)
    pole = p.pole_spacing if p.pole_spacing is not None else max(2.5 * s, 1.0) * (1 + 4 * min(ratio, 1.0))
    mf = p.min_feature if p.min_feature is not None else sep
    # merged multi-view scans: where views overlap they disagree by more
    # than their noise (registration error, grazing-angle bias), which
    # shows as residuals with heavy tails. Without the views' directions
    # to weigh them by, the surfels are fitted robustly, to the views
    # that agree (merged range scans without their views, 50 planes:
    # contour -> reference p95 0.197 -> 0.175 mm)
    robust = ROBUST_C if (k > 24 and noise_tail > HEAVY_TAILS and not weighed) else 0.0
    vs = p.voter_spacing
    if vs is None:
        # clean clouds: every point votes (sparse votes leave gaps in the
        # contours); noisy dense clouds: large neighbourhoods, fewer voters
        # (not fewer still for the robust fit's second solve: at 3/4 of
        # the radius the sections of a 40k-point merged scan broke open)
        vs = s * np.sqrt(k / np.pi) / 2.0 if k > 24 else 0.0
    return replace(p, neighbours=k, ridge=ridge, separation=sep, pole_spacing=pole, min_feature=mf,
                   voter_spacing=float(vs)), robust


class Slicer:
    """Holds a cloud's surfels so that any number of planes can be sliced.

    Parameters
    ----------
    cloud : Cloud, (n, 3) array of float (mm) or path of a scan file
        In the build frame (slicing planes are z = const); an array or a path
        is made a Cloud first (:func:`~thicklayer.core.arguments.as_cloud`).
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
        cloud = as_cloud(cloud)
        if params is not None and not isinstance(params, SliceParams):
            raise InputError(f"params must be a SliceParams or None, got a {type(params).__name__}",
                             hint="e.g. SliceParams(close_gaps=True)")
        if progress is not None and not callable(progress):
            raise InputError(f"progress must be a function (stage, done, total) or None, got {progress!r}")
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
        self._implicit: ImplicitSurface | None = None
        self.voters = voxel_subsample(pts, self.params.voter_spacing)
        order = np.argsort(pts[self.voters, 2], kind="stable")
        self._order = order
        self._zsorted = pts[self.voters[order], 2]

    # -- parameters ---------------------------------------------------------
    def _resolve(self, p: SliceParams) -> SliceParams:
        weighed = self.cloud.views is not None and p.incidence_power > 0
        params, self.robust = resolve_params(p, self.spacing, self.spacing90, self.noise, self.noise_tail,
                                             len(self.cloud.points), weighed, self.cloud.source)
        return params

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
    def implicit(self) -> ImplicitSurface:
        """The surfels' implicit surface (oriented once, before any fork)."""
        if self._implicit is None:
            t = time.perf_counter()
            self._implicit = ImplicitSurface.from_surfels(self.surfels, self.spacing, self.noise,
                                                          float(self.params.voter_spacing))
            self.timings["implicit"] = time.perf_counter() - t
        return self._implicit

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
            # the surfel more (merged range scans: p95 0.224 -> 0.213 mm)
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
        at_end = self._at_end(z)
        t1 = time.perf_counter()
        crossed = self._crossed(z)
        contours = fit_layer(votes, separation=p.separation, min_feature=p.min_feature,
                             min_weight=p.min_weight, pole_spacing=p.pole_spacing,
                             close_gaps=p.close_gaps, smooth=p.smooth, support=self._support(z),
                             crossed=crossed, at_end=at_end, min_width=self.narrowest,
                             facing=self._facing(votes) if p.implicit_check else None)
        if p.implicit_check:
            # (on a plane through a near-horizontal face, whose section there is set by the scan's
            # noise (the note says so), and within a band of the scan's ends, where the end slab
            # takes the end face's section, which the scan does not cross, no closed contour is
            # dropped: trusted loops are taken where the votes break)
            contours = self._reconciled(contours, z, drop=not (notes or at_end), crossed=crossed)
        t2 = time.perf_counter()
        return contours, (votes if keep_votes else None), notes, t1 - t0, t2 - t1

    def _facing(self, votes):
        """The votes' tangents oriented alike by the implicit surface's outward normals."""
        surfel = np.searchsorted(self.voters, votes.source)  # (voters are sorted cloud indices)
        return votes.tangents * self.implicit.signs[surfel][:, None]

    @property
    def narrowest(self) -> float:
        """The mean width (mm) below which a closed loop of votes is a sliver, not a section."""
        return max(SLIVER_NOISE * self.noise, SLIVER_SPACING * self.spacing)

    def _at_end(self, z: float) -> bool:
        """Whether the plane ``z`` lies within a vote band of the scan's lowest or highest point."""
        zs = self._zsorted
        return bool(len(zs)) and (z - zs[0] < self.band or zs[-1] - z < self.band)

    def _reconciled(self, contours, z: float, drop: bool = True, crossed=None):
        """The plane's voted contours checked against the implicit surface (:func:`reconcile`);
        ``crossed``: :meth:`_crossed` of the plane, if made already."""
        p = self.params
        s = max(self.spacing, 1e-9)
        tol = max(3.0 * self.noise, 0.25 * s)
        cell = s
        anchors = plane_anchors(self.implicit, self._participants(z), z)
        kept, dropped, taken = reconcile(contours, self.implicit, z, anchors, cell=cell, tol=tol,
                                         pad=max(2.0 * cell, float(p.voter_spacing)) + cell,
                                         match=max(4.0 * tol, 2.0 * cell), deviation=max(3.0 * tol, cell),
                                         min_feature=p.min_feature,
                                         pole_spacing=p.pole_spacing, smooth=p.smooth,
                                         crossed=self._crossed(z) if crossed is None else crossed, drop=drop)
        return nest(kept) if (dropped or taken) else contours

    def slice_at(self, z_values, keep_votes: bool = False, workers: int | None = None) -> list[Layer]:
        """Contours at the heights ``z_values`` (mm, build frame).

        Layers are independent once the surfels exist, so with ``workers`` > 1
        (default: ``THICKLAYER_WORKERS`` or the CPU count, at most 4) they are
        sliced in forked worker processes; results do not depend on it.
        """
        z_values = check_z_values(z_values)
        if workers is None:
            workers = default_workers()
        elif isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers must be an integer >= 1 or None, got {workers!r}")
        self.surfels  # computed once, before any fork
        if self.params.implicit_check:
            self.implicit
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
    cloud : Cloud, (n, 3) array of float (mm) or path of a scan file
        Build frame, mm.
    layer_height : float, mm, optional
        Slab thickness: planes at ``zmin + (i + 1/2) layer_height`` (and one in
        the top slab's share of the part).
    layers : int, optional
        Number of slabs of equal thickness (instead of ``layer_height``).
    z_values : array of float, mm, optional
        Explicit plane heights (instead of both).
    params : SliceParams, optional
    keep_votes : bool
        Keep each layer's votes (for previews and diagnostics).
    z_start : float, mm, optional
        A slab boundary there instead of at the cloud's bottom.

    With ``layer_height`` or ``layers`` the planes are those of
    :func:`~thicklayer.core.planes.slice_heights`: one per slab that
    :func:`~thicklayer.build.build_part` makes from the same arguments, at the
    middle of the slab's share of the part.

    Returns
    -------
    SliceResult

    Raises
    ------
    InputError
        A cloud that is not a Cloud, an (n, 3) array or a path to a scan
        file; a bad layer height, count, ``z_start`` or ``z_values``; both
        ``z_values`` and a layer height or count.
    """
    t = time.perf_counter()
    cloud = as_cloud(cloud)
    if z_values is not None:
        if layer_height is not None or layers is not None or z_start is not None:
            raise InputError("give z_values, or layer_height / layers (and z_start), not both",
                             hint="z_values are the planes themselves")
        z_values = check_z_values(z_values)
    else:
        z = cloud.points[:, 2]
        z_values = slice_heights(float(z.min()), float(z.max()), layer_height, layers, z_start)
    slicer = Slicer(cloud, params, progress)
    result_layers = slicer.slice_at(z_values, keep_votes=keep_votes)
    slicer.timings["total"] = time.perf_counter() - t
    # voting/fitting are summed over worker processes (CPU time, not wall time)
    return SliceResult(result_layers, params=slicer.resolved, frame=cloud.frame_dict(),
                       timings=dict(slicer.timings))
