"""The benchmark runner's own behaviour (each benchmark's numbers are not asserted here)."""

import subprocess
import sys

from benchmarks import format_table, median_time


def test_format_table_aligns_columns():
    text = format_table([{"name": "a", "rate": 1234.5678}, {"name": "long-name", "rate": 2.0}])
    lines = text.splitlines()
    assert lines[0].startswith("name") and "rate" in lines[0]
    assert set(lines[1]) <= {"-", " "}
    assert lines[2].index("1235") == lines[0].index("rate")


def test_median_time_counts_calls():
    calls = []
    median_time(lambda: calls.append(1), repeats=3, warmup=2)
    assert len(calls) == 5


def test_unknown_benchmark_is_refused():
    proc = subprocess.run([sys.executable, "-m", "benchmarks", "no-such-bench"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "unknown benchmark 'no-such-bench'" in proc.stderr
