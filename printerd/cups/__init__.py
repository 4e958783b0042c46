"""CUPS support: the ``printerd`` backend, the svBRDF document type, installing a queue.

- :mod:`.backend`: the backend cupsd runs (backend(7)); it hands jobs to the daemon through
  :mod:`printerd.client` and relays the printer's state to CUPS.
- :mod:`.install`: ``printerd cups install`` / ``uninstall``.
- ``printerd.types`` / ``printerd.convs``: the MIME type ``application/vnd.printerd.svbrdf+zip``
  for cupsd (mime.types(5), mime.convs(5)).

See ``docs/cups.md``.
"""

__all__ = ["MIME_TYPE"]

#: The document type CUPS gives svBRDF documents.
MIME_TYPE = "application/vnd.printerd.svbrdf+zip"
