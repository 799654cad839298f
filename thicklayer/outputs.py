"""Writing output files: one file atomically, a set of files as a set, and never over a file we did not write.

Pure standard library (the core-free command line and the kernel both use it).

One file (:func:`atomic_write`)
    The content goes to a hidden temporary file beside the target, keeping its
    extension (exporters choose the format by it), is flushed to disk, gets the
    usual permissions (``0o666`` minus the umask) and is renamed over the
    target. A failure or an interrupt removes the temporary file and leaves any
    earlier file as it was; an error names the target, never the temporary file.

A set of files in a folder (:class:`FileSet`)
    Sheets, G-code programs, pictures, slab files: the whole set is written into
    a new hidden folder beside the output folder, which is then exchanged with
    the old one in one step (``renameat2(RENAME_EXCHANGE)`` on Linux; elsewhere
    two renames), so a reader, or a run killed at any moment, sees the old set
    or the new one, never a mix, and no file of an older, larger set stays
    behind. The folder records its files in :data:`MANIFEST`; a folder holding
    anything else is not replaced.

A command's outputs together (:func:`together`)
    Inside the block every file and set is written complete to its temporary
    place; at the end they are all renamed into place (SIGINT and SIGTERM held
    for those few renames), so an interrupted command leaves all its earlier
    outputs, a finished one all new ones.

Whose file it is (:func:`check_target`, :func:`outputs_of_command`)
    A command replaces only what thicklayer wrote: a file it recognises as its
    own output (a marker in the file's header, :func:`is_ours`) or a folder
    whose manifest lists every file in it. It never writes over its input.
    The library functions (``Part.export_step`` ...) leave that policy to the
    caller; the command line turns it on with :func:`outputs_of_command`.

Temporary names carry the writer's process id (``.NAME.tmp-PID-XXXX``); a
later write to the same target removes those of processes that are gone
(a run killed with SIGKILL cannot remove its own).
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import json
import os
import re
import shutil
import sys
import tempfile
import threading
from pathlib import Path
from typing import Callable, Iterable, Iterator

#: The file in an output folder that lists the files thicklayer wrote there.
MANIFEST = ".thicklayer.json"
#: The marker thicklayer puts in its files' headers (STEP, STL, 3MF) and what :func:`is_ours` looks for.
MARKER = "thicklayer"
_COMMANDS = {"slice", "build", "preview", "info", "sheets", "gcode", "assembly"}
_FULL = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
_TMP = re.compile(r"^\.(?P<name>.+)\.(?:tmp|old)-(?P<pid>\d+)-[^/]*$")


class _Policy:
    """What the running command protects: its inputs, and the option that named each output."""

    def __init__(self, inputs: Iterable, flags: dict[Path, str] | None = None):
        self.inputs = [Path(p) for p in inputs if p is not None]
        self.flags = dict(flags or {})


_POLICY: contextvars.ContextVar[_Policy | None] = contextvars.ContextVar("thicklayer_outputs", default=None)
_UMASK_LOCK = threading.Lock()
#: The folders of the FileSets being written (absolute) -> the output folder each will become.
_STAGED: dict[Path, Path] = {}


def _errors():
    from .errors import ExportError, InputError
    return ExportError, InputError


@contextlib.contextmanager
def outputs_of_command(inputs: Iterable) -> Iterator[None]:
    """Within the block, writes refuse to replace the ``inputs`` or a file thicklayer did not write."""
    token = _POLICY.set(_Policy(inputs))
    try:
        yield
    finally:
        _POLICY.reset(token)


def _label(path: Path) -> str:
    """``--stl out/p.stl`` if the command named the output by an option, else the path."""
    policy = _POLICY.get()
    flag = policy.flags.get(Path(os.path.abspath(path))) if policy else None
    return f"{flag} {path}" if flag else str(path)


def umask() -> int:
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


# -- whose file ------------------------------------------------------------------------------------
def is_ours(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a file thicklayer wrote (by its header: STEP, STL, 3MF, JSON; a folder by its manifest)."""
    p = Path(path)
    if p.is_dir():
        return _manifest(p) is not None
    import zipfile

    try:
        suffix = p.suffix.lower()
        if suffix == ".3mf":
            with zipfile.ZipFile(p) as z, z.open("3D/3dmodel.model") as fh:
                return MARKER.encode() in fh.read(4096)
        with open(p, "rb") as fh:
            head = fh.read(4096)
    except (OSError, KeyError, zipfile.BadZipFile):
        return False
    if suffix == ".stl":
        return head.startswith(MARKER.encode())
    if suffix in (".step", ".stp"):
        return head.startswith(b"ISO-10303-21;") and f"'{MARKER}".encode() in head
    if suffix == ".json":
        m = re.match(rb'\s*\{\s*"(schema|command)"\s*:\s*"([^"]*)"', head)
        return bool(m) and (m.group(2).startswith(b"thicklayer.") if m.group(1) == b"schema"
                            else m.group(2).decode("ascii", "replace") in _COMMANDS)
    return False


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _inputs_under(folder: Path) -> list[Path]:
    policy = _POLICY.get()
    if policy is None:
        return []
    real = os.path.realpath(folder)
    return [p for p in policy.inputs if os.path.realpath(p) == real or
            os.path.realpath(p).startswith(real.rstrip(os.sep) + os.sep)]


def check_target(path: str | os.PathLike, what: str = "-o") -> Path:
    """Refuse an output path that is the command's input, or an existing file thicklayer did not write.

    Also remembers ``what`` (the option that named it) for the messages of a later write.
    Returns the path. Raises InputError.
    """
    _ExportError, InputError = _errors()
    p = Path(path)
    policy = _POLICY.get()
    if policy is not None:
        policy.flags[Path(os.path.abspath(p))] = what
        for src in policy.inputs:
            if p.exists() and _same(p, src):
                raise InputError(f"{what} {p}: is the input cloud; writing it would destroy the scan",
                                 hint=f"give the output another name, e.g. {what} {p.with_name(p.stem + '_out' + p.suffix)}")
    if p.exists() and not p.is_dir() and not is_ours(p):
        raise InputError(f"{what} {p}: exists and was not written by thicklayer; it is not replaced",
                         hint="choose another name, or delete or move that file first")
    return p


def _check_folder(folder: Path, what: str) -> None:
    """A folder a set may replace: missing, empty, or holding only the files of its manifest."""
    _ExportError, InputError = _errors()
    for src in _inputs_under(folder):
        raise InputError(f"{what} {folder}: holds the input cloud {src}; the output folder's files are replaced "
                         "as a set, which would destroy the scan",
                         hint="give a new or empty folder for the output")
    if not folder.exists():
        return
    if not folder.is_dir():
        raise InputError(f"{what} {folder}: exists and is not a folder", hint="give a new or existing folder")
    present = sorted(e.name for e in os.scandir(folder))
    listed = _manifest(folder)
    foreign = [n for n in present if n != MANIFEST and (listed is None or n not in listed)]
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise InputError(f"{what} {folder}: holds files thicklayer did not write there ({shown}); the folder's "
                         "files are replaced as a set, so it is not used",
                         hint="give a new or empty folder, or the folder of an earlier run of this command, "
                              "or move those files out")


def _manifest(folder: Path) -> set[str] | None:
    try:
        with open(folder / MANIFEST, encoding="utf-8") as fh:
            doc = json.load(fh)
        if isinstance(doc, dict) and doc.get("schema") == "thicklayer.files":
            return {str(n) for n in doc.get("files", [])}
    except (OSError, ValueError):
        pass
    return None


# -- one file --------------------------------------------------------------------------------------
def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def sweep(parent: Path, name: str) -> None:
    """Remove the temporary files and folders of ``name`` left in ``parent`` by processes that are gone."""
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return
    for e in entries:
        m = _TMP.match(e.name)
        if m and m.group("name") == name and int(m.group("pid")) != os.getpid() and not _alive(int(m.group("pid"))):
            with contextlib.suppress(OSError):
                shutil.rmtree(e.path) if e.is_dir(follow_symlinks=False) else os.unlink(e.path)


def _disk_full(exc: BaseException | None, folder: Path) -> bool:
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in _FULL:
            return True
        exc = exc.__cause__ or exc.__context__
    try:  # a writer that only says it failed (the STEP writer): look at the disk
        return shutil.disk_usage(folder).free < 1 << 16
    except OSError:
        return False


def write_error(target: Path, exc: BaseException | None, where: Path | None = None, full: bool | None = None):
    """The ExportError for a failed write of ``target`` (the disk full, or another reason), naming the target.

    ``where`` is the folder written in (a set's hidden folder), where the free space is looked at, unless
    ``full`` says already whether the disk is full."""
    ExportError, _ = _errors()
    label = _label(target)
    if _disk_full(exc, where or target.parent) if full is None else full:
        return ExportError(f"{label}: cannot write (No space left on device: the disk of "
                           f"{Path(target).parent} is full)",
                           hint="free some space there, or write the output to another disk (another -o)")
    if isinstance(exc, OSError):
        why = exc.strerror or str(exc) or type(exc).__name__
        return ExportError(f"{label}: cannot write ({why})",
                           hint="choose a folder you can write to (another -o)")
    return ExportError(f"{label}: could not write ({type(exc).__name__}: {exc})",
                       hint="choose another output path (another -o), or rerun with --debug and report it")


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None], *, shown: str | os.PathLike | None = None,
                 allow_empty: bool = False) -> Path:
    """Write a file through a temporary sibling and ``os.replace``.

    Parameters
    ----------
    path : path-like
        The target. Its folder is made if it does not exist yet.
    write : callable
        ``write(tmp)`` writes the content to ``tmp`` (a :class:`~pathlib.Path` in the same folder that
        keeps the target's extension).
    shown : path-like, optional
        The name to give in errors instead of ``path`` (a file of a :class:`FileSet` names its final place).
    allow_empty : bool
        Accept an empty file (else an empty result is an error: a writer that silently wrote nothing).

    Returns
    -------
    Path
        ``path``, complete, with mode ``0o666`` minus the umask. Inside :func:`together` it is put in
        place when the block ends.

    Raises
    ------
    ExportError
        The write failed (the message names ``shown`` or ``path``, and says when the disk is full); the
        temporary file is gone and an earlier ``path`` is unchanged. A ThickLayerError of ``write`` passes
        through; an interrupt (KeyboardInterrupt) too, after the clean-up.
    """
    ExportError, _ = _errors()
    p = Path(path)
    staged = _STAGED.get(Path(os.path.abspath(p.parent)))
    if staged is not None and shown is None:  # a file of a FileSet: name its final place
        shown = staged / p.name
    target = Path(shown) if shown is not None else p
    if not p.parent.is_dir():  # made now, when there is something to put in it (mode 0777 minus the umask)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ExportError(f"{_label(target)}: cannot make the folder {p.parent} ({e.strerror or type(e).__name__})",
                              hint="choose a folder you can write to") from None
    if _POLICY.get() is not None and shown is None:
        check_target(p, _POLICY.get().flags.get(Path(os.path.abspath(p)), "-o"))
    tmp = _stage(p, target, write, allow_empty)
    batch = _BATCH.get() if shown is None else None
    if batch is not None:
        batch.append((lambda: _replace(tmp, p, target), lambda: _remove(tmp)))
    else:
        _replace(tmp, p, target)
    return p


def _stage(p: Path, target: Path, write: Callable[[Path], None], allow_empty: bool) -> Path:
    """Write the temporary file of ``p`` (complete, synced, with its final mode) and return it."""
    from .errors import ThickLayerError
    ExportError, _ = _errors()
    sweep(p.parent, p.name)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{p.name}.tmp-{os.getpid()}-", suffix=p.suffix, dir=p.parent)
    except OSError as e:
        raise write_error(target, e, p.parent) from None
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        if not allow_empty and os.path.getsize(tmp) == 0:
            raise ExportError(f"{_label(target)}: the writer produced an empty file",
                              hint="rerun with --debug and report it")
        os.chmod(tmp, 0o666 & ~umask())
    except ThickLayerError as e:
        full = isinstance(e, ExportError) and _disk_full(e, p.parent)  # looked at before the space is freed
        _remove(tmp)
        if full:
            raise write_error(target, e, p.parent, full=True) from e
        raise
    except Exception as e:
        full = _disk_full(e, p.parent)
        _remove(tmp)
        raise write_error(target, e, p.parent, full=full) from e
    except BaseException:  # Ctrl-C, SIGTERM: no half-written file left behind either
        _remove(tmp)
        raise
    return tmp


def _replace(tmp: Path, p: Path, target: Path) -> None:
    try:
        os.replace(tmp, p)
    except OSError as e:
        _remove(tmp)
        raise write_error(target, e, p.parent) from e
    _fsync_dir(p.parent)


_BATCH: contextvars.ContextVar[list | None] = contextvars.ContextVar("thicklayer_batch", default=None)


@contextlib.contextmanager
def together() -> Iterator[None]:
    """Put the files and sets written in the block in place together when it ends (each complete by then).

    A failure or an interrupt in the block leaves every earlier output as it was. The renames at the end
    take microseconds; only a SIGKILL exactly then can leave some outputs new and others old.
    """
    if _BATCH.get() is not None:  # nested: the outer block commits
        yield
        return
    batch: list = []
    token = _BATCH.set(batch)
    try:
        yield
    except BaseException:
        _BATCH.reset(token)
        for _commit, discard in batch:
            discard()
        raise
    _BATCH.reset(token)
    with _signals_held():
        for k, (commit, _discard) in enumerate(batch):
            try:
                commit()
            except BaseException:
                for _c, discard in batch[k + 1:]:
                    discard()
                raise


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM for the few renames that put outputs in place; they act right after."""
    import signal

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple[int, object]] = []
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for signum, frame in caught[:1]:
        handler = previous[signum]
        if callable(handler):
            handler(signum, frame)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(signum)


def _remove(p: Path) -> None:
    with contextlib.suppress(OSError):
        os.remove(p)


def write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8", **kw) -> Path:
    """:func:`atomic_write` of a text."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding=encoding), **kw)


def write_json(path: str | os.PathLike, data, indent: int | None = 1, **kw) -> Path:
    """:func:`atomic_write` of a JSON document (strict JSON: no NaN)."""
    return write_text(path, dumps_json(data, indent) + "\n", **kw)


class _NotPlain(Exception):
    """A value :func:`dumps_json`'s own encoder leaves to :func:`json.dumps`."""


def dumps_json(data, indent: int | None = 1) -> str:
    """``json.dumps(data, indent=indent, allow_nan=False)``, the same text, faster on large documents.

    With an indent the standard library encodes in Python, a generator per
    value (0.3-0.7 s for the contours of 100 planes). Here a list of numbers,
    or of lists of numbers, is encoded at once by the compact C encoder and
    its separators are then spread over lines; dicts and other lists are
    walked as ``json`` walks them. Anything else (keys that are not strings,
    a NaN, a type ``json`` cannot encode) goes to ``json.dumps`` itself:
    the same text, the same errors.
    """
    if type(indent) is not int or indent < 0:
        return json.dumps(data, indent=indent, allow_nan=False)
    try:
        return _encode(data, "\n", " " * indent)
    except (_NotPlain, ValueError, TypeError, RecursionError):
        return json.dumps(data, indent=indent, allow_nan=False)


_COMPACT = json.JSONEncoder(allow_nan=False).encode


def _encode(v, nl: str, step: str) -> str:
    inner = nl + step
    if type(v) is dict:
        if not v:
            return "{}"
        items = []
        for k, x in v.items():
            if type(k) is not str:
                raise _NotPlain
            items.append(json.encoder.encode_basestring_ascii(k) + ": " + _encode(x, inner, step))
        return "{" + inner + ("," + inner).join(items) + nl + "}"
    if type(v) is list or type(v) is tuple:
        if not v:
            return "[]"
        if type(v[0]) is not dict and type(v[0]) is not str:
            text = _spread(_COMPACT(v), nl, step)
            if text is not None:
                return text
        return "[" + inner + ("," + inner).join(_encode(x, inner, step) for x in v) + nl + "]"
    return _COMPACT(v)


def _spread(c: str, nl: str, step: str) -> str | None:
    """The compact text ``c`` of a list of scalars (or of non-empty lists of scalars) laid out as
    ``json.dumps`` with an indent lays it out; None for any other list."""
    if '"' in c or "{" in c:
        return None
    inner = nl + step
    opens = c.count("[")
    if opens == 1:
        return "[" + inner + c[1:-1].replace(", ", "," + inner) + nl + "]"
    if not (c.startswith("[[") and c.endswith("]]")) or "[]" in c:
        return None
    rows = c[2:-2].split("], [")
    if opens != len(rows) + 1:
        return None  # deeper lists
    deeper = inner + step
    sep = "," + deeper
    return "[" + inner + ("," + inner).join(["[" + deeper + r.replace(", ", sep) + inner + "]" for r in rows]) \
        + nl + "]"


# -- a set of files --------------------------------------------------------------------------------
def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux ``renameat2``); False where the system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


class FileSet:
    """A folder of output files replaced as a set.

    Use as a context manager::

        with FileSet(folder, what="-o") as fs:
            fs.write("layer_000.dxf", lambda tmp: ...)
            fs.write_text("sheets.csv", text)
        fs.paths  # the final paths, in the order written

    On entry the folder is checked (:func:`_check_folder`: missing, empty or a
    set thicklayer wrote; not holding the input) and a new hidden folder is
    made beside it; files go there. On a clean exit the manifest is written and
    the new folder takes the old one's place in one step; on an error or an
    interrupt the new folder is removed and the old set stays as it was.
    """

    def __init__(self, folder: str | os.PathLike, what: str = "-o"):
        self.folder = Path(folder)
        self.what = what
        self.names: list[str] = []
        self._tmp: Path | None = None

    @property
    def paths(self) -> list[Path]:
        return [self.folder / n for n in self.names]

    def check(self) -> None:
        """The checks of the entry, alone (before any heavy work): the folder, and room to write beside it."""
        _check_folder(self.folder, self.what)
        folder = Path(os.path.abspath(self.folder))
        parent = folder.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            os.rmdir(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-{os.getpid()}-", dir=parent))
        except OSError as e:
            ExportError, _ = _errors()
            why = e.strerror or type(e).__name__
            raise ExportError(f"{self.what} {self.folder}: cannot write in {parent} ({why})",
                              hint="choose a folder you can write to, or free some space") from None

    def __enter__(self) -> "FileSet":
        self.check()
        parent = Path(os.path.abspath(self.folder)).parent
        parent.mkdir(parents=True, exist_ok=True)
        name = Path(os.path.abspath(self.folder)).name
        sweep(parent, name)
        try:
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{name}.tmp-{os.getpid()}-", dir=parent))
        except OSError as e:
            raise write_error(self.folder, e, parent) from None
        _STAGED[self._tmp] = self.folder
        return self

    def path(self, name: str) -> Path:
        """Where the file ``name`` is staged (readable once written, until the set is committed).

        A writer given this path (any function that writes through :func:`atomic_write`) writes the
        set's file; its errors name the file's final place."""
        if self._tmp is None:
            raise RuntimeError("FileSet.path outside its with block")
        if Path(name).name != name or name in ("", ".", "..", MANIFEST):
            raise ValueError(f"not a plain file name: {name!r}")
        if name not in self.names:
            self.names.append(name)
        return self._tmp / name

    def write(self, name: str, write: Callable[[Path], None], **kw) -> Path:
        """Write the file ``name`` of the set (``write(tmp)`` as for :func:`atomic_write`); returns its final path."""
        atomic_write(self.path(name), write, shown=self.folder / name, **kw)
        return self.folder / name

    def write_text(self, name: str, text: str, encoding: str = "utf-8") -> Path:
        return self.write(name, lambda tmp: tmp.write_text(text, encoding=encoding))

    def __exit__(self, exc_type, exc, tb) -> None:
        tmp, self._tmp = self._tmp, None
        _STAGED.pop(tmp, None)
        if exc_type is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            return
        batch = _BATCH.get()
        if batch is not None:
            batch.append((lambda: self._commit_or_discard(tmp), lambda: shutil.rmtree(tmp, ignore_errors=True)))
            return
        self._commit_or_discard(tmp)

    def _commit_or_discard(self, tmp: Path) -> None:
        try:
            self._commit(tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    def _commit(self, tmp: Path) -> None:
        folder = Path(os.path.abspath(self.folder))
        try:
            doc = {"schema": "thicklayer.files", "version": 1, "files": self.names}
            atomic_write(tmp / MANIFEST, lambda t: t.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8"),
                         shown=self.folder / MANIFEST)
            _check_folder(self.folder, self.what)  # nothing foreign appeared while the set was made
            try:
                mode = os.stat(folder).st_mode & 0o7777
            except FileNotFoundError:
                mode = 0o777 & ~umask()
            os.chmod(tmp, mode)
            with _signals_held():
                if not folder.exists():
                    os.rename(tmp, folder)
                elif _exchange(tmp, folder):
                    pass  # tmp now holds the old set
                else:
                    old = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old-{os.getpid()}-", dir=folder.parent))
                    os.rename(folder, old / folder.name)
                    os.rename(tmp, folder)
                    tmp = old
            shutil.rmtree(tmp, ignore_errors=True)
        except OSError as e:
            raise write_error(self.folder, e, folder.parent) from e
        _fsync_dir(folder.parent)
