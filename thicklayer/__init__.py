"""thicklayer: raw point cloud -> smooth contours -> thick slabs -> STEP/STL/3MF.

``import thicklayer`` is light: it loads numpy and scipy only. The CAD kernel
(CadQuery/OCP, manifold3d) is imported on first use of the building API.
"""

from __future__ import annotations

from .errors import ContourError, ExportError, InputError, LoftError, ThickLayerError

__version__ = "0.1.0"

__all__ = [
    "ThickLayerError", "InputError", "ContourError", "LoftError", "ExportError",
    "read_cloud", "slice_cloud", "Slicer", "SliceParams", "build_part", "__version__",
]


def __getattr__(name):  # lazy public API (PEP 562) so the kernel loads only when asked for
    if name == "read_cloud":
        from .core.io import read_cloud
        return read_cloud
    if name in ("slice_cloud", "Slicer", "SliceParams"):
        from .core import slicer
        return getattr(slicer, name)
    if name == "build_part":
        from .build import build_part
        return build_part
    raise AttributeError(f"module 'thicklayer' has no attribute {name!r}")
