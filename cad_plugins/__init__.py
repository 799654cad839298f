"""thicklayer inside CAD programs.

* :mod:`cad_plugins.cq_thicklayer`: the CadQuery plugin. ``import cad_plugins.cq_thicklayer``
  adds ``thicklayer_slabs`` and ``thicklayer_contours`` to ``cq.Workplane``;
  :mod:`cad_plugins.cq_functions` has the same as plain functions and ``extend(cls)``,
  without touching ``cq.Workplane``.
* ``cad_plugins/freecad/ThickLayer.FCMacro``: the FreeCAD macro (GUI and ``freecadcmd``),
  built on :mod:`cad_plugins.freecad.thicklayer_freecad`.

Importing this package imports nothing else.
"""
