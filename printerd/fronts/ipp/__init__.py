"""An IPP Everywhere front: each printerd printer as a driverless IPP printer.

``[ipp] listen = "127.0.0.1:8632"`` in the daemon's config serves every printer at
``ipp://HOST:PORT/ipp/print/NAME`` (see ``docs/ipp.md``). The modules:

- :mod:`printerd.fronts.ipp.encoding`: the RFC 8010 message encoding;
- :mod:`printerd.fronts.ipp.attributes`: printer and job attributes from the engine's objects;
- :mod:`printerd.fronts.ipp.operations`: the operations, as engine calls;
- :mod:`printerd.fronts.ipp.formats`: JPEG, PNG, PWG raster and svBRDF documents;
- :mod:`printerd.fronts.ipp.server`: IPP over HTTP on the daemon's event loop.
"""

__all__ = ["IppServer"]


def __getattr__(name: str):
    if name == "IppServer":
        from .server import IppServer

        return IppServer
    raise AttributeError(name)
