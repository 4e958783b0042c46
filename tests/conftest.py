"""Shared fixtures.

``links`` makes :class:`devices.link.Link` objects with :data:`LINK_TIMERS` and closes them
after the test (the link tests).

Real reference data (measured MERL BRDFs, HDR environment maps) lives outside the repository,
in ``../shared/data`` beside the checkout, or wherever ``PRINTERD_DATA`` points. Tests that
need it skip with that reason when it is absent (a user's fresh clone); CI has it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from devices.link import Link
from devices.transport import Transport

REPO = Path(__file__).resolve().parent.parent


def _data_dir() -> Path | None:
    env = os.environ.get("PRINTERD_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data")
    for c in candidates:
        if (c / "merl").is_dir() or (c / "envmaps").is_dir():
            return c
    return None


DATA_DIR = _data_dir()


#: The link tests' timers: a lost frame is resent within milliseconds, so a test of loss and
#: repair takes a fraction of a second; a loaded machine may cause a spurious resend, never a loss.
LINK_TIMERS = dict(min_rto=0.002, initial_rto=0.05, max_rto=0.1, tick=0.005)


@pytest.fixture
def links():
    """``make(transport, role, **kwargs)``: a :class:`~devices.link.Link` with :data:`LINK_TIMERS`
    (``kwargs`` override them); every link made is closed when the test ends, so a failing
    test cannot leave threads behind or hang the suite."""
    made: list[Link] = []

    def make(transport: Transport, role: str, **kwargs) -> Link:
        link = Link(transport, role=role, **{**LINK_TIMERS, **kwargs})
        made.append(link)
        return link

    yield make
    for link in made:
        link.close()


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The reference data folder (``merl/``, ``envmaps/``); skip when absent."""
    if DATA_DIR is None:
        pytest.skip("reference data absent: set PRINTERD_DATA or place shared/data beside the checkout")
    return DATA_DIR


@pytest.fixture(scope="session")
def merl_dir(data_dir: Path) -> Path:
    d = data_dir / "merl"
    if not d.is_dir():
        pytest.skip(f"no MERL slices in the reference data folder ({d.name}/ missing)")
    return d


@pytest.fixture(scope="session")
def envmap_dir(data_dir: Path) -> Path:
    d = data_dir / "envmaps"
    if not d.is_dir():
        pytest.skip(f"no HDR environment maps in the reference data folder ({d.name}/ missing)")
    return d
