"""One part of a cloud sliced on its own: the core heights it answers for, and a halo around them.

A part holds the points of the core heights ``[lo, hi)`` and of a halo of ``halo`` mm on either
side. Everything it computes for its core (nearest-neighbour distances, local fits, surfels, votes,
contours of the planes in the core) is local: it needs only points within a reach of the core,
which the halo must cover. Each task checks that it did (:class:`HaloTooSmall` says how much is
needed, and the driver widens the halo and asks again), so a part's answer is the whole cloud's.

The statistics the slicer derives its defaults from are sample-based (:mod:`thicklayer.core.stats`):
the driver draws the same sample indices as the in-process slicer and each part answers for the
sample points in its core. The voter grid is the whole cloud's (its origin and its keep-or-reduce
decision), and part boundaries lie on it, so no voxel is split between two parts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from scipy.spatial import cKDTree

from ..core.checks import check_surface_like
from ..core.slicer import SliceParams, Slicer, voxel_firsts, voxel_subsample
from ..core.stats import local_fit_residuals, nearest_distances
from ..core.surfels import Surfels, fit_surfels
from ..core.types import Cloud, Layer


class HaloTooSmall(Exception):
    """A part's halo did not hold every point its core's answer depends on; ``needed`` mm would."""

    def __init__(self, needed: float):
        super().__init__(float(needed))  # the one argument: pickles back to the same (a task's value)
        self.needed = float(needed)

    def __str__(self) -> str:
        return f"halo too small: {self.needed:.6g} mm needed"


@dataclass
class Part:
    """The points of one part: core heights ``[lo, hi)`` (mm, build frame), halo ``halo`` mm.

    ``index`` (m,) int64: the points' indices in the whole cloud, increasing; ``bottom`` / ``top``:
    the part holds the cloud's lowest / highest point (nothing lies beyond to need a halo for);
    ``last``: the highest part, whose core includes ``hi`` itself.
    """

    number: int
    lo: float
    hi: float
    halo: float
    points: np.ndarray
    index: np.ndarray
    views: np.ndarray | None
    normals: np.ndarray | None
    bottom: bool
    top: bool
    last: bool
    source: str

    def core(self) -> np.ndarray:
        z = self.points[:, 2]
        return (z >= self.lo) & ((z < self.hi) | self.last)

    def check_reach(self, z_low: float, z_high: float) -> None:
        """HaloTooSmall unless the part holds every point of the whole cloud from ``z_low`` to ``z_high``."""
        below = 0.0 if self.bottom else (self.lo - self.halo) - z_low
        above = 0.0 if self.top else z_high - (self.hi + self.halo)
        if below > 0 or above > 0:
            raise HaloTooSmall(self.halo + max(below, above))

    def cloud(self) -> Cloud:
        return Cloud(points=self.points, views=self.views, normals=self.normals, source=self.source)

    def tree(self) -> cKDTree:
        """The k-d tree of the part's points, built once: a part held on a worker (a future) answers
        every pass from one tree."""
        tree = self.__dict__.get("_tree")
        if tree is None:
            tree = self.__dict__["_tree"] = cKDTree(self.points)
        return tree

    def voters(self, cell: float, origin: np.ndarray, reduce: bool) -> np.ndarray:
        """:func:`~thicklayer.core.slicer.voxel_subsample` of the part's points on the whole cloud's
        grid, found once per part (every pass and every ``slice_part`` call asks for them)."""
        key = (float(cell), tuple(np.asarray(origin, float)), bool(reduce))
        got = self.__dict__.get("_voters")
        if got is None or got[0] != key:
            got = self.__dict__["_voters"] = (key, voxel_subsample(self.points, cell, origin, reduce))
        return got[1]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in _MADE_HERE}  # made where needed

    def __setstate__(self, state: dict) -> None:
        # Dask hands a task's arrays over as views of its message's buffers, which need not be aligned
        # (numpy's and scipy's loops over unaligned float64 take a slower path, the k-d tree copies them)
        self.__dict__.update({k: np.require(v, requirements="CA") if isinstance(v, np.ndarray) else v
                              for k, v in state.items()})


#: What a part computes where it is held, not sent with it.
_MADE_HERE = ("_tree", "_surfels", "_voters", "_surface_checked")


@dataclass(frozen=True)
class WholeCloud:
    """What every part needs to know of the whole cloud to slice as the whole would."""

    params: SliceParams          # resolved (no None left)
    robust: float
    spacing: float
    spacing90: float
    noise: float
    noise_tail: float
    band: float
    surfel_area: float
    origin: np.ndarray           # (3,) the voter grid's origin, mm
    reduce: bool                 # voters: one per voxel (True) or every point (False)


def snap(z: float, origin: float, cell: float, up: bool) -> float:
    """``z`` moved onto the voter grid's planes ``origin + i cell`` (down, or up), or left when cell is 0."""
    if not cell > 0:
        return float(z)
    i = (z - origin) / cell
    return float(origin + (math.ceil(i) if up else math.floor(i)) * cell)


# -- tasks: each takes a Part, returns small arrays -------------------------------------------
def guarded(task, part: Part, *args):
    """``task(part, *args)``, or the :class:`HaloTooSmall` it raised as its value (not an error:
    the driver widens the halo and asks again)."""
    try:
        return task(part, *args)
    except HaloTooSmall as e:
        return e


def sample_stats(part: Part, spacing_at: np.ndarray, noise_at: np.ndarray, k: int = 30):
    """The nearest-neighbour distances of the spacing sample and the local fits of the noise sample,
    for the sample points in this part's core (``*_at``: their positions in ``part.points``)."""
    tree = part.tree()
    d = nearest_distances(part.points, tree, spacing_at)
    z = part.points[:, 2]
    if len(spacing_at):
        part.check_reach(float((z[spacing_at] - d).min()), float((z[spacing_at] + d).max()))
    fits = local_fit_residuals(part.points, tree, noise_at, k) if len(noise_at) else None
    if len(noise_at):
        r = tree.query(part.points[noise_at], k=k)[0][:, -1]
        part.check_reach(float((z[noise_at] - r).min()), float((z[noise_at] + r).max()))
    return d, fits


def core_voxels(part: Part, cell: float, origin: np.ndarray) -> int:
    """Occupied voxels of the core (the part's boundaries lie on the grid: none is shared)."""
    core = part.points[part.core()]
    if not cell > 0 or len(core) == 0:
        return len(core)
    first = voxel_firsts(core, cell, origin)
    return len(core) if first is None else len(first)


def core_radii(part: Part, k: int, cell: float, origin: np.ndarray, reduce: bool, fit: tuple | None = None) -> np.ndarray:
    """Neighbourhood radii (distance to the k-th nearest point, the surfels' radius) of the core's voters.

    ``fit`` = (attenuation, ridge, robust): fit the surfels of all the part's voters on the way (their
    radii are these), kept with the part for its contours (:class:`PartSlicer`), so that the
    neighbourhoods are searched once. Not for incidence-weighted surfels (their weights need more).
    """
    voters = part.voters(cell, origin, reduce)
    in_core = part.core()[voters]
    if fit is None:
        core = voters[in_core]
        r = np.maximum(part.tree().query(part.points[core], k=k)[0][:, -1], 1e-12)
    else:
        surfels = fit_surfels(part.points, k=k, attenuation=fit[0], ridge=fit[1], tree=part.tree(),
                              centres=None if len(voters) == len(part.points) else voters, workers=1,
                              robust=fit[2])
        part.__dict__["_surfels"] = ((cell, tuple(np.asarray(origin, float)), reduce, k, tuple(fit)), surfels)
        core, r = voters[in_core], surfels.radius[in_core]
    z = part.points[core, 2]
    if len(r):
        part.check_reach(float((z - r).min()), float((z + r).max()))
    return r


def _kept_surfels(part: Part, whole: WholeCloud, keep: np.ndarray) -> Surfels | None:
    """The surfels :func:`core_radii` fitted to the part's voters ``keep`` (a mask), if it fitted them
    with these parameters."""
    cached = part.__dict__.get("_surfels")
    p = whole.params
    key = (p.voter_spacing, tuple(np.asarray(whole.origin, float)), whole.reduce, p.neighbours,
           (p.attenuation, p.ridge, whole.robust))
    if cached is None or cached[0] != key:
        return None
    s = cached[1]
    return Surfels(*(getattr(s, f.name)[keep] for f in fields(Surfels)))


class PartSlicer(Slicer):
    """A :class:`~thicklayer.core.slicer.Slicer` of one part, with the whole cloud's statistics."""

    def __init__(self, part: Part, whole: WholeCloud, z_low: float, z_high: float):
        """Voters (surfels) only from ``z_low - band`` to ``z_high + band``: the planes from ``z_low``
        to ``z_high`` ask for no other (``Slicer._participants``)."""
        self.cloud = part.cloud()
        self.progress = None
        self._given = whole.params
        self.timings = {}
        pts = self.cloud.points
        self.tree = part.tree()
        self.spacing, self.spacing90 = whole.spacing, whole.spacing90
        self.noise, self.noise_tail = whole.noise, whole.noise_tail
        self.params, self.robust = whole.params, whole.robust
        self._surfels = None
        self._band = whole.band
        self._point_weights = None
        self._surfel_area = whole.surfel_area
        voters = part.voters(whole.params.voter_spacing, whole.origin, whole.reduce)
        vz = pts[voters, 2]
        keep = (vz >= z_low - 2 * whole.band) & (vz <= z_high + 2 * whole.band)
        self.voters = voters[keep]
        if self.point_weights is None:
            self._surfels = _kept_surfels(part, whole, keep)
        self._order = np.argsort(pts[self.voters, 2], kind="stable")
        self._zsorted = pts[self.voters[self._order], 2]


def slice_part(part: Part, whole: WholeCloud, z_values: np.ndarray) -> list[Layer]:
    """The layers of the planes ``z_values`` (all in this part's core), as the whole cloud gives them."""
    if len(part.points) >= 30 and not part.__dict__.get("_surface_checked"):  # once per part (the planner asks often)
        check_surface_like(part.points, part.tree(), whole.spacing, whole.noise, part.source)
        part.__dict__["_surface_checked"] = True
    z_values = np.asarray(z_values, float)
    if len(z_values) == 0:
        return []
    slicer = PartSlicer(part, whole, float(z_values.min()), float(z_values.max()))
    p = whole.params
    # what the planes' answers reach: the voters within the band, their neighbourhoods (and those
    # of their neighbours when the points are weighed by incidence), the scan queries within
    # 1.5 separations
    lo, hi = float(z_values.min()) - slicer.band, float(z_values.max()) + slicer.band
    idx = slicer._order[np.searchsorted(slicer._zsorted, lo):np.searchsorted(slicer._zsorted, hi, side="right")]
    r = slicer.surfels.radius[idx] if len(idx) else np.zeros(1)
    hops = 2.0 if slicer.point_weights is not None else 1.0
    reach = max(hops * float(r.max()), 1.5 * p.separation)
    part.check_reach(lo - reach, hi + reach)
    return slicer.slice_at(z_values, workers=1)
