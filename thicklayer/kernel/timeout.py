"""A time limit around CAD-kernel calls that can hang: they run in a child process.

OCCT calls cannot be interrupted from Python, so the kernel work runs in one
forked child that serves calls one at a time; the parent waits at most
``timeout`` seconds for each answer and kills the child if it does not come
(a new child is forked for the next call). Results and errors travel back
pickled; shapes travel as OCCT binary BRep bytes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import threading
import traceback
from typing import Any, Callable

from ..children import as_worker
from ..errors import LoftError, ThickLayerError


def _serve(jobs, results, parent: int) -> None:  # pragma: no cover - runs in the child
    as_worker(parent)
    while True:
        try:
            msg = jobs.recv()
        except EOFError:
            return
        if msg is None:
            return
        fn, args = msg
        try:
            results.send(("ok", fn(*args)))
        except ThickLayerError as e:
            results.send(("error", (type(e).__name__, e.message, e.hint)))
        except BaseException as e:  # noqa: BLE001 - every kernel failure goes back to the parent
            results.send(("crash", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"))


def _send_all(outbox, conn) -> None:
    while True:
        item = outbox.get()
        try:
            conn.send(item)
        except (BrokenPipeError, OSError):
            return
        if item is None:
            conn.close()
            return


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
        self._pending: list = []  # in-process mode: calls not run yet

    def __enter__(self) -> "KernelProcess":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:  # an error or an interrupt: the child's work is not wanted, end it now
            self._kill()
        self.close()

    def _start(self) -> None:
        ctx = mp.get_context("fork")
        job_r, job_w = ctx.Pipe(duplex=False)
        res_r, res_w = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_serve, args=(job_r, res_w, os.getpid()), daemon=True)
        self._proc.start()
        job_r.close()
        res_w.close()
        self._conn = res_r
        # jobs go out from a thread: a large job and a large result in flight at once
        # must not block each other on full pipes
        self._outbox = queue.Queue()
        self._sender = threading.Thread(target=_send_all, args=(self._outbox, job_w), daemon=True)
        self._sender.start()

    def close(self) -> None:
        if self._proc is not None:
            self._outbox.put(None)
            self._sender.join(2.0)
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
            self._outbox.put(None)
            self._conn.close()
        self._proc = self._conn = None

    def call(self, fn: Callable[..., Any], *args, where: str = "kernel call") -> Any:
        """Run ``fn(*args)`` in the child and return its result (after any submitted calls)."""
        self.submit(fn, *args)
        return self.collect(where)

    def submit(self, fn: Callable[..., Any], *args) -> None:
        """Queue ``fn(*args)`` in the child; :meth:`collect` returns the results in order."""
        if self.timeout is None:
            self._pending.append((fn, args))
            return
        if self._proc is None or not self._proc.is_alive():
            self._start()
        self._outbox.put((fn, args))

    def collect(self, where: str = "kernel call") -> Any:
        """The result of the oldest submitted call; LoftError naming ``where`` on timeout or failure."""
        if self.timeout is None:
            fn, args = self._pending.pop(0)
            return fn(*args)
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
