"""The one exception every document problem raises."""

from __future__ import annotations

__all__ = ["DocumentError"]


class DocumentError(ValueError):
    """An svBRDF document is malformed, unsafe or inconsistent.

    The message names the document file, then the manifest field or archive member, then
    what is wrong, e.g. ``card.svbrdf: maps/weights.exr: 12 x 8 pixels, page is 64 x 48``.

    Parameters
    ----------
    source : str
        The document file (its name as given by the caller), or ``"<manifest>"``.
    where : str
        Manifest field (``page.ppi``, ``materials[2].params.alpha``) or archive member
        (``maps/base.png``); empty when the problem concerns the whole file.
    what : str
        What is wrong, in words.
    """

    def __init__(self, source: str, where: str, what: str) -> None:
        self.source = source
        self.where = where
        self.what = what
        text = f"{source}: {where}: {what}" if where else f"{source}: {what}"
        super().__init__(text)
