"""The Stanford bunny scan -> slanted thick-layer slabs and contour wires, with the CadQuery plugin.

Run it in CQ-editor (it shows the slabs and the contours), or in plain Python::

    .venv/bin/python samples/cadquery_example.py [OUT_DIR]

which writes ``OUT_DIR/bunny_slabs.step`` (default: the current folder), one named,
coloured product per slab solid, and prints one JSON line with what it made.
Everything is in the scan's own frame, mm (the bunny's up is +y, hence ``axis="y"``).
"""

import json
import sys
import time
from pathlib import Path

import cadquery as cq

import cad_plugins.cq_thicklayer  # noqa: F401  adds thicklayer_slabs / thicklayer_contours to cq.Workplane
from cad_plugins.cq_thicklayer import assembly

CLOUD = Path(__file__).resolve().parent / "bunny.ply"  # 40,263 points, mm, up = +y
LAYER_HEIGHT = 20.0  # mm: the stock's thickness
SIDES = "slanted"  # or "vertical", "curved"

t = time.perf_counter()
# the scan's gaps (its open base, a few shadows) are closed, as `thicklayer build` does
slabs = cq.Workplane().thicklayer_slabs(CLOUD, axis="y", layer_height=LAYER_HEIGHT, sides=SIDES)
contours = cq.Workplane().thicklayer_contours(CLOUD, axis="y", layer_height=LAYER_HEIGHT)
seconds = time.perf_counter() - t

if "show_object" in globals():  # CQ-editor
    show_object(slabs, name="slabs")  # noqa: F821
    show_object(contours, name="contours", options={"color": "black"})  # noqa: F821
else:
    out_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else Path.cwd()
    step = out_dir / "bunny_slabs.step"
    assembly(slabs, name="bunny").export(str(step))
    solids = slabs.vals()
    print(json.dumps({
        "step": str(step),
        "solids": len(solids),
        "labels": [s.label for s in solids],
        "contours": len(contours.vals()),
        "seconds": round(seconds, 1),
    }))
