"""A short soak (``benchmarks.soak``): about 25 jobs from the API, IPP and a private cupsd over three
simulated printers (one on a noisy line, one with the cluster mapping), good and hostile
documents, cancels, holds and releases, one device fault of each kind, one SIGTERM restart and
one ``kill -9`` of the daemon; then every invariant of the soak's books (each accepted job once,
in the terminal state of what was done to it, each completed job's recording bit for bit its
separations, none aborted by the system, flat RSS and descriptors, a sound journal)."""

from __future__ import annotations

import pytest

from benchmarks.soak import FAULT_KINDS, SoakSettings, format_result, soak


@pytest.mark.slow
def test_a_short_soak_keeps_every_invariant():
    out = soak(SoakSettings(jobs=25, seed=3, faults_each=1, restarts=1, kills=1))
    text = format_result(out)
    assert out["violations"] == [], text + "\n" + out.get("daemon log tail", "")
    # what the run did, so that "no violation" means something: every kind of trouble happened
    assert all(out["faults injected"].get(kind) == 1 for kind in FAULT_KINDS), text
    assert out["actions"].get("kill -9") == 1 and out["actions"].get("SIGTERM restart") == 1, text
    assert out["daemon lifetimes"] == 3, text
    origins = set(out["jobs"])
    assert {"api", "ipp"} <= origins and (out["cups"] != "used" or "cups" in origins), text
    outcomes = {k.split(" ")[0] for c in out["jobs"].values() for k in c}
    assert {"completed", "aborted"} <= outcomes, text
    assert out["journal integrity"] == "ok"
