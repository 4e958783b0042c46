"""The document container: a zip archive read and written defensively.

Reading refuses, before any member is decompressed: files that are not zip archives,
encrypted members, symbolic links, member names that are absolute or contain ``..`` (or
anything but a plain relative POSIX path, see
:func:`~gamut.document.schema.check_member_name`), duplicate names (also ignoring case,
since a case-insensitive file system would merge them), and more than
:data:`MAX_MEMBERS` members. Members are decompressed in chunks against a byte budget the
caller derives from the manifest, so a member whose header lies about its size cannot
exhaust memory or disk (a "zip bomb").

Members are never extracted under their own names: :meth:`Archive.extract_to` writes to a
path the caller chooses, so a hostile name cannot escape a directory either way.

References
----------
.. [APPNOTE] PKWARE, ".ZIP File Format Specification", version 6.3.10.
"""

from __future__ import annotations

import os
import shutil
import stat
import struct
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path

from common.atomic import atomic_file

from .errors import DocumentError
from .schema import MANIFEST_MEMBER, MAX_MANIFEST_BYTES, check_member_name

__all__ = ["MAX_MEMBERS", "Archive", "write_archive"]

MAX_MEMBERS = 1024
_CHUNK = 1 << 20


_EOCD = struct.Struct("<4s4H2LH")  # end of central directory record
_ZIP64_LOCATOR = struct.Struct("<4sLQL")
_ZIP64_EOCD = struct.Struct("<4sQ2H2L4Q")
#: Bytes of central directory that :data:`MAX_MEMBERS` legitimate entries can need (fixed
#: header, a 255-character name, generous extra fields).
_MAX_DIRECTORY_BYTES = MAX_MEMBERS * (46 + 255 + 1024)


def _central_directory(path: Path) -> tuple[int, int] | None:
    """(entries, bytes) of the zip's central directory, from its end records; ``None`` if absent.

    Read before :mod:`zipfile` parses the directory, which it holds in memory whole: a file
    claiming millions of members is refused without building them. The records are found
    exactly where :mod:`zipfile` looks for them (else a forged record elsewhere would be
    checked while :mod:`zipfile` parses another): an end record with no comment at the very
    end, else the last signature in the final 64 KiB plus a record; a ZIP64 locator just
    before it is honoured whatever the 32-bit fields say, with the ZIP64 record read just
    before the locator (as :mod:`zipfile` does) and at the locator's offset (as APPNOTE
    says), the larger counts winning. ``None`` only where :mod:`zipfile` finds no end record
    either.
    """
    size = path.stat().st_size
    if size < _EOCD.size:
        return None
    with open(path, "rb") as fh:
        fh.seek(size - _EOCD.size)
        record = fh.read(_EOCD.size)
        if record[:4] == b"PK\x05\x06" and record[-2:] == b"\0\0":
            at = size - _EOCD.size
        else:
            tail_len = min(size, _EOCD.size + (1 << 16))  # zipfile's window, one byte past the longest comment
            fh.seek(size - tail_len)
            tail = fh.read(tail_len)
            found = tail.rfind(b"PK\x05\x06")
            if found < 0 or found + _EOCD.size > len(tail):
                return None
            at = size - tail_len + found
            record = tail[found:found + _EOCD.size]
        fields = _EOCD.unpack(record)
        entries, directory_bytes = max(fields[3], fields[4]), fields[5]
        loc = at - _ZIP64_LOCATOR.size
        if loc >= 0:
            fh.seek(loc)
            locator = fh.read(_ZIP64_LOCATOR.size)
            if locator[:4] == b"PK\x06\x07":
                offsets = {loc - _ZIP64_EOCD.size, _ZIP64_LOCATOR.unpack(locator)[2]}
                records = []
                for offset in sorted(o for o in offsets if 0 <= o <= size - _ZIP64_EOCD.size):
                    fh.seek(offset)
                    z64 = fh.read(_ZIP64_EOCD.size)
                    if z64[:4] == b"PK\x06\x06":
                        records.append(_ZIP64_EOCD.unpack(z64))
                if records:
                    # The 32-bit fields' all-ones values only say "see the ZIP64 record".
                    entries = max([0 if entries == 0xFFFF else entries] + [max(z[6], z[7]) for z in records])
                    directory_bytes = max([0 if directory_bytes == 0xFFFFFFFF else directory_bytes]
                                          + [z[8] for z in records])
        return entries, directory_bytes


class Archive:
    """A document archive open for reading, its member table already checked.

    Parameters
    ----------
    path : str or Path
        The document file.
    source : str, optional
        Name used in messages (default: ``path`` as given).

    Raises
    ------
    DocumentError
        Naming the file and the offending member.
    """

    def __init__(self, path: str | os.PathLike, source: str | None = None) -> None:
        self.path = Path(path)
        self.source = source if source is not None else str(path)
        if not self.path.is_file():
            raise DocumentError(self.source, "", "no such file" if not self.path.exists() else "not a regular file")
        try:
            directory = _central_directory(self.path)
        except OSError as exc:
            raise DocumentError(self.source, "", f"cannot read: {exc.strerror or exc}") from None
        if directory is not None:
            entries, directory_bytes = directory
            if entries > MAX_MEMBERS or directory_bytes > _MAX_DIRECTORY_BYTES:
                raise DocumentError(self.source, "", f"the zip directory lists {entries} members in {directory_bytes} "
                                                     f"bytes (at most {MAX_MEMBERS} members)")
        try:
            self._zip = zipfile.ZipFile(self.path, "r")
        except zipfile.BadZipFile:
            raise DocumentError(self.source, "", "not an svBRDF document: not a zip archive "
                                                 "(or truncated: no central directory)") from None
        except (OSError, ValueError, EOFError) as exc:
            raise DocumentError(self.source, "", f"cannot open as a zip archive: {exc}") from None
        try:
            self.members = self._check_members()
        except BaseException:
            self._zip.close()
            raise

    def _check_members(self) -> dict[str, zipfile.ZipInfo]:
        infos = self._zip.infolist()
        if len(infos) > MAX_MEMBERS:
            raise DocumentError(self.source, "", f"{len(infos)} archive members, at most {MAX_MEMBERS}")
        members: dict[str, zipfile.ZipInfo] = {}
        folded: dict[str, str] = {}
        for info in infos:
            # zipfile rewrites some names (backslashes on Windows); check the raw name too.
            raw = info.orig_filename
            is_dir = raw.endswith("/")
            name = raw[:-1] if is_dir else raw
            try:
                check_member_name(name)
            except ValueError as exc:
                shown = raw[:80] if raw[:80].isprintable() else ascii(raw[:80])  # one line, always
                raise DocumentError(self.source, shown or "<empty>", f"unsafe member name: {exc}") from None
            if name.casefold() in folded:
                other = folded[name.casefold()]
                raise DocumentError(self.source, raw, "duplicate archive member" if other == name
                                    else f"duplicate archive member (same name as {other!r} ignoring case)")
            folded[name.casefold()] = name
            mode = info.external_attr >> 16
            if stat.S_ISLNK(mode):
                raise DocumentError(self.source, raw, "symbolic links are not allowed in a document")
            if info.flag_bits & 0x1:
                raise DocumentError(self.source, raw, "encrypted members are not supported")
            if not is_dir:
                members[name] = info
        if MANIFEST_MEMBER not in members:
            raise DocumentError(self.source, MANIFEST_MEMBER, "missing: not an svBRDF document")
        return members

    def close(self) -> None:
        self._zip.close()

    def __enter__(self) -> "Archive":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def info(self, member: str, role: str) -> zipfile.ZipInfo:
        """The member's header; ``DocumentError`` naming ``role`` when it is absent."""
        try:
            return self.members[member]
        except KeyError:
            raise DocumentError(self.source, member, f"missing from the archive (needed by {role})") from None

    def _chunks(self, member: str, role: str, max_bytes: int) -> Iterable[bytes]:
        info = self.info(member, role)
        if info.file_size > max_bytes:
            raise DocumentError(self.source, member, f"declares {info.file_size} bytes uncompressed, "
                                                     f"more than the {max_bytes} its role ({role}) can need")
        total = 0
        try:
            with self._zip.open(info) as fh:
                while chunk := fh.read(_CHUNK):
                    total += len(chunk)
                    if total > max_bytes:
                        raise DocumentError(self.source, member, f"decompresses to more than {max_bytes} bytes")
                    yield chunk
        except DocumentError:
            raise
        except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError, ValueError) as exc:
            raise DocumentError(self.source, member, f"corrupt archive member: {exc}") from None

    def read_bytes(self, member: str, role: str, max_bytes: int) -> bytes:
        """The member's bytes, refusing more than ``max_bytes``."""
        return b"".join(self._chunks(member, role, max_bytes))

    def read_manifest(self) -> bytes:
        return self.read_bytes(MANIFEST_MEMBER, "the document", MAX_MANIFEST_BYTES)

    def extract_to(self, member: str, role: str, dest: Path, max_bytes: int) -> Path:
        """Decompress ``member`` to the file ``dest`` (a path the caller chose)."""
        with open(dest, "wb") as out:
            for chunk in self._chunks(member, role, max_bytes):
                out.write(chunk)
        return dest


def write_archive(path: str | os.PathLike, members: Iterable[tuple[str, bytes | Path]]) -> None:
    """Write a document archive atomically (a temporary file renamed over ``path``).

    Parameters
    ----------
    path : str or Path
        Destination.
    members : iterable of (name, bytes or Path)
        ``manifest.json`` first, by convention. Image members (already compressed by their
        format) are stored; other members are deflated.

    Raises
    ------
    ValueError
        On an unsafe or duplicate member name.
    """
    path = Path(path)
    seen: set[str] = set()
    with atomic_file(path) as tmp, zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
        for name, content in members:
            check_member_name(name)
            if name.casefold() in seen:
                raise ValueError(f"duplicate archive member {name!r}")
            seen.add(name.casefold())
            stored = name.lower().endswith((".exr", ".png", ".tif", ".tiff"))
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            if isinstance(content, Path):
                with open(content, "rb") as src, zf.open(info, "w", force_zip64=True) as dst:
                    shutil.copyfileobj(src, dst, _CHUNK)
            else:
                zf.writestr(info, content)
