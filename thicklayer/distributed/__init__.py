"""Slicing clouds in parts along the build axis, on a Dask cluster (:mod:`.cluster`).

:mod:`.parts` is pure numpy/scipy (what one part computes, and the checks that its halo was wide
enough); :mod:`.cluster` drives it with Dask's ``distributed``. The result is the in-process
slicer's, contour for contour (every quantity a part derives from the whole cloud, the spacing,
noise, band and voter grid, is computed once for the whole cloud and handed to the parts).

:mod:`.building` lofts and checks a part's slabs as tasks (``build_part(scheduler=...)``), the
driver keeping their solids as BRep bytes in a spool file and writing the STEP file in batches.
"""
