"""Pure numpy/scipy core: reading clouds, surfels, votes, contours, B-splines, metrics.

Nothing in this package imports a CAD kernel (CadQuery, OCP, manifold3d,
trimesh, FreeCAD); ruff's TID251 rule enforces it. It must also run inside
Debian's FreeCAD 0.20.2 Python (numpy 1.24, scipy 1.10).
"""
