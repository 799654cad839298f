"""ThickLayer inside FreeCAD: cloud -> contours -> a document of slabs -> STEP (and .FCStd).

Runs in FreeCAD's own Python (FreeCAD 0.20.2 on Debian: Python 3.11, numpy 1.24,
scipy 1.10). Reading and slicing are :mod:`thicklayer.core` (pure numpy/scipy);
every piece of geometry is made with FreeCAD's ``Part`` module: the contours
are ``Part.BSplineCurve`` built from their poles and knots (periodic, exact, no
re-approximation), the slab sides ``Part.makeLoft`` through them. CadQuery and
OCP are never imported in FreeCAD's process.

Frame: the document is in the cloud file's own frame and mm (the build frame is
mapped back with ``Cloud.to_input_frame``, a rigid motion applied to the poles,
so curves stay exact), so the slabs sit on a Points object made from the same file.

Use it through ``ThickLayer.FCMacro`` (GUI, or ``freecadcmd`` with the
``THICKLAYER_*`` environment variables); :func:`build_document` is the same
without any user interface.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field, replace

import FreeCAD
import numpy as np
import Part

from thicklayer.core import cubic
from thicklayer.core.checks import check_layer_height
from thicklayer.core.geometry import point_in_polygon
from thicklayer.core.io import cloud_from_array, read_cloud
from thicklayer.core.planes import section_heights, slab_planes
from thicklayer.core.slicer import SliceParams, Slicer
from thicklayer.core.types import Cloud, Contour
from thicklayer.errors import InputError, LoftError, ThickLayerError
from thicklayer.planning.sections import (
    best_roll,  # numpy/scipy only: no CAD kernel in FreeCAD's process
)

SIDES = ("vertical", "slanted", "curved")
UNITS = ("mm", "cm", "m", "in")

#: Environment variables of the headless macro, and what each holds.
ENVIRONMENT = {
    "THICKLAYER_CLOUD": "cloud file to read (required)",
    "THICKLAYER_OUT": "STEP file to write; the .FCStd document is saved beside it (required)",
    "THICKLAYER_LAYER_HEIGHT": "slab thickness, mm",
    "THICKLAYER_LAYERS": "number of slabs (instead of THICKLAYER_LAYER_HEIGHT)",
    "THICKLAYER_TOLERANCE": "unequal slabs instead of a layer height: each within this 99th-percentile distance "
                            "of the cloud, mm (as thicklayer build --tolerance)",
    "THICKLAYER_STOCK": "sheet thicknesses you have, mm, comma separated: every slab one of them (with "
                        "THICKLAYER_TOLERANCE or THICKLAYER_LAYERS)",
    "THICKLAYER_SIDES": "vertical | slanted | curved (default slanted)",
    "THICKLAYER_UNITS": "mm | cm | m | in, units of the file (default mm)",
    "THICKLAYER_AXIS": "build direction in the file's frame (default z), or auto: the direction needing the "
                       "fewest slabs at THICKLAYER_TOLERANCE (else the lowest estimated deviation), as --axis auto",
    "THICKLAYER_CLOSE_GAPS": "0 to refuse contours left open by gaps in the scan instead of closing them (default 1)",
    "THICKLAYER_PATH": "folder holding the thicklayer package (optional)",
}

#: Slab colours, cycled (r, g, b in [0, 1]).
COLOURS = ((0.85, 0.65, 0.40), (0.55, 0.70, 0.85), (0.60, 0.80, 0.55), (0.85, 0.55, 0.55))


@dataclass
class Settings:
    """What to build.

    Attributes
    ----------
    layer_height : float, mm, or None
        Slab thickness (give this or ``layers``).
    layers : int or None
        Number of slabs over the part's height.
    sides : {"vertical", "slanted", "curved"}
    units : {"mm", "cm", "m", "in"}
        Units of the cloud's coordinates.
    axis : str
        Build direction in the cloud's frame (``"z"``, ``"-y"``, ``"0,1,0"``).
    curved_sections : int
        Contours sliced inside each slab for ``sides="curved"`` (1: mid-height).
    close_gaps : bool
        Close contours left open by gaps in the scan (``SliceParams.close_gaps``),
        as ``thicklayer build`` does by default; if False an open contour where a
        slab needs one is an error (``thicklayer build --no-close-gaps``).
    tolerance : float, mm, or None
        Unequal slabs instead of ``layer_height``: as few as can be, each within this
        99th-percentile distance of the cloud (:mod:`thicklayer.planning.adaptive`; the
        planner's estimate: the macro does not measure the built part and replan, as
        ``build_part`` does).
    stock : tuple of float, mm, or None
        Every slab one of these thicknesses (with ``tolerance``, or ``layers``: the most
        accurate that many). Slabs so chosen are named with their thickness (``layer_003_12mm``).
    """

    layer_height: float | None = None
    layers: int | None = None
    sides: str = "slanted"
    units: str = "mm"
    axis: str = "z"
    curved_sections: int = 1
    close_gaps: bool = True
    tolerance: float | None = None
    stock: tuple | None = None

    @property
    def adaptive(self) -> bool:
        return self.tolerance is not None or self.stock is not None

    def check(self) -> "Settings":
        if self.sides not in SIDES:
            raise InputError(f"sides must be one of {', '.join(SIDES)}, got {self.sides!r}")
        if self.units not in UNITS:
            raise InputError(f"units must be one of {', '.join(UNITS)}, got {self.units!r}")
        if self.tolerance is not None and not (np.isfinite(self.tolerance) and self.tolerance > 0):
            raise InputError(f"tolerance must be a positive number of mm, got {self.tolerance:g}")
        if self.adaptive:
            if self.layer_height is not None:
                raise InputError("give a layer height or a tolerance / stock list, not both",
                                 hint="a layer height gives equal slabs; a tolerance chooses the thicknesses")
            if (self.tolerance is None) == (self.layers is None):
                raise InputError("with a stock list give a tolerance (mm) or a number of layers, one of them")
        elif (self.layer_height is None) == (self.layers is None):
            raise InputError("give a layer height (mm) or a number of layers, one of them")
        return self


#: The dialog's fields (and :func:`settings_from_form`'s keys), what each holds.
FORM = {
    "slabs": '"layer height" (equal slabs of layer_height) or "tolerance" (unequal slabs within tolerance)',
    "layer_height": "slab thickness, mm (slabs = layer height)",
    "tolerance": "each slab within this 99th-percentile distance of the cloud, mm (slabs = tolerance)",
    "stock": "sheet thicknesses you have, mm, comma separated, or empty (slabs = tolerance)",
    "sides": "vertical | slanted | curved",
    "units": "mm | cm | m | in",
    "axis": "build direction: x, y, z, -y, three numbers 0,1,0, or auto",
    "close_gaps": "close contours left open by gaps in the scan (True / False)",
}


def stock_list(text: str, name: str = "stock") -> tuple | None:
    """Stock thicknesses from ``"6, 9,12"`` (None for empty); a clear error naming ``name`` otherwise."""
    text = (text or "").strip()
    if not text:
        return None
    try:
        return tuple(float(v) for v in text.replace(";", ",").split(",") if v.strip())
    except ValueError:
        raise InputError(f"{name}={text!r} is not a list of thicknesses in mm",
                         hint="e.g. 6,9,12,18,25") from None


def settings_from_form(values: dict) -> Settings:
    """:class:`Settings` from the dialog's values (keys of ``FORM``), checked: what the dialog's OK does.

    The same path serves a script: ``settings_from_form({"slabs": "tolerance", "tolerance": 0.5,
    "stock": "6,12", "axis": "auto"})``.
    """
    unknown = sorted(set(values) - set(FORM))
    if unknown:
        raise InputError(f"unknown setting(s) {', '.join(unknown)}", hint="use " + ", ".join(FORM))
    mode = str(values.get("slabs", "layer height")).strip().lower()
    if mode not in ("layer height", "tolerance"):
        raise InputError(f"slabs must be 'layer height' or 'tolerance', got {mode!r}")
    adaptive = mode == "tolerance"
    s = Settings(layer_height=None if adaptive else float(values.get("layer_height", 10.0)),
                 tolerance=float(values["tolerance"]) if adaptive and values.get("tolerance") is not None else None,
                 stock=stock_list(str(values.get("stock", "") or "")) if adaptive else None,
                 sides=str(values.get("sides", "slanted")), units=str(values.get("units", "mm")),
                 axis=str(values.get("axis", "z")).strip() or "z", close_gaps=bool(values.get("close_gaps", True)))
    if adaptive and s.tolerance is None:
        raise InputError("slabs = tolerance needs a tolerance (mm)")
    return s.check()


def read_for(path: str, s: Settings) -> Cloud:
    """The cloud file read as ``s`` says; ``axis="auto"`` picks the build direction
    (:func:`thicklayer.planning.orientation.read_auto`) and the cloud's ``axis_lines`` say why."""
    if s.axis.strip().lower() == "auto":
        from thicklayer.planning.orientation import read_auto

        cloud, _ = read_auto(path, s.units, tolerance=s.tolerance, layer_height=s.layer_height, layers=s.layers,
                             sides=s.sides)
        return cloud
    return read_cloud(path, units=s.units, axis=s.axis)


def settings_from_env(env=None) -> tuple[str, str, Settings]:
    """Cloud path, STEP path and :class:`Settings` from ``THICKLAYER_*`` variables (see ``ENVIRONMENT``)."""
    env = os.environ if env is None else env
    cloud, out = env.get("THICKLAYER_CLOUD", ""), env.get("THICKLAYER_OUT", "")
    if not cloud:
        raise InputError("THICKLAYER_CLOUD is not set", hint="set it to the cloud file to slice")
    if not out:
        raise InputError("THICKLAYER_OUT is not set", hint="set it to the STEP file to write, e.g. part.step")
    if not out.lower().endswith((".step", ".stp")):
        raise InputError(f"THICKLAYER_OUT={out!r} is not a STEP file name", hint="end it in .step or .stp")

    def number(name, kind):
        text = env.get(name, "").strip()
        if not text:
            return None
        try:
            return kind(text)
        except ValueError:
            raise InputError(f"{name}={text!r} is not a {'whole ' if kind is int else ''}number") from None

    stock = stock_list(env.get("THICKLAYER_STOCK", ""), "THICKLAYER_STOCK")
    s = Settings(layer_height=number("THICKLAYER_LAYER_HEIGHT", float), layers=number("THICKLAYER_LAYERS", int),
                 tolerance=number("THICKLAYER_TOLERANCE", float), stock=stock,
                 sides=env.get("THICKLAYER_SIDES", "slanted").strip().lower() or "slanted",
                 units=env.get("THICKLAYER_UNITS", "mm").strip().lower() or "mm",
                 axis=env.get("THICKLAYER_AXIS", "z").strip() or "z",
                 close_gaps=env.get("THICKLAYER_CLOSE_GAPS", "1").strip().lower() not in ("0", "false", "no", "off"))
    if s.layer_height is None and s.layers is None and not s.adaptive:
        raise InputError("set THICKLAYER_LAYER_HEIGHT (mm) or THICKLAYER_LAYERS (or THICKLAYER_TOLERANCE)")
    return cloud, out, s.check()


# ---------------------------------------------------------------------------
# curves
# ---------------------------------------------------------------------------

def bspline_curve(contour: Contour, z: float, cloud: Cloud | None) -> Part.BSplineCurve:
    """The contour at height ``z`` (build frame) as an exact ``Part.BSplineCurve`` in the input frame.

    Without ``cloud`` the curve stays in the build frame.

    A closed contour becomes a periodic curve on its distinct poles with the knots
    of its domain (all of multiplicity 1); an open one a clamped curve. Moving the
    poles rigidly to the input frame moves the curve exactly.
    """
    k = int(contour.degree)
    poles2 = contour.poles if contour.periodic else np.asarray(contour.control_points, float)
    n = len(poles2)
    p3 = np.column_stack([poles2, np.full(n, float(z))])
    if cloud is not None:
        p3 = cloud.to_input_frame(p3)
    poles = [FreeCAD.Vector(*map(float, p)) for p in p3]
    curve = Part.BSplineCurve()
    if contour.periodic:
        knots = [float(v) for v in np.asarray(contour.knots, float)[k:k + n + 1]]
        curve.buildFromPolesMultsKnots(poles, [1] * (n + 1), knots, True, k)
    else:
        knots, mults = np.unique(np.asarray(contour.knots, float), return_counts=True)
        curve.buildFromPolesMultsKnots(poles, [int(m) for m in mults], [float(v) for v in knots], False, k)
    return curve


def contour_wire(contour: Contour, z: float, cloud: Cloud) -> Part.Wire:
    return Part.Wire([bspline_curve(contour, z, cloud).toShape()])


# ---------------------------------------------------------------------------
# planning: which contours loft together
# ---------------------------------------------------------------------------
# thicklayer.kernel.plan does this for build_part, but it needs manifold3d (not in FreeCAD's
# Python), so the macro has this small overlap pairing with the same rules: slabs between
# consecutive planes; one-to-one matches are lofted (ruled, or smooth through mid-slab
# contours for curved sides); a contour matched by none ends inside the slab at the height
# found by bisection, with a flat cap; splits and merges are the union of one ruled loft per
# overlapping pair; holes are matched among holes and cut.

#: Bisection steps for the height where a contour ends inside a slab (to h / 2**CAP_STEPS).
CAP_STEPS = 4


@dataclass
class Loft:
    """Sections ``[(z, contour), ...]`` (build frame, increasing z) lofted into one solid."""

    sections: list
    ruled: bool


@dataclass
class SolidPlan:
    """One solid of a slab: the union of ``adds`` minus the union of ``cuts`` (lists of Loft)."""

    adds: list
    cuts: list = field(default_factory=list)


@dataclass
class SlabPlan:
    index: int
    z0: float
    z1: float
    solids: list
    contours: list  # [(z, contour), ...] shown in the layer's group
    named_thickness: bool = False  # slabs of a tolerance or stock list: the name says the thickness

    @property
    def name(self) -> str:
        if self.named_thickness:
            from thicklayer.planning.adaptive import slab_name

            return slab_name(self.index, self.z1 - self.z0)
        return f"layer_{self.index:03d}"


def overlap(a: Contour, b: Contour) -> float:
    """Fraction of the smaller contour's samples inside the other one (0 when the regions are apart)."""
    pa, pb = a.sample(256), b.sample(256)
    return float(max(point_in_polygon(pa, pb).mean(), point_in_polygon(pb, pa).mean()))


def links(lower: list[Contour], upper: list[Contour], h: float) -> np.ndarray:
    """Which lower contour continues into which upper one: overlap, else the nearest one closer than ``h``."""
    link = np.array([[overlap(a, b) > 0 for b in upper] for a in lower], bool).reshape(len(lower), len(upper))
    for i in np.flatnonzero(~link.any(axis=1)) if len(upper) else []:
        free = np.flatnonzero(~link.any(axis=0))
        if len(free):
            d = [np.min(np.linalg.norm(lower[i].poles[:, None] - upper[j].poles[None], axis=2)) for j in free]
            if min(d) < h:
                link[i, free[int(np.argmin(d))]] = True
    return link


def components(link: np.ndarray) -> list[tuple[list[int], list[int]]]:
    """Connected components (lower indices, upper indices) of a lower x upper link matrix."""
    nl, nu = link.shape
    label = list(range(nl + nu))

    def root(k):
        while label[k] != k:
            label[k] = label[label[k]]
            k = label[k]
        return k

    for i, j in zip(*np.nonzero(link)):
        label[root(int(i))] = root(nl + int(j))
    groups: dict = {}
    for k in range(nl + nu):
        groups.setdefault(root(k), []).append(k)
    return [([k for k in g if k < nl], [k - nl for k in g if k >= nl]) for g in groups.values()]


def best_match(c: Contour, candidates: list[Contour]) -> Contour | None:
    ov = [overlap(c, x) for x in candidates]
    return candidates[int(np.argmax(ov))] if ov and max(ov) > 0 else None


def simple(c: Contour) -> bool:
    """Does the contour bound a valid face (it does not cross itself)? Near a tip the votes are few."""
    return Part.Face(Part.Wire([bspline_curve(c, 0.0, None).toShape()])).isValid()


def shrunk(c: Contour, factor: float) -> Contour:
    """The contour scaled about its pole centroid (exact: the poles are scaled)."""
    cp = np.asarray(c.control_points, float)
    centre = c.poles.mean(axis=0)
    return replace(c, control_points=centre + factor * (cp - centre))


#: Samples per contour for matching seams.
SEAM_SAMPLES = 256


def seam_matched(lower: Contour, upper: Contour) -> Contour:
    """``upper`` with its seam moved (a whole number of spans: exact) to line up with ``lower``'s.

    A ruled or smooth loft joins the two curves' starts, so seams on opposite
    sides twist the side through itself (OCCT still calls the solid valid, and
    a fuse of two such lofts falls into pieces). The shift chosen is the one
    that brings the two curves, each about its own centroid and sampled evenly
    in parameter, closest together (the kernel's :func:`best_roll`). Contours
    that are not uniform periodic cubics are returned as they are.
    """
    if not (cubic.is_uniform_periodic(lower.degree, lower.knots, lower.closed, len(lower.control_points))
            and cubic.is_uniform_periodic(upper.degree, upper.knots, upper.closed, len(upper.control_points))):
        return upper
    shift, _ = best_roll(lower.sample(SEAM_SAMPLES), upper.sample(SEAM_SAMPLES))
    n = len(upper.poles)
    k = int(round(shift * n / SEAM_SAMPLES)) % n
    if k == 0:
        return upper
    poles = np.roll(upper.poles, -k, axis=0)
    return replace(upper, control_points=np.vstack([poles, poles[:3]]))


def seams_matched(sections: list) -> list:
    """[(z, contour), ...] with every contour's seam lined up with the one below it."""
    out = list(sections[:1])
    for z, c in sections[1:]:
        out.append((z, seam_matched(out[-1][1], c)))
    return out


def slab_bounds(zmin: float, zmax: float, s: Settings) -> np.ndarray:
    """Slab planes, as ``build_part`` puts them: ``zmin + i h`` from zmin to the first at or above zmax."""
    return slab_planes(zmin, zmax, s.layer_height, s.layers)


class Planner:
    """Slices the heights the slabs need (each once) and decides every slab's lofts."""

    def __init__(self, slicer: Slicer, s: Settings):
        self.slicer, self.s = slicer, s
        z = slicer.cloud.points[:, 2]
        self.extent = (float(z.min()), float(z.max()))
        self._cache: dict[float, list[Contour]] = {}
        self.adaptive = None  # the AdaptivePlan, with a tolerance or stock list
        if s.adaptive:
            from thicklayer.planning.adaptive import AdaptivePlanner

            planner = AdaptivePlanner(lambda zs: [layer.contours for layer in slicer.slice_at(np.asarray(zs, float))],
                                      slicer.cloud.points, s.sides, s.tolerance, s.stock)
            self.adaptive = planner.plan(count=s.layers)
            self.bounds = np.asarray(self.adaptive.planes, float)
        else:
            self.bounds = slab_bounds(*self.extent, s)

    def contours(self, heights, probe: bool = False) -> list[list[Contour]]:
        """Contours at each height (sliced once per height).

        An open contour (a gap in the scan) raises, as in ``build_part``; a
        ``probe`` (cap bisection) leaves open ones out instead.
        """
        heights = [float(v) for v in heights]
        todo = sorted({v for v in heights if v not in self._cache})
        if todo:
            for v, layer in zip(todo, self.slicer.slice_at(todo)):
                self._cache[v] = layer.contours
        if not probe:
            for v in heights:
                self._check(v, self._cache[v])
        return [[c for c in self._cache[v] if c.closed] for v in heights]

    def _check(self, z: float, contours: list[Contour]) -> None:
        """A slab needs these contours: each closed and not crossing itself."""
        for k, c in enumerate(contours):
            if not c.closed:
                raise LoftError(f"contour {k} at z = {z:.2f} mm (build frame) is open (a gap in the scan); "
                                "a slab side cannot be built on it",
                                hint="close the gaps (leave THICKLAYER_CLOSE_GAPS unset or 1, or tick "
                                     "the dialog's checkbox), or fill the scan's gap")
            if not simple(c):
                raise LoftError(f"contour {k} at z = {z:.2f} mm (build frame) crosses itself",
                                hint="try another layer height, or a larger pole spacing to smooth the contours")

    def plan(self, progress=None) -> list[SlabPlan]:
        b = self.bounds
        n = len(b) - 1
        if self.s.sides == "vertical":
            zm = section_heights(b, *self.extent)  # where slice_cloud cuts: inside the part, also in an end slab
            mids = self.contours(zm)
            plans = [self._vertical(i, mids[i], float(zm[i])) for i in range(n)]
        else:
            planes = self.contours(b)
            m = self.s.curved_sections if self.s.sides == "curved" else 0
            inner = [[b[i] + (b[i + 1] - b[i]) * k / (m + 1) for k in range(1, m + 1)] for i in range(n)]
            got = self.contours([z for zs in inner for z in zs])
            mids = [list(zip(inner[i], got[i * m:(i + 1) * m])) for i in range(n)]
            plans = [self._slab(i, planes[i], planes[i + 1], mids[i]) for i in range(n)]
        for p in plans:
            p.named_thickness = self.adaptive is not None
        if progress:
            progress("plan", n, n)
        return plans

    def _vertical(self, i: int, mid: list[Contour], zm: float) -> SlabPlan:
        z0, z1 = float(self.bounds[i]), float(self.bounds[i + 1])
        solids = [SolidPlan([Loft([(z0, c), (z1, c)], True)]) for c in mid if not c.hole]
        for c in mid:
            if c.hole:
                _attach_hole(solids, c, [Loft([(z0, c), (z1, c)], True)])
        return SlabPlan(i, z0, z1, solids, [(zm, c) for c in mid])

    def _slab(self, i: int, lower: list[Contour], upper: list[Contour], mids: list) -> SlabPlan:
        z0, z1 = float(self.bounds[i]), float(self.bounds[i + 1])
        solids: list[SolidPlan] = []
        for hole in (False, True):
            lo_c = [c for c in lower if c.hole == hole]
            up_c = [c for c in upper if c.hole == hole]
            link = links(lo_c, up_c, z1 - z0)
            for lo, up in components(link):
                if lo and up and len(lo) + len(up) == 2:  # one to one
                    a, b = lo_c[lo[0]], up_c[up[0]]
                    inner = [(z, best_match(a, [c for c in cs if c.hole == hole])) for z, cs in mids]
                    smooth = bool(inner) and all(c is not None and best_match(c, up_c) is b for _, c in inner)
                    lofts = [Loft([(z0, a)] + (inner if smooth else []) + [(z1, b)], not smooth)]
                elif lo and up:  # split or merge
                    lofts = [Loft([(z0, lo_c[p]), (z1, up_c[q])], True) for p, q in zip(*np.nonzero(link))
                             if p in lo and q in up]
                else:  # ends inside the slab
                    lofts = [self._cap(c, z0, z1) for c in (lo_c[k] for k in lo)] + \
                            [self._cap(c, z1, z0) for c in (up_c[k] for k in up)]
                if hole:
                    _attach_hole(solids, lo_c[lo[0]] if lo else up_c[up[0]], lofts)
                else:
                    solids.append(SolidPlan(lofts))
        shown = [(z0, c) for c in lower] + [(z, c) for z, cs in mids for c in cs] + [(z1, c) for c in upper]
        return SlabPlan(i, z0, z1, solids, shown)

    def _cap(self, c: Contour, zp: float, zq: float) -> Loft:
        """A contour at plane ``zp`` that ends before plane ``zq``: ruled through the contours that
        continue it (found by bisection) to the last one, flat cap there."""
        lo, hi, last, found = zp, zq, c, []
        for _ in range(CAP_STEPS):
            z = 0.5 * (lo + hi)
            hit = best_match(last, [x for x in self.contours([z], probe=True)[0] if x.hole == c.hole and simple(x)])
            if hit is None:
                hi = z
            else:
                last, lo = hit, z
                found.append((z, hit))
        if not found:  # gone before the first probe: half-size contour half-way there
            found = [(zp + 0.5 * (hi - zp), shrunk(c, 0.5))]
        return Loft(sorted([(zp, c)] + found, key=lambda t: t[0]), True)


def _attach_hole(solids: list[SolidPlan], hole: Contour, lofts: list[Loft]) -> None:
    """Give a hole's lofts to the solid whose outer contours overlap it."""
    for sp in solids:
        if any(overlap(hole, c) > 0 for lf in sp.adds for _, c in lf.sections):
            sp.cuts.extend(lofts)
            return


# ---------------------------------------------------------------------------
# solids
# ---------------------------------------------------------------------------

def loft_solid(loft: Loft, cloud: Cloud, where: str) -> Part.Shape:
    """One valid solid through the sections; holes (clockwise) are lofted counter-clockwise, as tools."""
    sections = seams_matched(loft.sections)
    wires = [contour_wire(c.reversed() if c.hole else c, z, cloud) for z, c in sections]
    try:
        shape = Part.makeLoft(wires, True, loft.ruled, False)
    except Exception as exc:  # Part.OCCError and friends
        raise LoftError(f"{where}: FreeCAD's loft failed ({exc})",
                        hint="try sides='slanted' or another layer height") from None
    solids = shape.Solids
    if len(solids) != 1 or not solids[0].isValid():
        raise LoftError(f"{where}: the loft is not one valid solid ({len(solids)} solids)",
                        hint="try sides='slanted' or another layer height")
    return solids[0]


#: Fuzzy tolerance of the booleans, mm: lofts of a split share their end faces exactly, and
#: without it OCCT's fuse leaves fragments there.
FUZZY = 1e-3


def plan_solids(plan: SolidPlan, cloud: Cloud, where: str) -> list[Part.Shape]:
    """The solid(s) of one SolidPlan: lofts fused (overlapping, so into one solid), holes cut."""
    adds = [loft_solid(lf, cloud, where) for lf in plan.adds]
    shape = adds[0]
    if len(adds) > 1:
        shape = adds[0].fuse(adds[1:], FUZZY).removeSplitter()
        if len(shape.Solids) != 1:
            raise LoftError(f"{where}: the union of the lofts of a split or merge is {len(shape.Solids)} "
                            "pieces, not one", hint="try another layer height")
    if plan.cuts:
        cuts = [loft_solid(lf, cloud, where + " (hole)") for lf in plan.cuts]
        shape = shape.cut(cuts, FUZZY).removeSplitter()
    out = list(shape.Solids)
    if not out or not all(s.isValid() for s in out):
        raise LoftError(f"{where}: the union of lofts is empty or invalid", hint="try another layer height")
    return out


@dataclass
class Report:
    """What :func:`build_document` made."""

    layers: int = 0
    solids: int = 0
    contours: int = 0
    objects: list = field(default_factory=list)  # the slab features, in order
    seconds: float = 0.0
    adaptive: object = None  # the AdaptivePlan of a tolerance or stock list


def build_document(doc, cloud: Cloud, s: Settings, progress=None) -> Report:
    """Slice ``cloud`` and add a group per layer (contour wires and slab solids) to ``doc``."""
    t = time.perf_counter()
    s.check()
    if not s.adaptive:
        check_layer_height(cloud, s.layer_height, s.layers, axis_name=s.axis)
    planner = Planner(Slicer(cloud, SliceParams(close_gaps=s.close_gaps)), s)
    plans = planner.plan(progress)
    rep = Report(layers=len(plans), adaptive=planner.adaptive)
    for plan in plans:
        group = doc.addObject("App::DocumentObjectGroup", plan.name)
        for k, (z, c) in enumerate(plan.contours):
            obj = doc.addObject("Part::Feature", f"{plan.name}_contour_{k:02d}")
            obj.Shape = contour_wire(c, z, cloud)
            obj.Label = f"{plan.name}_contour_{k:02d} (z={z:.2f} mm{', hole' if c.hole else ''})"
            group.addObject(obj)
            rep.contours += 1
        n = 0
        for sp in plan.solids:
            for solid in plan_solids(sp, cloud, f"{plan.name} ({plan.z0:.2f}-{plan.z1:.2f} mm)"):
                obj = doc.addObject("Part::Feature", f"{plan.name}_slab_{n}")
                obj.Shape = solid
                group.addObject(obj)
                if FreeCAD.GuiUp:
                    obj.ViewObject.ShapeColor = COLOURS[plan.index % len(COLOURS)]
                rep.objects.append(obj)
                n += 1
        rep.solids += n
        if progress:
            progress("slabs", plan.index + 1, len(plans))
    doc.recompute()
    rep.seconds = time.perf_counter() - t
    return rep


def export_step(report: Report, step_path: str) -> str:
    """Write the slab solids (named ``layer_000_slab_0``, ...) to STEP; returns the absolute path."""
    import Import

    if not report.objects:
        raise ThickLayerError("no slab was made: every layer came out empty",
                              hint="check the units and axis, or use a smaller layer height")
    step_path = os.path.abspath(step_path)
    folder = os.path.dirname(step_path)
    if not os.path.isdir(folder):
        raise ThickLayerError(f"cannot write {step_path}: folder {folder} does not exist")
    Import.export(report.objects, step_path)
    if not os.path.isfile(step_path) or os.path.getsize(step_path) == 0:
        raise ThickLayerError(f"FreeCAD did not write {step_path}")
    return step_path


def save_beside(doc, step_path: str) -> str:
    """Save ``doc`` as the ``.FCStd`` beside the STEP file; returns its path."""
    fcstd = os.path.splitext(os.path.abspath(step_path))[0] + ".FCStd"
    doc.saveAs(fcstd)
    return fcstd


# ---------------------------------------------------------------------------
# entry points
# ---------------------------------------------------------------------------

def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def run_headless(env=None) -> int:
    """The ``freecadcmd`` path: inputs from the environment, one line out, exit code back."""
    try:
        cloud_path, out, s = settings_from_env(env)
        cloud = read_for(cloud_path, s)
        doc = FreeCAD.newDocument("ThickLayer")
        rep = build_document(doc, cloud, s)
        export_step(rep, out)
        fcstd = save_beside(doc, out)
    except Exception as exc:
        name = "" if isinstance(exc, ThickLayerError) else f"{type(exc).__name__}: "
        sys.stdout.write(f"ThickLayer: error: {name}{_one_line(exc)}\n")
        return 1
    plan = "" if rep.adaptive is None else f" ({rep.adaptive.summary()[0]}, estimated)"
    choice = getattr(cloud, "axis_choice", None)
    axis = "" if not choice else (f", axis auto: {choice[0].axis_text} (of {len(choice)} directions; next "
                                  + ", ".join(c.axis_text for c in choice[1:3]) + ")")
    sys.stdout.write(f"ThickLayer: wrote {out} and {fcstd}: {rep.solids} solids in {rep.layers} layers{plan}, "
                     f"{rep.contours} contours, {s.sides} sides{axis}, in {rep.seconds:.1f} s\n")
    return 0


def main(found: str | None = None) -> None:
    """Entry point of ``ThickLayer.FCMacro``: the dialog in the GUI, the environment in ``freecadcmd``."""
    if FreeCAD.GuiUp and not os.environ.get("THICKLAYER_CLOUD"):
        run_gui()
        return
    code = run_headless()
    sys.stdout.flush()
    sys.stderr.flush()
    if not FreeCAD.GuiUp:
        os._exit(code)  # freecadcmd would exit 0 whatever happened


def points_cloud(obj, units: str, axis: str, tolerance: float | None = None) -> Cloud:
    """A Cloud from a FreeCAD ``Points::Feature`` (its points in document coordinates)."""
    pts = np.array([(p.x, p.y, p.z) for p in obj.Points.Points], float)
    if not len(pts):
        raise InputError(f"{obj.Label}: the Points object has no points")
    if axis.strip().lower() == "auto":  # as read_for: the direction rank_axes puts first
        from thicklayer.planning.orientation import DEFAULT_LAYERS, rank_axes

        raw = cloud_from_array(pts, units=units, axis="z", source=obj.Label)
        ranking = rank_axes(raw.points, tolerance=tolerance, layers=None if tolerance is not None else DEFAULT_LAYERS)
        cloud = cloud_from_array(pts, units=units, axis=ranking[0].direction, source=obj.Label)
        cloud.axis_choice = ranking
        return cloud
    return cloud_from_array(pts, units=units, axis=axis, source=obj.Label)


# ---------------------------------------------------------------------------
# GUI (only imported where FreeCAD.GuiUp)
# ---------------------------------------------------------------------------

CLOUD_FILTER = "Point clouds (*.ply *.xyz *.csv *.txt *.asc *.pcd *.las *.laz *.conf);;All files (*)"


def _dialog(QtGui, default_step: str):
    """The options dialog: slabs by a layer height or by a tolerance (with a stock list), sides, units,
    axis (or auto), STEP file. Returns (dialog, read-back); the read-back is :func:`settings_from_form`."""
    dlg = QtGui.QDialog()
    dlg.setWindowTitle("ThickLayer")
    form = QtGui.QFormLayout(dlg)
    mode = QtGui.QComboBox()
    mode.addItems(["layer height", "tolerance"])
    mode.setToolTip("layer height: equal slabs; tolerance: as few unequal slabs as keep each within it")
    height = QtGui.QDoubleSpinBox()
    height.setRange(0.1, 10000.0)
    height.setDecimals(2)
    height.setSuffix(" mm")
    height.setValue(10.0)
    tolerance = QtGui.QDoubleSpinBox()
    tolerance.setRange(0.01, 1000.0)
    tolerance.setDecimals(2)
    tolerance.setSuffix(" mm")
    tolerance.setValue(1.0)
    tolerance.setToolTip(FORM["tolerance"])
    stock = QtGui.QLineEdit("")
    stock.setPlaceholderText("any thickness (or e.g. 6,9,12,18,25)")
    stock.setToolTip(FORM["stock"])

    for widget, name in ((mode, "slabs"), (height, "layer_height"), (tolerance, "tolerance"), (stock, "stock")):
        widget.setObjectName(name)  # the FORM key each field fills

    def switch(_=None):
        by_tol = mode.currentText() == "tolerance"
        height.setEnabled(not by_tol)
        tolerance.setEnabled(by_tol)
        stock.setEnabled(by_tol)

    mode.currentIndexChanged.connect(switch)
    switch()
    sides = QtGui.QComboBox()
    sides.addItems(list(SIDES))
    sides.setCurrentIndex(SIDES.index("slanted"))
    units = QtGui.QComboBox()
    units.addItems(list(UNITS))
    axis = QtGui.QLineEdit("z")
    axis.setToolTip("Build direction in the cloud's frame: x, y, z, -y, three numbers 0,1,0, or auto "
                    "(the direction needing the fewest slabs)")
    axis.setObjectName("axis")
    gaps = QtGui.QCheckBox("Close contours left open by gaps in the scan")
    gaps.setChecked(True)
    step = QtGui.QLineEdit(default_step)
    browse = QtGui.QPushButton("...")
    row = QtGui.QHBoxLayout()
    row.addWidget(step)
    row.addWidget(browse)

    def pick():
        path, _ = QtGui.QFileDialog.getSaveFileName(dlg, "STEP file", step.text(), "STEP (*.step *.stp)")
        if path:
            step.setText(path)

    browse.clicked.connect(pick)
    form.addRow("Slabs by", mode)
    form.addRow("Layer height", height)
    form.addRow("Tolerance (p99)", tolerance)
    form.addRow("Stock thicknesses", stock)
    form.addRow("Sides", sides)
    form.addRow("Units of the cloud", units)
    form.addRow("Build axis", axis)
    form.addRow("", gaps)
    form.addRow("STEP file", row)
    buttons = QtGui.QDialogButtonBox(QtGui.QDialogButtonBox.Ok | QtGui.QDialogButtonBox.Cancel)
    buttons.accepted.connect(dlg.accept)
    buttons.rejected.connect(dlg.reject)
    form.addRow(buttons)

    def values():
        s = settings_from_form({"slabs": mode.currentText(), "layer_height": height.value(),
                                "tolerance": tolerance.value(), "stock": stock.text(), "sides": sides.currentText(),
                                "units": units.currentText(), "axis": axis.text(), "close_gaps": gaps.isChecked()})
        return s, step.text().strip()

    return dlg, values


def run_gui() -> None:
    """Selected Points object (or a cloud file asked for) -> dialog -> slabs in a document -> STEP."""
    import FreeCADGui
    from PySide import QtCore, QtGui

    selected = [o for o in FreeCADGui.Selection.getSelection() if o.isDerivedFrom("Points::Feature")]
    path = ""
    if not selected:
        path, _ = QtGui.QFileDialog.getOpenFileName(None, "ThickLayer: cloud to slice", "", CLOUD_FILTER)
        if not path:
            return
    base = os.path.splitext(path)[0] if path else os.path.join(os.path.expanduser("~"), selected[0].Name)
    dlg, values = _dialog(QtGui, base + "_slabs.step")
    if not dlg.exec_():
        return
    QtGui.QApplication.setOverrideCursor(QtCore.Qt.WaitCursor)
    try:
        s, step = values()
        if not step.lower().endswith((".step", ".stp")):
            raise InputError(f"{step!r} is not a STEP file name", hint="end it in .step or .stp")
        if selected:
            cloud = points_cloud(selected[0], s.units, s.axis, s.tolerance)
            doc = selected[0].Document
        else:
            cloud = read_for(path, s)
            doc = FreeCAD.newDocument("ThickLayer")
        rep = build_document(doc, cloud, s)
        step = export_step(rep, step)
        fcstd = save_beside(doc, step) if not selected else "(not saved: the Points object's document)"
        FreeCADGui.SendMsgToActiveView("ViewFit")
    except Exception as exc:
        QtGui.QApplication.restoreOverrideCursor()
        QtGui.QMessageBox.critical(None, "ThickLayer", _one_line(exc))
        return
    QtGui.QApplication.restoreOverrideCursor()
    extra = "" if rep.adaptive is None else "\n" + "\n".join(rep.adaptive.summary()) + "\n(estimated, not measured)"
    choice = getattr(cloud, "axis_choice", None)
    if choice:
        extra += f"\nBuild axis (auto): {choice[0].axis_text}"
    QtGui.QMessageBox.information(None, "ThickLayer",
                                  f"{rep.solids} slab solids in {rep.layers} layers ({rep.seconds:.1f} s).\n"
                                  f"STEP: {step}\nDocument: {fcstd}{extra}")
