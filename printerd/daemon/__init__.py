"""The printerd daemon's core: config, job model, journal, spool, scheduler, workers, printers.

See ``docs/daemon.md``.

Modules (one thing each):

- :mod:`.config`: the TOML config and its embedded default.
- :mod:`.jobs`: the job model: states, reasons, the transitions allowed, a job's settings.
- :mod:`.journal`: the SQLite job journal (WAL, ``synchronous=FULL``, versioned schema).
- :mod:`.spool`: the spool folder and its durable writes.
- :mod:`.executor`: where jobs are prepared: the executor interface and the local one.
- :mod:`.executors`: which executor the config asks for (local or Dask).
- :mod:`.workers`: the worker processes that validate, map and halftone.
- :mod:`.dask_executor`: jobs prepared on a Dask cluster (``docs/scale-out.md``).
- :mod:`.tasks`: the job stages as the cluster's tasks (bytes in, packed planes out).
- :mod:`.printers`: one thread per printer, owning its device, talking to the engine through
  :class:`~.printers.PrinterHost`; device conditions -> IPP reasons.
- :mod:`.identity`: the device's identity (dpi, inks) against the printer's config.
- :mod:`.jobtable`: the journal's jobs cached in memory; each change one transaction, then an event.
- :mod:`.scheduler`: which jobs are prepared when; what becomes of them when their worker returns.
- :mod:`.space`: room in the spool: a full filesystem is waited out, not a loss.
- :mod:`.engine`: :class:`~printerd.daemon.engine.Engine`, the jobs and printers, thread-safe.
- :mod:`.service`: :class:`~.service.PrintService`, the engine as the fronts see it (the
  fronts themselves, the HTTP API and IPP, are :mod:`printerd.fronts`).
- :mod:`.serve`: ``printerd serve``: wires config, engine, the fronts, signals and systemd together.
- :mod:`.errors`: the errors the engine raises and the HTTP status each maps to.
"""
