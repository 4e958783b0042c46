"""Reading and writing ``.svbrdf`` files: :func:`load`, :func:`save`.

Load order, so that nothing is allocated from an unchecked number: the archive's member
table (:class:`~gamut.document.archive.Archive`), then the manifest (bounded size, strict
schema, page size capped), then curve tables (bounded by ``n_theta``), then each image
member, decompressed against a byte budget derived from the manifest's page size and the
member's role, and its header read and compared with the page before any pixel is decoded.
Finally (unless ``check_pixels=False``) every map is streamed once to check its values.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import weakref
from pathlib import Path

from .archive import Archive, write_archive
from .images import read_header, write_image
from .manifest import parse_manifest_bytes
from .schema import MANIFEST_MEMBER, MAX_PIXELS, Manifest
from .materials import format_table, parse_table, table_budget
from .model import Document, FileImage

__all__ = ["load", "save", "image_budget"]

#: Slack over the raw pixel size that an image file may take (headers, metadata, a
#: compressor's worst case on incompressible data).
_IMAGE_SLACK_BYTES = 16 << 20


def image_budget(manifest: Manifest, member: str) -> int:
    """Most bytes a valid image ``member`` can decompress to.

    The raw size of the page at the most channels its roles allow, at 4 bytes a sample (the
    widest accepted pixel type), plus 2 % and :data:`_IMAGE_SLACK_BYTES`.
    """
    channels = 1
    if manifest.basis is not None:
        for w in manifest.basis.weights:
            if w.member == member:
                channels = max(channels, len(w.materials))
    if manifest.pbr is not None:
        for role, ref in manifest.pbr.maps().items():
            if ref.member == member:
                scalar = role in ("metallic", "roughness")
                channels = max(channels, (ref.channel or 0) + 1 if scalar else 4)
    raw = manifest.page.width_px * manifest.page.height_px * channels * 4
    return int(raw * 1.02) + _IMAGE_SLACK_BYTES


def load(path: str | os.PathLike, *, check_pixels: bool = True, source: str | None = None,
         max_pixels: int = MAX_PIXELS) -> Document:
    """Read and validate an svBRDF document.

    Parameters
    ----------
    path : str or Path
        The ``.svbrdf`` file.
    check_pixels : bool
        Stream every map once to check its values (NaN, inf, negative, out of [0, 1],
        weight sums). Without it, bad values are still refused, by the band that meets them.
    source : str, optional
        Name for messages (default: ``path`` as given).
    max_pixels : int
        Largest page accepted (width x height), at most :data:`~gamut.document.schema.MAX_PIXELS`.

    Returns
    -------
    Document
        File-backed: its image members are extracted to a private temporary directory,
        removed by :meth:`Document.close` (or when the document is garbage collected).

    Raises
    ------
    DocumentError
        Naming the file, then the field or member, then the problem.
    """
    src = source if source is not None else str(path)
    with Archive(path, src) as arch:
        manifest = parse_manifest_bytes(arch.read_manifest(), src, max_pixels)
        n = manifest.n_theta
        tables = {member: parse_table(arch.read_bytes(member, role, table_budget(member, n)), member, n, src)
                  for member, role in manifest.table_members().items()}
        tmp = Path(tempfile.mkdtemp(prefix="svbrdf-"))
        try:
            images = {}
            for i, (member, role) in enumerate(manifest.image_members().items()):
                # A name of our own, not the member's: hostile names never reach the file system.
                dest = tmp / f"{i:03d}{Path(member).suffix.lower()}"
                arch.extract_to(member, role, dest, image_budget(manifest, member))
                images[member] = FileImage(dest, read_header(dest, src, member))
            doc = Document(manifest, images, tables, src)
            doc._tmpdir = tmp
            weakref.finalize(doc, shutil.rmtree, tmp, True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    if check_pixels:
        try:
            doc.check_pixels()
        except BaseException:
            doc.close()
            raise
    return doc


def save(document: Document | tuple, path: str | os.PathLike) -> None:
    """Write ``document`` to ``path`` as one ``.svbrdf`` archive (atomically).

    Images are written in their own pixel type to the format their member's extension names
    (a loaded document's image files are copied byte for byte), curve tables as NPY float64
    or CSV with ``repr`` floats, so :func:`load` gives back bit-identical pixels and curves.

    Parameters
    ----------
    document : Document or tuple
        A document, or its parts ``(manifest, images)`` / ``(manifest, images, tables)`` as
        :class:`Document` takes them (checked the same way). Builders for the two forms are
        in :mod:`gamut.document.build`.
    path : str or Path
        Destination, conventionally ending in ``.svbrdf``.

    Raises
    ------
    DocumentError
        When a pixel value is bad (NaN, out of range, weights not summing to 1): the same
        checks as :func:`load`, so a saved document always loads.
    ValueError
        When a member's pixels cannot be stored exactly in its format (e.g. float in PNG).
    """
    if not isinstance(document, Document):
        document = Document(*document)
    # Never write what load would refuse: one streaming pass over the maps' values.
    document.check_pixels()
    manifest = document.manifest
    colorspaces = {}
    for ref, _, _ in document._refs():
        colorspaces.setdefault(ref.member, ref.colorspace)
    members: list[tuple[str, bytes | Path]] = [(MANIFEST_MEMBER, manifest.to_json())]
    for member in manifest.table_members():
        members.append((member, format_table(document.table(member), member)))
    with tempfile.TemporaryDirectory(prefix="svbrdf-save-") as tmp:
        for i, member in enumerate(manifest.image_members()):
            img = document._images[member]
            if isinstance(img, FileImage):
                members.append((member, img.path))
                continue
            dest = Path(tmp) / f"{i:03d}{Path(member).suffix.lower()}"
            try:
                write_image(dest, img, colorspaces.get(member, "linear"))
            except ValueError as exc:
                raise ValueError(f"{member}: {exc}") from None
            members.append((member, dest))
        write_archive(path, members)
