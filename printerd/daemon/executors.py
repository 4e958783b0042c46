"""Which executor prepares the jobs: the config's ``[workers]`` to an :class:`~.executor.Executor`.

``[workers] dask`` unset: local worker processes (:class:`~.executor.LocalExecutor`); set:
the Dask cluster (:class:`~.dask_executor.DaskExecutor`, ``docs/scale-out.md``). Kept apart
from both so that neither implementation imports the other.
"""

from __future__ import annotations

import logging
from typing import Any

from .executor import Executor, LocalExecutor, ProgressSink

__all__ = ["make_executor", "dask_unavailable_reason"]

log = logging.getLogger("printerd.executor")


def dask_unavailable_reason() -> str | None:
    """None if ``dask.distributed`` imports, else the one line saying why the option is off."""
    try:
        import distributed  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - ImportError, or a broken install
        return (f"dask.distributed cannot be imported ({type(exc).__name__}: {exc}); "
                "install the extra: pip install 'printerd[dask]'")
    return None


def make_executor(config: Any, on_progress: ProgressSink) -> Executor:
    """The executor the config asks for (``[workers]``, ``docs/daemon.md``).

    With ``[workers] dask`` set but Dask not importable, local worker processes run and the
    reason is logged and shown in the status (``executor.message``).
    """
    address = getattr(config, "dask", None)
    if address:
        reason = dask_unavailable_reason()
        if reason is None:
            from .dask_executor import DaskExecutor  # its import is cheap; Dask's is not

            return DaskExecutor(config, on_progress)
        local = LocalExecutor(config.workers, on_progress)
        local.note = f"[workers] dask = {address!r} is unavailable: {reason}; using local worker processes"
        log.warning("%s", local.note)
        return local
    return LocalExecutor(config.workers, on_progress)
