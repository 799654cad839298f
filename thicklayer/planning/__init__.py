"""Planning a part's slabs before the kernel builds them (numpy/scipy only, no CAD kernel).

* :mod:`.adaptive` - slab boundaries from a tolerance and a stock list, on measured deviation.
"""
