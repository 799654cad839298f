"""Progress reporting shared by the core and the kernel layer.

A progress callback is ``progress(stage: str, done: int, total: int) -> None``.
The core calls it; the command line turns it into rich progress bars. ``None``
means silent.
"""

from __future__ import annotations

from typing import Callable, Optional

ProgressFn = Optional[Callable[[str, int, int], None]]


def report(progress: ProgressFn, stage: str, done: int, total: int) -> None:
    if progress is not None:
        progress(stage, done, total)


def default_workers(limit: int = 4) -> int:
    """Worker count for parallel stages: ``THICKLAYER_WORKERS`` if set, else the CPU count (at most ``limit``)."""
    import os

    raw = os.environ.get("THICKLAYER_WORKERS")
    if raw is None:
        return max(1, min(limit, os.cpu_count() or 1))
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        from .errors import InputError

        raise InputError(f"THICKLAYER_WORKERS={raw!r} is not a positive whole number",
                         hint="set it to the number of processes to use, e.g. THICKLAYER_WORKERS=2, or unset it")
    return n
