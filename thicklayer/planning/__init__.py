"""Planning a part's slabs before the kernel builds them (numpy/scipy only, no CAD kernel).

* :mod:`.sections` - contours made compatible (shared B-spline space, seams, directions);
* :mod:`.patches` - side surfaces of slabs and chains of sections through the stack;
* :mod:`.pairing` - low-twist pairing of the sections of a ruled side;
* :mod:`.params` - :class:`~thicklayer.planning.params.BuildParams`, the builder's settings;
* :mod:`.deviation` - point-to-mesh distances and the deviation report;
* :mod:`.adaptive` - slab boundaries from a tolerance and a stock list, on measured deviation.

No module here imports CadQuery, OCP, manifold3d or trimesh (ruff's TID251 and
tests/test_architecture.py); the FreeCAD macro imports them in FreeCAD's own Python.
"""
