"""The kernel room: everything that calls CadQuery/OCCT or manifold3d.

* :mod:`.sections` - contours made compatible (shared B-spline space, seams, directions);
* :mod:`.patches` - side surfaces of slabs and chains of sections through the stack;
* :mod:`.plan` - matching contours between planes, caps, splits and merges;
* :mod:`.occ` - OCCT solids, checks, tessellation; :mod:`.slabs` - building and checking slabs;
* :mod:`.timeout` - the child process that puts a time limit on kernel calls;
* :mod:`.mesh` - tessellation straight from the B-spline sides;
* :mod:`.union` - manifold3d union; :mod:`.export` - STEP/STL/3MF; :mod:`.deviation` - distances.

The public entry point is :func:`thicklayer.build.build_part`.
"""
