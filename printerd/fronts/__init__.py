"""The fronts: how the engine is served to the outside, each typed against its interface.

- :mod:`printerd.fronts.http`: the local HTTP/JSON API on a Unix socket (aiohttp,
  ``docs/api.md``), used by ``printerctl``, the CUPS backend and the tests;
- :mod:`printerd.fronts.ipp`: the IPP Everywhere front (``docs/ipp.md``).

They see the engine as :class:`printerd.daemon.service.PrintService` and import nothing
else of the daemon but its config, errors and job model; ``printerd.daemon.serve`` wires
them to the engine. The core never imports a front.
"""
