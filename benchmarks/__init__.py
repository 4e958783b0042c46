"""Benchmarks: ``python -m benchmarks NAME [--json] [--quick]``.

Each benchmark is a module ``benchmarks/NAME.py`` exposing

``run(quick: bool = False) -> list[dict]``
    Measure and return table rows (dicts with the same keys; values str, int or float).
    ``quick`` shrinks the problem so a smoke test can exercise the code path.

and optionally a module docstring, shown by ``python -m benchmarks --list``. A benchmark with
options of its own (``soak``) also has ``add_arguments(parser)`` (``run`` takes them as keyword
arguments), and may return any JSON-able object with ``format_result(result) -> str`` for the
table and ``exit_status(result) -> int`` (non-zero: the benchmark found something wrong). Timings are
medians of repeats: the machine is shared and noisy, so compare ratios within one run.
"""

from __future__ import annotations

import sys

_argv = getattr(sys, "orig_argv", [])
if sys.argv[:1] == ["-m"] and "-m" in _argv[:-1] and _argv[_argv.index("-m") + 1].split(".")[0] == "benchmarks":
    # `python -m benchmarks` is loading: gamut's start-up guard (gamut.cli.install_startup_guard)
    # makes a Ctrl-C from here on exit 130. Never for devices and sim, which import
    # halftone.folder but must not import gamut.
    import gamut  # noqa: F401
del _argv

import importlib
import pkgutil
import statistics
import time
from collections.abc import Callable

__all__ = ["available", "load", "median_time", "format_table"]


def available() -> list[str]:
    """Names of the benchmark modules in this package."""
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def load(name: str):
    """Import benchmark module ``name``; ``KeyError`` naming the known ones if absent."""
    if name not in available():
        raise KeyError(f"unknown benchmark {name!r}; known: {', '.join(available())}")
    return importlib.import_module(f"{__name__}.{name}")


def median_time(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> float:
    """Median wall time in seconds of ``repeats`` calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def format_table(rows: list[dict]) -> str:
    """Plain-text table of ``rows`` (all keys of the first row, in order)."""
    if not rows:
        return "(no rows)"
    keys = list(rows[0])

    def cell(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    table = [keys] + [[cell(r.get(k, "")) for k in keys] for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(keys))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip() for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
