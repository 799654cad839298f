"""Cut sheets: per slab a DXF and an SVG of its bottom and top contours, and a sheet list (CSV, JSON).

A sheet is the slab seen from above (+z), in the build frame's x, y, in mm,
at full scale: the bottom face's contours (``z0``) and the top face's
(``z1``) drawn over each other on their own layers, so that a laser or CNC
with a tilting head (or an operator sanding a bevel) has both edges of every
side. Layers (DXF layer names, SVG group ids, the same in both):

=================  ======================================================
``BOTTOM``         outer contours of the bottom face, counter-clockwise
``BOTTOM_HOLES``   holes of the bottom face, clockwise
``TOP``            outer contours of the top face
``TOP_HOLES``      holes of the top face
``INSIDE``         where a piece ends inside the slab (a cap, a split step),
                   with its height in the label
``DOWELS``         registration holes through the slab (circles)
``LABEL``          the slab's name, index, planes, thickness (and stock) and
                   bevel range
=================  ======================================================

Slabs of unequal thickness (a build to a tolerance or a stock list) are
named with it (``layer_003_12mm``: the files, the SVG title, the label); the
sheet list gives each slab's thickness and stock, and ``sheets.json`` its
``by_thickness`` groups (how many sheets of which thickness and stock).

Curves are exact by default: DXF ``SPLINE`` entities (the clamped cubic,
:meth:`~.curves.Curve.clamped`, flagged closed and periodic) and SVG cubic Beziers (one per knot span,
:meth:`~.curves.Curve.bezier`), which trace the builder's B-splines to
rounding. For CAM that refuses splines, ``dxf_approx`` (mm) writes closed
``LWPOLYLINE`` s instead, of line segments or (``dxf_arcs``) circular arcs
(bulges), within that distance of the exact curve both ways.

A contour's sharp corners stay sharp in every form: such a curve is written on
its own knots (a knot of multiplicity 3 at each corner, the SPLINE flagged
closed and planar), an SVG Bezier and a polyline vertex or arc end sits on each
corner, and the label says how many corners were kept. The curves are the
slab's faces themselves, not offset for a kerf (the hot-wire G-code offsets
its path, with miters at convex corners: :mod:`.hotwire`).

The SVG's user unit is the millimetre (``width="...mm"`` matches the
``viewBox``); SVG's y runs down, so page coordinates are ``x - ox``,
``oy - y``, with ``ox``, ``oy`` written on the root as ``data-origin-x``,
``data-origin-y`` (and in its ``<desc>``).

Every file is written atomically, and :func:`write_sheets` replaces a folder's
sheets as a set (:class:`~thicklayer.outputs.FileSet`): a run with fewer slabs
leaves no sheet of an earlier one, and an interrupted run leaves the old set.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

from ..errors import InputError
from ..outputs import FileSet, atomic_write
from .curves import Curve
from .faces import SlabFaces

#: Layer name -> (DXF colour index, SVG stroke colour).
LAYERS = {
    "BOTTOM": (1, "#e00000"),
    "BOTTOM_HOLES": (6, "#c000c0"),
    "TOP": (5, "#0000e0"),
    "TOP_HOLES": (4, "#008080"),
    "INSIDE": (8, "#808080"),
    "DOWELS": (3, "#00a000"),
    "LABEL": (7, "#000000"),
}


@dataclass(frozen=True)
class SheetOptions:
    """How curves go into the sheets.

    Attributes
    ----------
    dxf_approx : float or None, mm
        None: exact SPLINEs in the DXF. A number: polylines (or arcs) within
        that distance of the exact curves instead.
    dxf_arcs : bool
        With ``dxf_approx``: circular arcs (LWPOLYLINE bulges) instead of line segments.
    padding : float, mm
        Space around the drawing on the SVG page.
    text_height : float, mm
    """

    dxf_approx: float | None = None
    dxf_arcs: bool = False
    padding: float = 10.0
    text_height: float = 4.0

    def __post_init__(self):
        if self.dxf_approx is not None and not (math.isfinite(self.dxf_approx) and self.dxf_approx > 0):
            raise InputError(f"the DXF chord tolerance must be a positive number of mm, got {self.dxf_approx!r}",
                             hint="e.g. --dxf-approx 0.01")
        if self.dxf_arcs and self.dxf_approx is None:
            raise InputError("arcs are an approximation: give its tolerance too", hint="add --dxf-approx 0.01")


def layered_curves(faces: SlabFaces) -> list[tuple[str, Curve]]:
    """Every curve of the sheet with its layer, in drawing order."""
    out = [("BOTTOM_HOLES" if c.hole else "BOTTOM", c) for c in faces.bottom]
    out += [("TOP_HOLES" if c.hole else "TOP", c) for c in faces.top]
    out += [("INSIDE", e.curve) for e in faces.inside]
    return out


def label_lines(faces: SlabFaces, dowels: list | None = None) -> list[str]:
    """The text written on the sheet (the same in DXF and SVG)."""
    lo, hi = faces.bevel_deg or (0.0, 0.0)
    lines = [f"{faces.name}  slab {faces.index}  z {faces.z0:.6g} to {faces.z1:.6g} mm  "
             f"thickness {faces.thickness:.6g} mm" + ("" if faces.stock is None else
                                                       f"  stock {faces.stock:.6g} mm"),
             f"bevel {lo:+.1f} to {hi:+.1f} deg from vertical (+: top face overhangs)  "
             "red: bottom face, blue: top face, seen from above"]
    for z in sorted({round(e.curve.z, 6) for e in faces.inside}):
        whys = sorted({e.why for e in faces.inside if round(e.curve.z, 6) == z})
        lines.append(f"inside: {'/'.join(whys)} at z {z:.6g} mm ({z - faces.z0:.3g} mm above the bottom)")
    corners = sum(len(c.corners()) for _, c in layered_curves(faces) if c.degree == 3)
    if corners:
        lines.append(f"corners: {corners} sharp corners kept exact, each a vertex of its curve (a knot of "
                     "multiplicity 3 in the splines, C0 there); curves on the faces, not offset for a kerf")
    if dowels:
        d = dowels[0].diameter
        lines.append(f"dowel holes: {len(dowels)} x {d:g} mm through")
    return lines


# -- DXF ------------------------------------------------------------------------------
def dxf_document(faces: SlabFaces, options: SheetOptions = SheetOptions(), dowels: list | None = None):
    """An ezdxf document of one slab's sheet (units mm)."""
    import ezdxf
    from ezdxf import units

    doc = ezdxf.new("R2010", setup=True)
    doc.units = units.MM
    doc.header["$MEASUREMENT"] = 1
    doc.header["$INSUNITS"] = 4
    for name, (color, _) in LAYERS.items():
        doc.layers.add(name, color=color)
    msp = doc.modelspace()
    for layer, c in layered_curves(faces):
        attrs = {"layer": layer}
        if options.dxf_approx is None:
            if c.degree == 3:
                closed_spline(msp, c, attrs)
            else:
                msp.add_lwpolyline([(float(x), float(y)) for x, y in c.poles], format="xy", close=True,
                                   dxfattribs=attrs)
        elif options.dxf_arcs:
            v, b = c.arcs(options.dxf_approx)
            msp.add_lwpolyline([(float(x), float(y), 0.0, 0.0, float(g)) for (x, y), g in zip(v, b)],
                               format="xyseb", close=True, dxfattribs=attrs)
        else:
            v = c.polyline(options.dxf_approx)
            msp.add_lwpolyline([(float(x), float(y)) for x, y in v], format="xy", close=True, dxfattribs=attrs)
    for d in dowels or []:
        msp.add_circle((float(d.x), float(d.y)), d.diameter / 2, dxfattribs={"layer": "DOWELS"})
    box = faces.bbox()
    th = options.text_height
    for k, text in enumerate(label_lines(faces, dowels)):
        msp.add_text(text, height=th, dxfattribs={"layer": "LABEL"}).set_placement(
            (float(box[0]), float(box[1]) - 2 * th - 1.6 * th * k))
    return doc


def closed_spline(msp, c: Curve, attrs: dict):
    """Add the cubic ``c`` to ``msp`` as a closed DXF ``SPLINE``, exactly.

    The form AutoCAD writes for a closed smooth spline: the clamped B-spline
    (:meth:`~.curves.Curve.clamped`, its last control point the first one) with
    the closed and periodic flags set, so that CAM reading the flags takes it
    as one closed contour and any reader that evaluates the knots over
    ``[knots[3], knots[-4]]`` draws the builder's curve. A curve with corners
    is written on its own knots (a knot of multiplicity 3 at each corner: the
    spline passes through the corner, C0 there), flagged closed and planar.
    """
    from ezdxf.entities import Spline

    ctrl, knots = c.clamped()
    pts = [(float(x), float(y)) for x, y in ctrl]
    pts[-1] = pts[0]  # C(0) = C(n): the ends meet, bit-identical
    spline = msp.add_open_spline(pts, degree=3, knots=[float(k) for k in knots], dxfattribs=attrs)
    # a curve with corners (its own knots, a knot of multiplicity 3 at each, the seam at one) is
    # closed but not smooth at its seam: flagged closed and planar, not periodic
    spline.dxf.flags = Spline.CLOSED | (Spline.PLANAR if c.knots is not None else Spline.PERIODIC)
    return spline


def write_dxf(path, faces: SlabFaces, options: SheetOptions = SheetOptions(), dowels: list | None = None) -> Path:
    """Write one slab's DXF sheet atomically."""
    doc = dxf_document(faces, options, dowels)
    return atomic_write(path, lambda tmp: doc.saveas(tmp))


# -- SVG ------------------------------------------------------------------------------
def _fmt(v: float) -> str:
    return f"{v:.6f}".rstrip("0").rstrip(".")


def svg_path(c: Curve, ox: float, oy: float) -> str:
    """SVG path data of a curve in page coordinates (exact cubic Beziers or the polygon)."""
    def pt(p):
        return f"{_fmt(p[0] - ox)},{_fmt(oy - p[1])}"
    if c.degree == 1:
        return "M" + " L".join(pt(p) for p in c.poles) + " Z"
    b = c.bezier()
    parts = [f"M{pt(b[0, 0])}"] + [f"C{pt(s[1])} {pt(s[2])} {pt(s[3])}" for s in b]
    return " ".join(parts) + " Z"


def svg_document(faces: SlabFaces, options: SheetOptions = SheetOptions(), dowels: list | None = None) -> str:
    """One slab's SVG sheet (user unit = 1 mm)."""
    box = faces.bbox()
    pad, th = options.padding, options.text_height
    lines = label_lines(faces, dowels)
    ox, oy = float(box[0] - pad), float(box[3] + pad)
    width = box[2] - box[0] + 2 * pad
    height = box[3] - box[1] + 2 * pad + 1.6 * th * len(lines)
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:inkscape="http://www.inkscape.org/namespaces/inkscape" '
           f'width="{_fmt(width)}mm" height="{_fmt(height)}mm" viewBox="0 0 {_fmt(width)} {_fmt(height)}" '
           f'data-origin-x="{ox!r}" data-origin-y="{oy!r}">',
           f"<title>{escape(faces.name)}</title>",
           f"<desc>thicklayer cut sheet, mm, seen from above: page x = x - {ox!r}, page y = {oy!r} - y</desc>"]
    groups: dict[str, list[str]] = {}
    counts: dict[str, int] = {}
    for layer, c in layered_curves(faces):
        k = counts.get(layer, 0)
        counts[layer] = k + 1
        groups.setdefault(layer, []).append(f'<path id="{layer}-{k}" class="{layer}" d="{svg_path(c, ox, oy)}"/>')
    for k, d in enumerate(dowels or []):
        groups.setdefault("DOWELS", []).append(
            f'<circle id="DOWELS-{k}" class="DOWELS" cx="{_fmt(d.x - ox)}" cy="{_fmt(oy - d.y)}" r="{_fmt(d.diameter / 2)}"/>')
    for layer, items in groups.items():
        color = LAYERS[layer][1]
        out.append(f'<g id="{layer}" inkscape:groupmode="layer" inkscape:label="{layer}" fill="none" '
                   f'stroke="{color}" stroke-width="0.1">')
        out += items
        out.append("</g>")
    out.append('<g id="LABEL" inkscape:groupmode="layer" inkscape:label="LABEL" fill="#000000" stroke="none" '
               f'font-family="sans-serif" font-size="{_fmt(th)}">')
    y0 = box[3] - box[1] + 2 * pad
    for k, text in enumerate(lines):
        out.append(f'<text x="{_fmt(pad)}" y="{_fmt(y0 + 1.6 * th * k + th * 0.2)}">{escape(text)}</text>')
    out += ["</g>", "</svg>", ""]
    return "\n".join(out)


def write_svg(path, faces: SlabFaces, options: SheetOptions = SheetOptions(), dowels: list | None = None) -> Path:
    """Write one slab's SVG sheet atomically."""
    text = svg_document(faces, options, dowels)
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


# -- the sheet list ------------------------------------------------------------------------
LIST_FIELDS = ["index", "name", "z0_mm", "z1_mm", "thickness_mm", "stock_mm", "xmin_mm", "ymin_mm", "xmax_mm", "ymax_mm",
               "width_mm", "depth_mm", "bottom_area_mm2", "top_area_mm2", "volume_mm3", "solids", "kinds",
               "bevel_min_deg", "bevel_max_deg", "dowel_holes", "hot_wire"]


def sheet_rows(faces_list: list[SlabFaces], volumes: list[float], dowels: dict | None = None) -> list[dict]:
    """One row per slab (no nesting): thickness, outline box, face areas, volume, bevels, cut method.

    ``solids`` counts the slab's separate pieces, one solid each in the STEP assembly (pieces that touch
    where contours split or merge inside the slab are one piece, fused there: :mod:`.assembly`).
    """
    rows = []
    for f, vol in zip(faces_list, volumes):
        box = f.bbox()
        lo, hi = f.bevel_deg or (0.0, 0.0)
        rows.append({
            "index": f.index, "name": f.name, "z0_mm": f.z0, "z1_mm": f.z1, "thickness_mm": f.thickness,
            "stock_mm": f.stock,
            "xmin_mm": float(box[0]), "ymin_mm": float(box[1]), "xmax_mm": float(box[2]), "ymax_mm": float(box[3]),
            "width_mm": float(box[2] - box[0]), "depth_mm": float(box[3] - box[1]),
            "bottom_area_mm2": f.face_area(False), "top_area_mm2": f.face_area(True), "volume_mm3": float(vol),
            "solids": len(f.kinds), "kinds": "+".join(f.kinds), "bevel_min_deg": lo, "bevel_max_deg": hi,
            "dowel_holes": len((dowels or {}).get(f.index, [])),
            "hot_wire": "yes" if f.wire_refusal is None else "no",
        })
    return rows


def thickness_groups(faces_list: list[SlabFaces]) -> list[dict]:
    """The sheets a shop needs, grouped: per thickness (and stock, when a stock list chose them),
    thinnest first, how many slabs and which ones."""
    groups: dict[tuple, list[SlabFaces]] = {}
    for f in faces_list:
        groups.setdefault((round(f.thickness, 6), f.stock), []).append(f)
    return [{"thickness_mm": t, "stock_mm": st, "slabs": len(fs), "names": [f.name for f in fs]}
            for (t, st), fs in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0.0))]


def write_sheet_list(csv_path, json_path, rows: list[dict], extra: dict | None = None) -> list[Path]:
    """The sheet list as CSV (one row per slab, mm) and JSON (the rows plus ``extra``), atomically."""
    written = []
    if csv_path is not None:
        buf = io.StringIO()
        wr = csv.DictWriter(buf, fieldnames=LIST_FIELDS, lineterminator="\n")
        wr.writeheader()
        for r in rows:
            wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        text = buf.getvalue()
        written.append(atomic_write(csv_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8")))
    if json_path is not None:
        doc = {"schema": "thicklayer.sheets", "version": 1, "units": "mm", **(extra or {}), "slabs": rows}
        text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
        written.append(atomic_write(json_path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8")))
    return written


def write_sheets(folder, faces_list: list[SlabFaces], volumes: list[float],
                 options: SheetOptions = SheetOptions(), dowels: dict | None = None,
                 extra: dict | None = None) -> dict[str, list[str]]:
    """Every slab's ``<name>.dxf`` and ``<name>.svg``, and ``sheets.csv`` / ``sheets.json``, in ``folder``.

    ``dowels`` maps a slab's index to the registration holes through it.
    The folder's files are replaced as a set (:class:`~thicklayer.outputs.FileSet`): it must be new,
    empty or an earlier set (InputError otherwise). Returns the written paths by kind.
    """
    folder = Path(folder)
    out: dict[str, list[str]] = {"dxf": [], "svg": [], "list": []}
    with FileSet(folder) as fs:  # replaces an earlier set whole; refuses a folder holding other files
        for f in faces_list:
            holes = (dowels or {}).get(f.index, [])
            write_dxf(fs.path(f"{f.name}.dxf"), f, options, holes)
            write_svg(fs.path(f"{f.name}.svg"), f, options, holes)
            out["dxf"].append(str(folder / f"{f.name}.dxf"))
            out["svg"].append(str(folder / f"{f.name}.svg"))
        rows = sheet_rows(faces_list, volumes, dowels)
        write_sheet_list(fs.path("sheets.csv"), fs.path("sheets.json"), rows,
                         {"by_thickness": thickness_groups(faces_list), **(extra or {})})
        out["list"] = [str(folder / "sheets.csv"), str(folder / "sheets.json")]
    return out

