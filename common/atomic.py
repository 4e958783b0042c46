"""Atomic outputs: a file or a folder appears whole or not at all, and only over its own kind.

Every output of the project (PNGs, reports, ink sets, documents, separation folders, the
metric cache) is written under a temporary name beside its destination and renamed into
place when complete, so a failure, an interrupt or a crash leaves the previous output as it
was, never a truncated or mixed one [POSIX]_.

The fsync rule
--------------
An output is durable when its name appears: its data is fsynced before the rename and its
parent folder after it (a rename is atomic, not durable, until the folder is synced
[man-pages]_). The one exception is a file that is part of a folder published as a whole
(:func:`replacing_folder`, or a growing separation folder whose manifest is written last):
it is written with ``durable=False`` and synced with the folder (:func:`fsync_tree`) before
the folder's own publication.

What is never replaced
----------------------
- A destination that exists and is not a regular file: a device, a FIFO, a socket, a folder,
  or a symlink to one. Renaming over it would turn ``/dev/full`` into a file, and opening a
  FIFO blocks [man-pages]_. :class:`OutputError` names the path; nothing is written. A symlink to a
  regular file is replaced by the new file, as ``mv`` does (the file it named is untouched).
- A folder that is not the writer's: :func:`replacing_folder` replaces an existing folder
  only if it is empty or the caller's ``ours`` predicate recognises it (a separation folder
  by its manifest, a proof by its report); anything else is refused, naming it.

Modes
-----
Files are created ``0666`` and folders ``0777``, less the process's umask (``0644`` and
``0755`` under the usual ``022``), as ``open`` and ``mkdir`` would: the temporary file is
made with ``O_CREAT | O_EXCL`` and that mode rather than ``mkstemp``'s private ``0600``, so
an output is readable by whoever reads its neighbours (the daemon's user, a web server).

References
----------
.. [POSIX] IEEE Std 1003.1-2017, ``rename()``, ``open()``, ``fsync()`` (docs/references.md).
.. [man-pages] Linux fsync(2), open(2), fifo(7) (docs/references.md).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

__all__ = [
    "OutputError",
    "atomic_file",
    "check_file_target",
    "check_folder_target",
    "check_output_folder",
    "fsync_dir",
    "fsync_tree",
    "read_manifest",
    "replacing_folder",
    "write_bytes",
    "write_text",
]


class OutputError(OSError):
    """An output that cannot be written or must not be replaced (exit 1 at a command's boundary).

    Raised as ``OutputError(errno, reason, path)``: ``filename`` is the path and
    ``strerror`` the one-line reason (a missing or unwritable folder, a full disk, a device
    where a file would go, a folder that is not ours).
    """


_KINDS = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a folder"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _stat(path: Path) -> os.stat_result | None:
    """``path``'s status, following symlinks; ``None`` if missing (or a dangling symlink)."""
    try:
        return path.stat()
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        return None  # a parent is a file: creating the temporary file will say so
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot write: {exc.strerror}", str(path)) from None


def check_file_target(path: str | os.PathLike) -> None:
    """Refuse a destination file that exists and is not a regular file (or a symlink to one).

    Parameters
    ----------
    path
        Where a file is about to be written.

    Raises
    ------
    OutputError
        ``path`` is a device, a FIFO, a socket or a folder (or a symlink to one); the
        message names the path and what it is.
    """
    path = Path(path)
    st = _stat(path)
    if st is not None and not stat.S_ISREG(st.st_mode):
        via = " (through a symlink)" if path.is_symlink() else ""
        raise OutputError(errno.EEXIST, f"is {_kind(st.st_mode)}{via}, not a regular file; "
                                        "refusing to replace it", str(path))


def check_folder_target(folder: str | os.PathLike, ours: Callable[[Path], bool], what: str) -> None:
    """Refuse to replace ``folder`` unless it is missing, empty or recognised by ``ours``.

    Parameters
    ----------
    folder
        A folder about to be replaced whole.
    ours
        ``ours(folder) -> bool``: whether an existing, non-empty folder is one this writer
        made (e.g. :func:`halftone.folder.is_separation_folder`); called only then.
    what
        What ``ours`` recognises, for the message (``"a separation folder"``).

    Raises
    ------
    OutputError
        ``folder`` is not a folder (a file, a device, a symlink to one), or a non-empty
        folder ``ours`` does not recognise; the message names it and a few of its entries.
    """
    folder = Path(folder)
    st = _stat(folder)
    if st is None:
        return
    if not stat.S_ISDIR(st.st_mode):
        kind = "a regular file" if stat.S_ISREG(st.st_mode) else _kind(st.st_mode)
        raise OutputError(errno.ENOTDIR, f"is {kind}, not {what}; refusing to replace it", str(folder))
    try:
        entries = sorted(os.listdir(folder))
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot read: {exc.strerror}", str(folder)) from None
    if entries and not ours(folder):
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise OutputError(errno.ENOTEMPTY, f"is not {what} (it holds {shown}); refusing to replace it: "
                                           "choose a new or empty folder", str(folder))


def check_output_folder(folder: str | os.PathLike, ours: Callable[[Path], bool], what: str, *,
                        files: Iterable[str] = (),
                        folders: Iterable[tuple[str, Callable[[Path], bool], str]] = ()) -> None:
    """Refuse, before any work, an output folder a command writes several outputs into.

    ``folder`` itself must be missing, empty or recognised by ``ours``
    (:func:`check_folder_target`); each of ``files`` (paths relative to it) absent or a
    regular file (:func:`check_file_target`); each ``(path, ours, what)`` of ``folders``
    absent, empty or recognised by its own ``ours``.

    Raises
    ------
    OutputError
        Naming the first folder or file refused.
    """
    folder = Path(folder)
    check_folder_target(folder, ours, what)
    for name in files:
        check_file_target(folder / name)
    for name, sub_ours, sub_what in folders:
        check_folder_target(folder / name, sub_ours, sub_what)


def read_manifest(path: str | os.PathLike, max_bytes: int = 1 << 20) -> object | None:
    """The JSON value of the small regular file ``path``, or ``None`` (missing, not a regular
    file, larger than ``max_bytes``, unreadable, not JSON).

    What an ``ours`` predicate reads to recognise a folder by its manifest: a FIFO or a
    device in its place is never opened (opening a FIFO blocks until a writer comes).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > max_bytes:
            return None
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(max_bytes + 1)
        return json.loads(data)
    except (OSError, ValueError):
        return None
    finally:
        os.close(fd)


def _create_beside(path: Path) -> Path:
    """Create an empty, new file beside ``path`` with mode ``0666 & ~umask``; return its path."""
    parent = path.parent
    for _ in range(100):
        tmp = parent / f".{path.stem}.{secrets.token_hex(4)}.part{path.suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name", str(parent))


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, *, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary file's path beside ``path``; rename it to ``path`` when the block succeeds.

    The temporary file exists (empty, mode ``0666 & ~umask``) and keeps ``path``'s suffix
    (writers such as OpenImageIO and matplotlib choose the format from it). ``path`` is
    checked before the block and again before the rename (:func:`check_file_target`). On any
    exception, ``KeyboardInterrupt`` included, the temporary file is removed and ``path`` is
    untouched.

    Parameters
    ----------
    path
        The destination file.
    durable
        fsync the file before the rename and the folder after it (the module's rule);
        ``False`` only for a file of a folder that is synced and published as a whole.

    Raises
    ------
    OutputError
        ``path`` must not be replaced, or cannot be written (the message names it).
    ValueError
        ``path`` has no file name.

    Examples
    --------
    >>> with atomic_file("figure.png") as tmp:  # doctest: +SKIP
    ...     fig.savefig(tmp)
    """
    path = Path(path)
    if not path.name:
        raise ValueError(f"output {str(path)!r}: not a file name")
    check_file_target(path)
    try:
        tmp = _create_beside(path)
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot write: {exc.strerror}", str(path)) from None
    try:
        yield tmp
        check_file_target(path)  # nothing took its place while the output was made
        try:
            if durable:
                with open(tmp, "rb+") as fh:
                    os.fsync(fh.fileno())
            os.replace(tmp, path)
            if durable:
                fsync_dir(path.parent)
        except OSError as exc:
            raise OutputError(exc.errno, f"cannot write: {exc.strerror}", str(path)) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes(path: str | os.PathLike, data: bytes, *, durable: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_file`); return ``Path(path)``."""
    with atomic_file(path, durable=durable) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, *, durable: bool = True, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_file`); return ``Path(path)``."""
    return write_bytes(path, text.encode(encoding), durable=durable)


@contextlib.contextmanager
def replacing_folder(folder: str | os.PathLike, *, ours: Callable[[Path], bool], what: str,
                     overwrite: bool = True) -> Iterator[Path]:
    """Yield a new folder's path beside ``folder``; move it to ``folder`` when the block succeeds.

    The yielded path does not exist yet (the writer creates it, e.g. a
    :class:`halftone.SeparationWriter`). When the block completes, every file and folder in
    it is fsynced, an existing ``folder`` is moved aside, the new one renamed into its place
    and the parent fsynced, so a failure, an interrupt or a crash leaves either the previous
    folder, untouched, or the whole new one, never a mix. On any exception the new folder is
    removed. ``folder`` is checked (:func:`check_folder_target`) before the block and again
    before the rename.

    Parameters
    ----------
    folder
        The folder to create or replace.
    ours
        Recognises a previous output of this writer (see :func:`check_folder_target`).
    what
        What that is, for the refusal's message.
    overwrite
        Replace an existing ``folder`` (else ``FileExistsError``, checked before any work).

    Raises
    ------
    OutputError
        ``folder`` is not a folder, or a non-empty one that is not ours; or it cannot be written.
    FileExistsError
        ``folder`` exists and ``overwrite`` is false.
    """
    out = Path(folder)
    if not out.name:
        raise ValueError(f"output {str(out)!r}: not a folder name")
    if not overwrite and (out.exists() or out.is_symlink()):
        raise FileExistsError(errno.EEXIST, "already exists", str(out))
    check_folder_target(out, ours, what)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    except OSError as exc:
        raise OutputError(exc.errno, f"cannot write: {exc.strerror}", str(out)) from None
    try:
        new = tmp / "job"
        yield new
        fsync_tree(new)
        check_folder_target(out, ours, what)
        old = tmp / "old"
        if out.exists() or out.is_symlink():  # moved aside, never half-deleted in place
            os.rename(out, old)
        try:
            os.rename(new, out)
        except BaseException:
            if (old.exists() or old.is_symlink()) and not out.exists():
                os.rename(old, out)
            raise
        fsync_dir(out.parent)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def fsync_dir(path: str | os.PathLike) -> None:
    """fsync a folder, making the renames, creations and deletions of its entries durable.

    Parameters
    ----------
    path
        The folder.

    Raises
    ------
    OSError
        ``path`` cannot be opened as a folder, or the sync failed (an I/O error).
    """
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(folder: str | os.PathLike) -> None:
    """fsync every regular file and folder under ``folder``, and ``folder`` itself, deepest first.

    What makes a folder durable before it is published by a rename or by its manifest.
    """
    for root, _dirs, files in os.walk(os.fspath(folder), topdown=False):
        for name in files:
            path = os.path.join(root, name)
            if not stat.S_ISREG(os.lstat(path).st_mode):
                continue
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(root)
