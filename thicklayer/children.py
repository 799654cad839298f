"""Worker processes that never outlive their parent and leave signals to it.

The parallel stages fork workers (the slicer's pool, the CAD kernel's child,
:mod:`thicklayer.kernel.timeout`). Each calls :func:`as_worker` first thing:

* Ctrl-C (SIGINT, sent to the whole process group by a terminal) is ignored:
  the parent gets it too and ends its workers;
* SIGTERM gets its default action, to die at once and quietly: it is what the
  parent's pool sends its workers when it ends them;
* on Linux the worker asks the kernel to kill it when its parent dies
  (``PR_SET_PDEATHSIG``), so a parent killed with SIGKILL leaves no worker
  blocked forever on a pipe that nobody will write to.

Standard library only.
"""

from __future__ import annotations

import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int) -> None:
    """Be killed (SIGKILL) when the process ``parent`` ends; exit now if it already has."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl in this libc
            pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def as_worker(parent: int) -> None:
    """Set up a forked worker of the process ``parent`` (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent(parent)


def terminate_as_interrupt(signum, frame) -> None:
    """A SIGTERM handler for the main process: do what Ctrl-C would do there.

    It calls the SIGINT handler in place (Python's, which raises KeyboardInterrupt, or one that holds the
    interrupt for later; where SIGINT is ignored, as in a background job, it raises KeyboardInterrupt), so a plain ``kill`` unwinds the command as Ctrl-C does: workers ended, temporary
    files removed, ``interrupted`` and its exit code.
    """
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        handler(signal.SIGINT, frame)
    else:  # SIGINT ignored (a background job) or default: SIGTERM must still end the command
        raise KeyboardInterrupt
