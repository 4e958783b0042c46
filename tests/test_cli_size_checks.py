"""Sizes refused up front, with the number, before anything is allocated (issue 14)."""

from __future__ import annotations

import resource
import subprocess
import sys

import pytest

from gamut.cli import memory_available
from gamut.document.examples import card, memory_need

# (command, arguments, option named)
CASES = [
    ("gamut.document.examples", ["{t}/ex", "--ppi", "5000"], "--ppi 5000"),
    ("gamut.document.examples", ["{t}/ex", "--ppi", "1e9"], "--ppi 1e+09"),
    ("gamut.compare", ["--out", "{t}/ex", "--size", "200000"], "--size 200000"),  # the 74 GiB
    ("gamut.figures", ["--out", "{t}/ex", "--size", "13000000"], "--size 13000000"),  # all figures: PiB
    ("gamut.figures", ["--out", "{t}/ex", "--figures", "9", "--size", "20000"], "--size 20000"),
]


def _limited() -> None:  # in the child: 4 GiB of address space, so a missed check fails fast
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))


@pytest.mark.parametrize("command,args,named", CASES, ids=[" ".join(c[1][1:]) for c in CASES])
def test_too_large_is_refused_with_the_number(tmp_path, command, args, named):
    argv = [a.format(t=tmp_path) for a in args]
    proc = subprocess.run([sys.executable, "-m", command, *argv], capture_output=True, text=True,
                          timeout=60, preexec_fn=_limited)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and named in proc.stderr and "GiB of memory" in proc.stderr
    assert not (tmp_path / "ex").exists()  # refused before even the output folder is made


def test_figures_size_check_leaves_a_small_size_alone_and_figures_4_to_7_unchecked(tmp_path):
    from gamut.figures import MEMORY_PER_PIXEL

    assert MEMORY_PER_PIXEL * 32**2 < memory_available()  # the default size passes
    # --size is not used by the MERL figures: no refusal (they skip without the data folder)
    proc = subprocess.run([sys.executable, "-m", "gamut.figures", "--out", str(tmp_path / "m"), "--figures", "4",
                           "--size", "13000000", "--data", str(tmp_path / "no-data")],
                          capture_output=True, text=True, timeout=120, preexec_fn=_limited)
    assert proc.returncode == 0 and "GiB of memory" not in proc.stderr, proc.stderr


def test_memory_need_grows_with_the_page_and_bounds_the_real_peak():
    import tracemalloc

    # The estimate is checked against a measured peak (tracemalloc) of the largest builder.
    tracemalloc.start()
    card(ppi=60.0)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert memory_need(60.0) >= peak
    assert memory_need(600.0) == pytest.approx(100 * memory_need(60.0))
