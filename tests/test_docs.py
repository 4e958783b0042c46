"""The documents stand alone: every relative link, file path and module reference resolves.

Scanned: ``README.md`` and ``docs/*.md`` (markdown links, backticked dotted names of the
project's packages, backticked repository paths, ``tests/x.py::test_name``), and the
docstrings and comments of every module of the project's packages (Sphinx roles such as
:func:`gamut.project.project`, and ``docs/*.md`` mentions). A reference resolves when the file
exists, or the module imports and the attribute chain exists.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "gamut", "halftone", "devices", "sim", "printerd", "benchmarks")
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])

_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
_IMAGE = re.compile(r"!\[[^\]]*\]\(([^)\s]+)\)")
_TICKED = re.compile(r"`([^`\n]+)`")
_DOTTED = re.compile(rf"^(?:{'|'.join(PACKAGES)})(?:\.[A-Za-z_][A-Za-z0-9_]*)+$")
_PATH = re.compile(rf"^(?:{'|'.join(PACKAGES)}|tests|docs|benchmarks|systemd)/[A-Za-z0-9_./-]*[A-Za-z0-9_]$")
_ROLE = re.compile(r":(mod|func|class|meth|data|attr|exc|obj):`~?([A-Za-z_.][A-Za-z0-9_.]*)`")
# Files a backticked dotted name may be (systemd units, CUPS files...), not modules.
_FILE_SUFFIXES = {"service", "socket", "sysusers", "toml", "types", "convs", "conf", "json", "md", "py", "txt"}
# Documents of other projects that our docstrings cite by their path in those projects.
_EXTERNAL_DOCS = {"docs/Protocol.md": "Klipper", "docs/NOTIFY.md": "systemd"}
_DOC_MENTION = re.compile(r"\bdocs/[A-Za-z0-9_-]+\.md\b")


def _resolve(dotted: str, module: str | None = None, cls: str | None = None, role: str = "obj") -> bool:
    """Whether ``dotted`` names a module or an attribute chain from one.

    A docstring's references may be relative to its ``module`` and enclosing class ``cls``
    (Sphinx's rule): ``:meth:`evaluate``` inside ``class InkImages`` is ``module.InkImages.evaluate``.
    ``:attr:`` also accepts an instance attribute the class assigns (``self.name = ...``) or
    annotates.
    """
    candidates = [dotted, f"builtins.{dotted}"]
    if module is not None:
        package = module if _is_package(module) else module.rpartition(".")[0]
        if dotted.startswith("."):
            candidates = [f"{package}{dotted}"]
        else:
            if cls is not None:
                candidates.append(f"{module}.{cls}.{dotted}")
            candidates += [f"{module}.{dotted}", f"{package}.{dotted}"]
    for name in candidates:
        obj = _lookup(name)
        if obj is not _MISSING:
            return True
        if role == "attr":
            owner, _, attr = name.rpartition(".")
            holder = _lookup(owner)
            if isinstance(holder, type) and _assigns(holder, attr):
                return True
    return False


_MISSING = object()


def _lookup(name: str):
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        except Exception:  # a module that cannot be imported here is not a reference error
            return _MISSING
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return _MISSING
        return obj
    return _MISSING


def _assigns(cls: type, attr: str) -> bool:
    for klass in cls.__mro__:
        if attr in getattr(klass, "__annotations__", {}):
            return True
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        if re.search(rf"\bself\.{re.escape(attr)}\b[^=\n]*=", source):
            return True
    return False


def _is_package(module: str) -> bool:
    return hasattr(importlib.import_module(module), "__path__")


def _path_exists(ref: str) -> bool:
    path, _, test = ref.partition("::")
    target = ROOT / path
    if not target.exists():
        return False
    return not test or re.search(rf"^def {re.escape(test)}\b", target.read_text(), re.M) is not None


def _anchor(heading: str) -> str:
    # GitHub's rule: lower case, drop punctuation but hyphens and spaces, spaces to hyphens.
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    return {_anchor(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", md.read_text(), re.M)}


def _doc_problems(md: Path) -> list[str]:
    text = md.read_text()
    problems = []
    for m in [*_LINK.finditer(text), *_IMAGE.finditer(text)]:
        target = m.group(1)
        if re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (md.parent / path).resolve() if path else md
        if not dest.exists():
            problems.append(f"{md.name}: link {target!r}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            problems.append(f"{md.name}: link {target!r}: no heading #{anchor}")
    in_code = False
    for line in text.splitlines():
        if line.startswith("```"):
            in_code = not in_code
            continue
        if in_code:
            continue
        for m in _TICKED.finditer(line):
            ref = m.group(1).strip().rstrip("()")
            ref = re.sub(r"\(.*$", "", ref)  # `gamut.svbrdf.map_svbrdf(curves, ...)`
            if _DOTTED.match(ref) and ref.rsplit(".", 1)[1] not in _FILE_SUFFIXES and not _resolve(ref):
                problems.append(f"{md.name}: `{m.group(1)}`: no such module or attribute")
            elif (_PATH.match(ref.split("::")[0]) and "*" not in ref and not re.search(r"\b[A-Z]{2,}\b", ref)
                  and ref not in _EXTERNAL_DOCS and not _path_exists(ref)):
                problems.append(f"{md.name}: `{m.group(1)}`: no such file (or test)")
    return problems


def _modules() -> list[tuple[str, Path]]:
    out = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out.append((".".join(parts), path))
    return out


def _docstrings(path: Path) -> list[tuple[str | None, str]]:
    """(enclosing class or None, docstring) of the module, its classes and functions."""
    out = []

    def visit(node, cls):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            here = node.name if isinstance(node, ast.ClassDef) else cls
            if doc:
                out.append((here, doc))
            for child in ast.iter_child_nodes(node):
                visit(child, here)

    visit(ast.parse(path.read_text()), None)
    return out


@pytest.mark.parametrize("md", DOCS, ids=lambda p: p.name)
def test_document_links_and_references_resolve(md):
    assert _doc_problems(md) == []


def test_docstring_references_resolve():
    problems = []
    for module, path in _modules():
        if module.endswith("__main__"):
            continue
        source = path.read_text()
        for cls, doc in _docstrings(path):
            for m in _ROLE.finditer(doc):
                if not _resolve(m.group(2), module, cls, m.group(1)):
                    problems.append(f"{path.relative_to(ROOT)}: {m.group(0)}")
        for m in _DOC_MENTION.finditer(source):  # docstrings and comments
            if m.group(0) not in _EXTERNAL_DOCS and not (ROOT / m.group(0)).exists():
                problems.append(f"{path.relative_to(ROOT)}: {m.group(0)}: no such document")
    assert problems == []


def test_no_reference_outside_the_repository():
    # The project's formulas are docs/math.md; nothing may send a reader to a MATH.md (or any
    # other document) that is not in the repository.
    offenders = []
    for path in [*DOCS, *(p for _, p in _modules()), *sorted((ROOT / "tests").glob("*.py"))]:
        if path == Path(__file__).resolve():
            continue
        if "MATH.md" in path.read_text():
            offenders.append(str(path.relative_to(ROOT)))
    assert offenders == []


def test_bibliography_keys_are_defined_once_and_cited_keys_exist():
    refs = (ROOT / "docs" / "references.md").read_text()
    keys = re.findall(r"^- \*\*\[([^\]]+)\]\*\*", refs, re.M)
    assert len(keys) == len(set(keys)), "a key is defined twice"
    cited = set()
    for _, path in _modules():
        cited |= set(re.findall(r"^\s*\.\. \[([^\]]+)\]", path.read_text(), re.M))
    assert not any(k.isdigit() for k in cited), "numbered references: use the bibliography's keys"
    assert sorted(cited - set(keys)) == []


def test_tests_import_their_helpers_one_way():
    """``from tests.cupsd import ...`` everywhere: ``from cupsd import`` too would load the same
    file as a second module, with its own globals (two free-port registries, two cupsd pools)."""
    import re

    helpers = {p.stem for p in Path(__file__).parent.glob("*.py") if not p.name.startswith(("test_", "conftest"))}
    bare = re.compile(r"^\s*(?:from|import)\s+(" + "|".join(sorted(helpers)) + r")\b", re.M)
    offenders = [p.name for p in Path(__file__).parent.glob("*.py") if bare.search(p.read_text(encoding="utf-8"))]
    assert offenders == []
