"""A time limit around CAD-kernel calls that can hang: they run in a child process.

OCCT calls cannot be interrupted from Python, so the kernel work runs in one
forked child that serves calls one at a time; the parent waits at most
``timeout`` seconds for each answer and kills the child if it does not come
(a new child is forked for the next call). Results and errors travel back
pickled; shapes travel as OCCT binary BRep bytes.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Any, Callable

from ..errors import LoftError, ThickLayerError


def _serve(conn) -> None:  # pragma: no cover - runs in the child
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        fn, args = msg
        try:
            conn.send(("ok", fn(*args)))
        except ThickLayerError as e:
            conn.send(("error", (type(e).__name__, e.message, e.hint)))
        except BaseException as e:  # noqa: BLE001 - every kernel failure goes back to the parent
            conn.send(("crash", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"))


class KernelProcess:
    """Runs functions in a child process with a time limit per call.

    Parameters
    ----------
    timeout : float or None, s
        Limit per call; ``None`` runs every call in this process (no limit).

    Use as a context manager; :meth:`call` raises :class:`LoftError` naming
    ``where`` when the limit is hit or the child dies.
    """

    def __init__(self, timeout: float | None):
        self.timeout = timeout
        self._proc = None
        self._conn = None

    def __enter__(self) -> "KernelProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _start(self) -> None:
        ctx = mp.get_context("fork")
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child,), daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent

    def close(self) -> None:
        if self._proc is not None:
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._proc.join(2.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._conn.close()
        self._proc = self._conn = None

    def _kill(self) -> None:
        if self._proc is not None:
            self._proc.kill()
            self._proc.join()
            self._conn.close()
        self._proc = self._conn = None

    def call(self, fn: Callable[..., Any], *args, where: str = "kernel call") -> Any:
        if self.timeout is None:
            return fn(*args)
        if self._proc is None or not self._proc.is_alive():
            self._start()
        self._conn.send((fn, args))
        if not self._conn.poll(self.timeout):
            self._kill()
            raise LoftError(f"{where}: the CAD kernel did not finish within {self.timeout:g} s",
                            hint="try sides='slanted', another layer height or z_start, "
                                 "or a larger kernel_timeout")
        try:
            status, payload = self._conn.recv()
        except EOFError:
            self._kill()
            raise LoftError(f"{where}: the CAD kernel process died", hint="try sides='slanted' or another layer height")
        if status == "ok":
            return payload
        if status == "error":
            from .. import errors

            name, message, hint = payload
            raise getattr(errors, name, LoftError)(message, hint)
        raise LoftError(f"{where}: the CAD kernel failed: {payload}",
                        hint="try sides='slanted' or another layer height")
