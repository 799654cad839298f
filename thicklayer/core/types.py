"""Typed results of the core: clouds, votes, contours, layers, slice results.

Frames and units
----------------
Everything is float64 millimetres. The *build frame* has its z axis along the
build direction and its origin near the cloud's centre (far-from-origin
coordinates are recentred). ``Cloud.to_input_frame`` maps build-frame points
back to where the input file had them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import cubic

if TYPE_CHECKING:
    from scipy.interpolate import BSpline

SCHEMA_VERSION = 1

#: Millimetres per declared unit (of a cloud file, or of a :class:`Cloud`'s input frame).
UNIT_SCALE = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4}


@dataclass
class Cloud:
    """A point cloud in the build frame.

    Attributes
    ----------
    points : (n, 3) float64, mm
        Points in the build frame (z = build direction), recentred.
    rotation : (3, 3) float64
        ``p_build = rotation @ (p_input_mm - offset)``.
    offset : (3,) float64, mm
        Input-frame point that became the build-frame origin.
    normals : (n, 3) float64 or None
        Normals from the file, in the build frame, if it had them.
    views : (n, 3) float64 or None
        (n, 3) float64 unit vectors in the build frame, the scanner's viewing
        direction at each point (sign not significant), from range scans whose
        viewpoint the file records; None otherwise.
    source : str
        File the cloud came from (or ``"<array>"``).
    units : str
        Units the input was declared in (``mm``, ``cm``, ``m``, ``in``).
    notes : list of str
        What was cleaned on reading (dropped NaN rows, duplicates, ...).
    """

    points: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normals: np.ndarray | None = None
    views: np.ndarray | None = None
    source: str = "<array>"
    units: str = "mm"
    notes: list[str] = field(default_factory=list)

    def __post_init__(self):
        """Check every field (array_likes become float64 arrays); :class:`~thicklayer.errors.InputError` if one
        cannot be used. Rows are not cleaned here: :func:`~thicklayer.core.io.cloud_from_array` does that."""
        from ..errors import InputError
        from .checks import as_points

        if not isinstance(self.source, (str, os.PathLike)):
            raise InputError(f"Cloud: source must be a str (a file name or a label), got {_short(self.source)}")
        self.source = str(self.source)
        self.points = np.ascontiguousarray(as_points(self.points, "Cloud"))
        n = len(self.points)
        if n == 0:
            raise InputError("Cloud: points is empty", hint="a cloud needs points; give an (n, 3) array, n >= 1")
        _finite_rows(self.points, "points", "drop those rows, or make the cloud with cloud_from_array(points), "
                                            "which drops them")
        self.rotation = _fixed(self.rotation, (3, 3), "rotation")
        r = self.rotation
        if not (np.allclose(r @ r.T, np.eye(3), rtol=0.0, atol=1e-9) and np.linalg.det(r) > 0):
            raise InputError("Cloud: rotation must be a proper rotation matrix (orthonormal, determinant +1)",
                             hint="use thicklayer.core.io.build_rotation(axis), or leave it out (identity)")
        self.offset = _fixed(self.offset, (3,), "offset")
        for name in ("normals", "views"):
            vec = getattr(self, name)
            if vec is None:
                continue
            vec = as_points(vec, "Cloud", name)
            if len(vec) != n:
                raise InputError(f"Cloud: {len(vec):,} {name} for {n:,} points", hint=f"give one row of {name} "
                                 "per point, or None")
            _finite_rows(vec, name, f"give finite {name}, or None")
            length = np.linalg.norm(vec, axis=1)
            if not np.all(length > 0):
                raise InputError(f"Cloud: {int(np.count_nonzero(length == 0)):,} of the {name} are zero vectors",
                                 hint=f"give non-zero {name}, or None")
            setattr(self, name, vec / length[:, None])
        if not isinstance(self.units, str) or self.units not in UNIT_SCALE:
            raise InputError(f"Cloud: units must be one of {', '.join(map(repr, UNIT_SCALE))}, got {_short(self.units)}",
                             hint="the points themselves are always mm; units records what the input was in")
        if not isinstance(self.notes, (list, tuple)) or not all(isinstance(t, str) for t in self.notes):
            raise InputError(f"Cloud: notes must be a list of str, got {_short(self.notes)}")
        self.notes = list(self.notes)

    def __len__(self) -> int:
        return len(self.points)

    def to_input_frame(self, pts: np.ndarray) -> np.ndarray:
        """Map build-frame points (n, 3) back to the input frame (mm)."""
        pts = np.asarray(pts, dtype=float)
        return pts @ self.rotation + self.offset

    def frame_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "units": self.units,
            "rotation": self.rotation.tolist(),
            "offset_mm": self.offset.tolist(),
        }


def _finite_rows(arr: np.ndarray, name: str, hint: str) -> None:
    from ..errors import InputError
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise InputError(f"Cloud: {int(bad.sum()):,} row(s) of {name} hold NaN or inf (the first is row "
                         f"{int(np.argmax(bad))})", hint=hint)


def _fixed(value, shape: tuple, name: str) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (a Cloud field), or InputError."""
    from ..errors import InputError
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != shape or not np.all(np.isfinite(arr)):
        raise InputError(f"Cloud: {name} must be a finite {shape} array of numbers, got {_short(value)}")
    return arr


def _short(value) -> str:
    """``repr(value)`` on one line, clipped (for messages)."""
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:60] + "..."


@dataclass
class Votes:
    """Votes cast onto one slicing plane (paper, section 4).

    Attributes
    ----------
    positions : (v, 2) float64, mm
        Vote positions (x, y) on the plane.
    tangents : (v, 2) float64
        Unit contour tangents at the votes (sign arbitrary).
    weights : (v,) float64
        Vote weights alpha in (0, 1].
    source : (v,) int64
        Index of the cloud point that cast each vote.
    """

    positions: np.ndarray
    tangents: np.ndarray
    weights: np.ndarray
    source: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)

    def subset(self, mask) -> "Votes":
        return Votes(self.positions[mask], self.tangents[mask], self.weights[mask], self.source[mask])

    @classmethod
    def empty(cls) -> "Votes":
        return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.int64))


@dataclass
class Contour:
    """One contour of one layer, an exact B-spline in the plane.

    ``scipy.interpolate.BSpline(knots, control_points, degree)`` evaluated over
    ``[knots[degree], knots[-degree-1]]`` traces the whole contour. A closed
    contour is a periodic B-spline written out with its first ``degree``
    control points repeated at the end (so it is C^(degree-1) at the seam);
    an open one is clamped. A contour with sharp corners has a knot of
    multiplicity ``degree`` at each (C0 there, C^(degree-1) elsewhere,
    :mod:`thicklayer.core.corners`); closed, it is clamped with its seam at
    a corner and its last control point equal to its first.

    Guarantees: outer contours run counter-clockwise seen from +z, holes
    clockwise. ``closed`` is False only when the scan left a gap wider than
    the separation tolerance and closing was not asked for.

    Attributes
    ----------
    degree : int
    knots : (m,) float64
    control_points : (m - degree - 1, 2) float64, mm
    closed : bool
    hole : bool
        True for an inner boundary (material outside it).
    parent : int or None
        Index, in the same layer, of the contour directly enclosing this one.
    residuals : (v,) float64, mm
        Distances from the contour's votes to the fitted curve.
    weights : (v,) float64
        The votes' weights (same order as ``residuals``).
    """

    degree: int
    knots: np.ndarray
    control_points: np.ndarray
    closed: bool = True
    hole: bool = False
    parent: int | None = None
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))

    # -- evaluation -------------------------------------------------------
    @property
    def domain(self) -> tuple[float, float]:
        k = self.degree
        return float(self.knots[k]), float(self.knots[-k - 1])

    def _uniform_spans(self) -> np.ndarray | None:
        """Span coefficients when this is a uniform periodic cubic (the slicer's curves), else None."""
        cp = np.asarray(self.control_points, float)
        if cubic.is_uniform_periodic(self.degree, self.knots, self.closed, len(cp)):
            return cubic.span_coefficients(cp[:-3])
        return None

    @property
    def periodic(self) -> bool:
        """True for a closed contour written as a periodic B-spline (unclamped ends), False for a
        clamped one (open, or closed with its seam at a corner)."""
        k = self.degree
        t = np.asarray(self.knots, float)
        return bool(self.closed and t[0] < t[k])

    def corner_params(self) -> np.ndarray:
        """Parameters of the interior knots of multiplicity ``degree`` or more (the C0 corners),
        and for a clamped closed contour its seam (the domain's start)."""
        k = self.degree
        a, b = self.domain
        vals, mults = np.unique(np.asarray(self.knots, float), return_counts=True)
        inner = vals[(mults >= k) & (vals > a) & (vals < b)]
        if self.closed and not self.periodic:
            inner = np.concatenate([[a], inner])
        return inner

    def bspline(self) -> BSpline:
        from scipy.interpolate import BSpline  # (lazily: a slice of closed curves never needs it)

        return BSpline(np.asarray(self.knots, float), np.asarray(self.control_points, float), self.degree, extrapolate=False)

    def evaluate(self, u: np.ndarray) -> np.ndarray:
        """Points (len(u), 2) at parameters ``u`` (clipped to the domain)."""
        return self._evaluate(u, self._uniform_spans())

    def _evaluate(self, u: np.ndarray, coeffs: np.ndarray | None) -> np.ndarray:
        """:meth:`evaluate` with this curve's :meth:`_uniform_spans` at hand."""
        a, b = self.domain
        u = np.clip(np.asarray(u, float), a, b)
        if coeffs is not None:
            return cubic.evaluate(coeffs, u)
        return self.bspline()(u)

    def sample(self, n: int = 400, endpoint: bool | None = None) -> np.ndarray:
        """``n`` points evenly spaced in parameter; closed contours omit the repeated end."""
        a, b = self.domain
        if endpoint is None:
            endpoint = not self.closed
        u = np.linspace(a, b, n, endpoint=endpoint)
        coeffs = self._uniform_spans()
        if coeffs is None and n > 1:
            # a corner is sampled exactly: the nearest sample moves onto it
            for c in self.corner_params():
                u[int(np.argmin(np.abs(u - c)))] = c
        return self._evaluate(u, coeffs)

    @property
    def poles(self) -> np.ndarray:
        """Distinct control points: for a closed contour, without the wrapped copies."""
        cp = np.asarray(self.control_points, float)
        if not self.closed:
            return cp
        return cp[: -self.degree] if self.periodic else cp[:-1]

    def signed_area(self, n: int = 2000) -> float:
        """Enclosed area, mm^2 (positive when counter-clockwise).

        Exact: span by span for the uniform periodic cubics, otherwise Gauss
        quadrature of Green's theorem on every knot span (exact for degree
        up to 3; ``n`` is kept for the callers that pass it).
        """
        coeffs = self._uniform_spans()
        if coeffs is not None:
            return cubic.signed_area(coeffs)
        a, b = self.domain
        t = np.unique(np.clip(np.asarray(self.knots, float), a, b))
        x, wq = np.polynomial.legendre.leggauss(max(3, self.degree))
        mid, half = 0.5 * (t[1:] + t[:-1]), 0.5 * np.diff(t)
        u = (mid[:, None] + half[:, None] * x[None, :]).ravel()
        spl = self.bspline()
        p, d = spl(u), spl(u, 1)
        f = (p[:, 0] * d[:, 1] - p[:, 1] * d[:, 0]).reshape(len(mid), -1)
        area = 0.5 * float(((f @ wq) * half).sum())
        if not self.closed:  # closed by the chord from its end back to its start
            (x0, y0), (x1, y1) = self.evaluate(np.array([a, b]))
            area += 0.5 * float(x1 * y0 - y1 * x0)
        return area

    @property
    def area(self) -> float:
        """Enclosed area, mm^2 (always positive)."""
        return abs(self.signed_area())

    def length(self, n: int = 2000) -> float:
        p = self.sample(n, endpoint=True)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    def reversed(self) -> "Contour":
        """The same curve run the other way (parameter u -> a + b - u)."""
        a, b = self.domain
        t = (a + b) - np.asarray(self.knots, float)[::-1]
        cp = np.asarray(self.control_points, float)[::-1].copy()
        return Contour(self.degree, t, cp, self.closed, self.hole, self.parent,
                       self.residuals, self.weights)

    # -- JSON ------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        res = np.asarray(self.residuals, float)
        return {
            "degree": int(self.degree),
            "knots": np.asarray(self.knots, float).ravel().tolist(),
            "control_points": np.asarray(self.control_points, float).reshape(-1, 2).tolist(),
            "closed": bool(self.closed),
            "hole": bool(self.hole),
            "parent": self.parent,
            "area_mm2": self.area if self.closed else 0.0,
            "residual_median_mm": float(np.median(res)) if res.size else None,
            "residual_max_mm": float(res.max()) if res.size else None,
            "votes": int(res.size),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Contour":
        return cls(int(d["degree"]), np.asarray(d["knots"], float),
                   np.asarray(d["control_points"], float).reshape(-1, 2),
                   bool(d.get("closed", True)), bool(d.get("hole", False)), d.get("parent"))


@dataclass
class Layer:
    """All contours of one slicing plane ``z`` (mm, build frame)."""

    index: int
    z: float
    contours: list[Contour] = field(default_factory=list)
    votes: Votes | None = None
    #: what the slicer found worth saying about this plane (a face lying in it, ...)
    notes: list[str] = field(default_factory=list)

    @property
    def outers(self) -> list[Contour]:
        return [c for c in self.contours if not c.hole]

    @property
    def holes(self) -> list[Contour]:
        return [c for c in self.contours if c.hole]

    @property
    def area(self) -> float:
        """Material area of the section: outer areas minus hole areas, mm^2."""
        return float(sum(c.area * (-1 if c.hole else 1) for c in self.contours if c.closed))

    def to_dict(self) -> dict[str, Any]:
        d = {"index": self.index, "z": float(self.z), "contours": [c.to_dict() for c in self.contours]}
        if self.notes:
            d["notes"] = list(self.notes)
        return d


@dataclass
class SliceResult:
    """Layers of a sliced cloud, the parameters used and where the frame is."""

    layers: list[Layer]
    params: dict[str, Any] = field(default_factory=dict)
    frame: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def notes(self) -> list[str]:
        """Every layer's notes, in layer order."""
        return [n for layer in self.layers for n in layer.notes]

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": "thicklayer.contours",
            "version": SCHEMA_VERSION,
            "units": "mm",
            "frame": self.frame,
            "params": self.params,
            "layers": [layer.to_dict() for layer in self.layers],
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SliceResult":
        layers = [Layer(int(L.get("index", i)), float(L["z"]), [Contour.from_dict(c) for c in L["contours"]],
                        notes=[str(n) for n in L.get("notes", [])])
                  for i, L in enumerate(d["layers"])]
        return cls(layers, dict(d.get("params", {})), dict(d.get("frame", {})))
