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
