"""Fabrication: from a built part to what the shop floor loads.

* :mod:`.faces` reads each slab's plan: bottom and top face curves, inner
  ends, the ruled sides a hot wire can cut, bevel ranges (numpy only);
* :mod:`.curves` and :mod:`.measure`: exact and toleranced forms of the face
  curves, distances to the exact curves and ruled sides (numpy/scipy);
* :mod:`.sheets`: a DXF and an SVG cut sheet per slab, the sheet list (CSV, JSON);
* :mod:`.hotwire`: 4-axis hot-wire G-code for ruled slabs, read back and measured;
* :mod:`.registration`: dowel pins across the joints, their holes cut from the slabs;
* :mod:`.assembly`: the STEP assembly (named slabs at their heights) or one STEP per slab;
* :mod:`.cli`: the ``sheets``, ``gcode`` and ``assembly`` commands.

Importing this package loads nothing heavy; each module loads what it needs.
"""
