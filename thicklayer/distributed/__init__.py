"""Slicing clouds in parts along the build axis, on a Dask cluster (:mod:`.cluster`).

:mod:`.parts` is pure numpy/scipy (what one part computes, and the checks that its halo was wide
enough); :mod:`.cluster` drives it with Dask's ``distributed``. The result is the in-process
slicer's, contour for contour (every quantity a part derives from the whole cloud, the spacing,
noise, band and voter grid, is computed once for the whole cloud and handed to the parts).
"""
