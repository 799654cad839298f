"""The kernel room: everything that calls CadQuery/OCCT or manifold3d.

* :mod:`.plan` - matching contours between planes, caps, splits and merges (on manifold3d's
  2-D ``CrossSection``); the sections and patches it plans with are :mod:`thicklayer.planning`'s;
* :mod:`.occ` - OCCT solids, checks, tessellation; :mod:`.slabs` - building and checking slabs;
* :mod:`.timeout` - the child process that puts a time limit on kernel calls;
* :mod:`.mesh` - tessellation straight from the B-spline sides;
* :mod:`.union` - manifold3d union; :mod:`.export` - STEP/STL/3MF;
* :mod:`.holes` - dowel holes cut from slabs; :mod:`.mesh_tools` - trimesh for the other rooms.

No other room imports CadQuery, OCP, manifold3d or trimesh (ruff's TID251; the plugins, tests and
bench excepted): what they need of a kernel is a function here.

The public entry point is :func:`thicklayer.build.build_part`.
"""


def load() -> None:
    """Import the CAD kernels whole (CadQuery, OCP, manifold3d), e.g. before a step that must not be
    interrupted halfway through an import."""
    import cadquery  # noqa: F401
    import manifold3d  # noqa: F401

    from . import occ  # noqa: F401
