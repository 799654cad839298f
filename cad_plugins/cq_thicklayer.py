"""The thicklayer CadQuery plugin: importing it adds two methods to ``cq.Workplane``.

>>> import cadquery as cq
>>> import cad_plugins.cq_thicklayer                      # the one import
>>> part = cq.Workplane().thicklayer_slabs("samples/bunny.ply", axis="y",
...                                        layer_height=20, sides="slanted")  # doctest: +SKIP
>>> wires = cq.Workplane().thicklayer_contours("samples/bunny.ply", axis="y", layer_height=20)  # doctest: +SKIP

``thicklayer_slabs(cloud, layer_height=|layers=|tolerance=, stock=, sides=, units=, axis=, **build_options)``
    a new Workplane whose stack holds one ``cq.Solid`` per slab solid (``tolerance`` / ``stock``:
    unequal slabs as ``thicklayer build --tolerance / --stock``, labelled ``layer_003_12mm``);
``thicklayer_contours(cloud, layer_height=|layers=|z_values=, units=, axis=)``
    a new Workplane whose stack holds every layer's contours as exact B-spline wires.

``cloud`` is a file path, an (n, 3) array (in ``units``) or a thicklayer Cloud.
Results are in the cloud's input frame, mm (global coordinates; the
Workplane's plane is not used). Both work in CQ-editor (``show_object(part)``)
and in plain Python. The same as plain functions, ``assembly`` (named,
coloured slabs for STEP) and ``extend(cls)`` (opt in for another Workplane
class without this import's side effect) are in :mod:`cad_plugins.cq_functions`
and re-exported here.
"""

from __future__ import annotations

import cadquery as cq

from .cq_functions import (  # noqa: F401  re-exported
    METHODS,
    as_cloud,
    assembly,
    contour_edge,
    contour_wires,
    extend,
    input_location,
    slabs,
    thicklayer_contours,
    thicklayer_slabs,
    volume,
)


def register() -> None:
    """Add the methods to ``cq.Workplane`` (done on import; cadquery-plugins' ``register()`` spelling)."""
    extend(cq.Workplane)


register()
