"""No output is written over something that is not of its kind (issue 29, data-loss cases 1 and 2).

Every writer is given, where its output goes, a character device (``mknod c 1 7``, what
``/dev/full`` is), a FIFO, a symlink to a device, and a non-empty folder of someone else's;
each must refuse with exit 1 (or its API's error) naming the path, and leave the thing as it
was: the same device number, still a FIFO, the same link, every byte of every file. Real
nodes and real files; the writers run as their commands do (in-process ``main`` for speed,
a subprocess for the cases as reported). Outputs are 0644 files and 0755 folders under
umask 022 (issue 27: ``proof.png`` and ``delta-e.png`` were 0600).
"""

from __future__ import annotations

import importlib
import json
import os
import stat
import subprocess
import sys
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from gamut.inks import load_inkset, save_inkset

N = len(load_inkset("alps-reference").names)
AS_ROOT = pytest.mark.skipif(os.geteuid() != 0, reason="mknod of a device node needs root")
KINDS = [pytest.param("device", marks=AS_ROOT), "fifo", pytest.param("symlink", marks=AS_ROOT), "folder"]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _device(path: Path) -> None:
    os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 7))


def hostile(kind: str, path: Path) -> Callable[[], None]:
    """Put a ``kind`` of thing at ``path``; return a check that it is still there, as it was."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "device":
        _device(path)
        return lambda: _is_device(path)
    if kind == "fifo":
        os.mkfifo(path)
        return lambda: stat.S_ISFIFO(path.lstat().st_mode) or pytest.fail(f"{path} is no longer a FIFO")
    if kind == "symlink":
        node = path.with_name(f"{path.name}.node")
        _device(node)
        path.symlink_to(node)

        def check() -> None:
            assert path.is_symlink() and os.readlink(path) == str(node), f"{path}: the link was replaced"
            _is_device(node)
        return check
    assert kind == "folder"
    (path / "Documents").mkdir(parents=True)
    (path / "Documents" / "ch1.tex").write_text("\\chapter{One}\n")
    (path / "notes.txt").write_text("mine\n")
    before = _snapshot(path)
    return lambda: _snapshot(path) == before or pytest.fail(f"{path}: the folder's files changed")


def _is_device(path: Path) -> None:
    st = path.lstat()
    assert stat.S_ISCHR(st.st_mode) and st.st_rdev == os.makedev(1, 7), f"{path} is no longer the device"


def _refused(err: str, path: Path) -> None:
    """One line naming ``path``, no traceback (besides warnings: install-units says when the
    checkout is in a folder the service cannot see)."""
    lines = [line for line in err.splitlines() if ": warning: " not in line]
    assert "Traceback" not in err and len(lines) == 1, err
    assert str(path) in lines[0] and "refusing" in lines[0], err


def _run(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=300, **kw)


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "w.npy"
    np.save(path, np.random.default_rng(1).dirichlet(np.ones(N), size=(5, 4)))
    return path


@pytest.fixture(scope="module")
def document(tmp_path_factory) -> Path:
    from gamut.document import examples, save

    path = tmp_path_factory.mktemp("doc") / "card.svbrdf"
    save(examples.card(ppi=20.0), path)
    return path


def _previous_proof(out: Path) -> None:
    """A folder :func:`printerd.proof.is_proof_folder` recognises (the report lists itself)."""
    out.mkdir(parents=True)
    (out / "report.json").write_text(json.dumps({"files": {"report_json": "report.json"}}))


# -- the cases as reported: these failed on the code before common.atomic ------------------------

@AS_ROOT
def test_inks_regenerate_refuses_a_device_node(tmp_path):
    target = tmp_path / "full"
    untouched = hostile("device", target)
    proc = _run("gamut.inks", "regenerate", "--out", str(target))
    assert proc.returncode == 1, proc.stderr
    _refused(proc.stderr, target)
    untouched()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]  # no temporary left


def test_halftone_refuses_a_folder_that_is_not_a_separation_folder(tmp_path, weights):
    folder = tmp_path / "D"
    untouched = hostile("folder", folder)
    proc = _run("halftone", str(weights), str(folder))
    assert proc.returncode == 1, proc.stderr
    _refused(proc.stderr, folder)
    untouched()
    assert (folder / "Documents" / "ch1.tex").read_text() == "\\chapter{One}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]


def test_halftone_still_replaces_its_own_folder_and_an_empty_one(tmp_path, weights):
    from halftone import read_job

    from halftone.__main__ import main

    out = tmp_path / "job"
    out.mkdir()  # empty: fine
    assert main([str(weights), str(out)]) == 0
    assert main([str(weights), str(out)]) == 0  # a previous separation folder: replaced
    assert read_job(out).width > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["job"]


def test_proof_refuses_to_replace_a_separations_folder_that_is_not_ours(tmp_path, document, capsys):
    from printerd.cli import main

    out = tmp_path / "P"
    _previous_proof(out)
    untouched = hostile("folder", out / "separations")
    assert main(["proof", str(document), "--out", str(out)]) == 1
    _refused(capsys.readouterr().err, out / "separations")
    untouched()
    assert sorted(p.name for p in out.iterdir()) == ["report.json", "separations"]  # nothing else written


def test_proof_refuses_an_out_folder_that_is_not_a_proof(tmp_path, document, capsys):
    from printerd.cli import main

    untouched = hostile("folder", tmp_path / "P")
    assert main(["proof", str(document), "--out", str(tmp_path / "P")]) == 1
    _refused(capsys.readouterr().err, tmp_path / "P")
    untouched()


def test_proof_is_0644_and_0755_under_umask_022_and_replaces_a_previous_proof(tmp_path, document):
    from printerd.pipeline import MapSettings
    from printerd.proof import ProofSettings, is_proof_folder, make_proof

    settings = ProofSettings(mapping=MapSettings(method="clip"), proof_width=16)
    old = os.umask(0o022)
    try:
        first = make_proof(document, tmp_path / "P", settings)
        assert is_proof_folder(first.out)
        res = make_proof(document, tmp_path / "P", settings)  # a previous proof: replaced
    finally:
        os.umask(old)
    assert res.report["delta_e"] == first.report["delta_e"]
    for name in ("proof.png", "delta-e.png", "report.json", "report.md"):
        assert stat.S_IMODE((res.out / name).stat().st_mode) == 0o644, name
    seps = res.out / "separations"
    assert stat.S_IMODE(seps.stat().st_mode) == 0o755
    assert {stat.S_IMODE(p.stat().st_mode) for p in seps.iterdir()} == {0o644}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["P"]


def test_atomic_file_mode_follows_the_umask(tmp_path):
    from common import atomic

    old = os.umask(0o027)
    try:
        atomic.write_text(tmp_path / "a.txt", "x")
        with atomic.atomic_file(tmp_path / "b.bin") as tmp:
            tmp.write_bytes(b"y")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "b.bin").stat().st_mode) == 0o640


# -- every writer, every kind of hostile target ---------------------------------------------------

# Each command that writes files: (id, module whose main(argv) it is, its argv given the
# test's folder and a fixture getter, the output refused (relative to the folder), the
# fixtures it needs). The output is where the command writes, as the user named it or as
# the command names it inside the folder given.
CLI_WRITERS = [
    ("inks-regenerate", "gamut.inks.__main__", lambda t, get: ["regenerate", "--out", str(t / "inks.json")],
     "inks.json", ()),
    ("inks-import", "gamut.inks.__main__", lambda t, get: ["import", str(get("ink_csv")), str(t / "out.json")],
     "out.json", ()),
    ("halftone", "halftone.__main__", lambda t, get: [str(get("weights")), str(t / "job")], "job", ()),
    ("figures", "gamut.figures", lambda t, get: ["--out", str(t), "--size", "8", "--figures", "9"],
     "figure9.png", ()),
    ("compare", "gamut.compare", lambda t, get: ["--materials", "chrome", "--metrics", "1/f", "--data",
                                                 str(get("data_dir")), "--out", str(t)], "chrome.png", ("merl_dir",)),
    ("validate", "gamut.validate", lambda t, get: ["--data", str(get("data_dir")), "--out", str(t),
                                                   "--materials", "3", "--maps", "1"],
     "validation.md", ("merl_dir", "envmap_dir")),
    ("examples", "gamut.document.examples", lambda t, get: [str(t), "--ppi", "10"], "card.svbrdf", ()),
    ("demo", "printerd.main", lambda t, get: ["demo", "--out", str(t / "demo")], "demo", ()),
    ("install-units", "printerd.main", lambda t, get: ["install-units", "--allow-hidden", "--prefix", str(t / "root")],
     "root/etc/systemd/system/printerd.service", ()),
]


@pytest.fixture(scope="module")
def ink_csv(tmp_path_factory) -> Path:
    return save_inkset(load_inkset("alps-reference").subset(names=["paper"]),
                       tmp_path_factory.mktemp("csv") / "in.csv")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("writer", CLI_WRITERS, ids=[w[0] for w in CLI_WRITERS])
def test_command(tmp_path, kind, writer, request, capsys):
    name, module, argv, output, needs = writer
    for fixture in needs:
        request.getfixturevalue(fixture)
    main = importlib.import_module(module).main
    target = tmp_path / output
    untouched = hostile(kind, target)
    assert main(argv(tmp_path, request.getfixturevalue)) == 1
    _refused(capsys.readouterr().err, target)
    untouched()
    leftovers = [p.name for p in target.parent.iterdir() if ".part" in p.name]
    assert not leftovers, leftovers


@pytest.mark.parametrize("kind", KINDS)
def test_separation_writers_refuse_a_folder_not_theirs(tmp_path, kind):
    from halftone import SeparationWriter, replacing_folder, write_separations

    target = tmp_path / "job"
    untouched = hostile(kind, target)
    planes = {"cyan": np.ones((4, 8), bool)}
    with pytest.raises(OSError, match="refusing"):
        write_separations(planes, target)
    with pytest.raises(OSError, match="refusing"):
        SeparationWriter(target, ["cyan"], 8, 4)
    with pytest.raises(OSError, match="refusing"):
        with replacing_folder(target):
            pytest.fail("the block ran")
    untouched()


@pytest.mark.parametrize("growing", [False, True], ids=["renamed", "growing"])
@pytest.mark.parametrize("kind", KINDS)
def test_pipeline_halftone_to_folder(tmp_path, kind, growing):
    from printerd import pipeline

    target = tmp_path / "seps"
    untouched = hostile(kind, target)
    inks = pipeline.load_inkset("alps-reference")
    mapped = pipeline.Mapped(np.full((3, 2, N), 1.0 / N), 150.0, (3, 2), tuple(inks.names), pipeline.MapSettings())
    with pytest.raises(OSError, match="refusing"):
        pipeline.halftone_to_folder(mapped, inks, target, dpi=150.0, overwrite=True, growing=growing)
    untouched()


@pytest.mark.parametrize("kind", KINDS)
def test_document_save(tmp_path, kind, document):
    from gamut.document import load, save

    target = tmp_path / "copy.svbrdf"
    untouched = hostile(kind, target)
    with load(document) as doc, pytest.raises(OSError, match="refusing"):
        save(doc, target)
    untouched()


@pytest.mark.parametrize("kind", KINDS)
def test_metric_cache(tmp_path, kind):
    from gamut.metric.cache import save_array

    target = tmp_path / "op.npz"
    untouched = hostile(kind, target)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert save_array(target, np.ones(3)) is False
    assert any("refusing" in str(w.message) for w in caught)
    untouched()


@pytest.mark.parametrize("where", ["out", "proof.png", "report.json", "separations"])
@pytest.mark.parametrize("kind", KINDS)
def test_proof(tmp_path, kind, where, document, capsys):
    from printerd.cli import main

    out = tmp_path / "P"
    target = out if where == "out" else out / where
    if where not in ("out", "report.json"):
        _previous_proof(out)
    untouched = hostile(kind, target)
    assert main(["proof", str(document), "--out", str(out)]) == 1
    # No proof's report.json: the folder itself is not recognised as a proof.
    _refused(capsys.readouterr().err, out if where == "report.json" else target)
    untouched()


@pytest.fixture(scope="module")
def separations(tmp_path_factory, weights) -> Path:
    from halftone.__main__ import main

    out = tmp_path_factory.mktemp("seps") / "job"
    assert main([str(weights), str(out)]) == 0
    return out


@pytest.mark.parametrize("where", ["out", "render.png", "render-sweep.png"])
@pytest.mark.parametrize("kind", KINDS)
def test_render(tmp_path, kind, where, separations, capsys):
    from printerd.cli import main

    out = tmp_path / "R"
    target = out if where == "out" else out / where
    if where != "out":  # a previous render: its files are replaced, so each must be a file
        out.mkdir()
        (out / "render.json").write_text(json.dumps({"files": {"report": "render.json"}}))
    untouched = hostile(kind, target)
    assert main(["render", str(separations), "--out", str(out), "--no-animation"]) == 1
    _refused(capsys.readouterr().err, target)
    untouched()


def test_render_writes_0644_and_replaces_a_previous_render(tmp_path, separations):
    from printerd.cli import main

    old = os.umask(0o022)
    try:
        for _ in range(2):
            assert main(["render", str(separations), "--out", str(tmp_path / "R"), "--no-animation"]) == 0
    finally:
        os.umask(old)
    assert {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "R").iterdir()} == {
        "render.png": 0o644, "render.json": 0o644}


def test_demo_refuses_a_recording_folder_not_ours(tmp_path):
    from printerd.demo import check_demo_target

    untouched = hostile("folder", tmp_path / "demo" / "card" / "printed")
    (tmp_path / "demo" / "report.json").write_text(json.dumps({"printer": {}, "documents": []}))
    with pytest.raises(OSError, match="refusing"):
        check_demo_target(tmp_path / "demo")
    untouched()


@pytest.mark.parametrize("kind", KINDS)
def test_sim_record(tmp_path, kind):
    """The simulator's recording of job 7 where ``job-7`` is not a recording: the job prints,
    the recording is refused (logged), the thing there is left."""
    from devices.driver import Printer
    from halftone.folder import read_separations, write_separations
    from sim.printer import SimConfig, SimPrinter
    from sim.testing import random_planes
    from sim.usb_backend import SimUsbPrinter

    planes = random_planes(("cyan", "black"), 16, 8, seed=3)
    sent = write_separations(planes, tmp_path / "sent")
    untouched = hostile(kind, tmp_path / "rec" / "job-7")
    sim = SimUsbPrinter(SimPrinter(SimConfig(record=tmp_path / "rec")), replug_after=0.2)
    with sim, Printer.connect(sim.url, transport_options={"backend": sim.backend}) as printer:
        printer.print_job(sent, job_id=7, timeout=30)
        printer.print_job(sent, job_id=8, timeout=30)
    untouched()
    got = read_separations(tmp_path / "rec" / "job-8")  # the next recording is made as ever
    assert all(np.array_equal(got.planes[k], planes[k]) for k in planes)


def test_a_symlink_to_a_regular_file_is_replaced_and_its_file_kept(tmp_path):
    from common import atomic

    mine = tmp_path / "mine.txt"
    mine.write_text("keep me")
    link = tmp_path / "out.txt"
    link.symlink_to(mine)
    atomic.write_text(link, "new")
    assert not link.is_symlink() and link.read_text() == "new" and mine.read_text() == "keep me"
