"""Docstrings: every public module, class, function, method and property of dsnvo/ has
one, and every configuration field is documented the one way :mod:`dsnvo.core.config` reads."""

from __future__ import annotations

import ast
import dataclasses
import re
import typing
from pathlib import Path

import pytest

from dsnvo.core import config as cfgmod

PACKAGE = Path(__file__).resolve().parents[1] / "dsnvo"


def missing_docstrings(root: Path = PACKAGE) -> list[str]:
    """``path:line name`` of each module without a docstring and each public (name not starting
    with ``_``) class, function, method or property without one. Definitions at module level and
    in class bodies (nested classes included, also under ``if`` / ``try`` blocks) are checked;
    functions nested in functions are closures, not public, and are skipped."""
    out: list[str] = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        if ast.get_docstring(tree) is None:
            out.append(f"{rel}:1 (module)")

        def visit(node: ast.AST, prefix: str) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    if not child.name.startswith("_") and ast.get_docstring(child) is None:
                        out.append(f"{rel}:{child.lineno} {prefix}{child.name}")
                    if isinstance(child, ast.ClassDef):
                        visit(child, f"{prefix}{child.name}.")
                elif isinstance(child, (ast.If, ast.Try, ast.With)):
                    visit(child, prefix)

        visit(tree, "")
    return out


def test_every_public_definition_has_a_docstring():
    missing = missing_docstrings()
    assert not missing, f"{len(missing)} without a docstring:\n" + "\n".join(missing)


def test_the_check_finds_a_missing_docstring(tmp_path):
    pkg = tmp_path / "dsnvo"
    pkg.mkdir()
    (pkg / "m.py").write_text('"""Module."""\n\n\ndef f():\n    def closure():\n        pass\n\n\n'
                              'class C:\n    """C."""\n\n    def g(self):\n        pass\n\n    def _h(self):\n        pass\n')
    (pkg / "n.py").write_text("X = 1\n")
    assert missing_docstrings(pkg) == ["dsnvo/m.py:4 f", "dsnvo/m.py:12 C.g", "dsnvo/n.py:1 (module)"]


# ----------------------------------------------------------------------------- config fields
def _config_classes() -> list[type]:
    """Every dataclass whose fields core.config builds, describes or documents: the pipeline tree
    (with the front end's stage classes and BAOptions), ``dsnvo train``'s options, the synthetic
    sequence settings and the recording options."""
    from dsnvo.data.synthetic.presets import PhotometricFaults, SynthOptions
    from dsnvo.depth.train.config import TrainOptions
    from dsnvo.frontend.options import STAGE_OPTIONS
    from dsnvo.pipeline.config import PipelineOptions
    from dsnvo.viz.record import RecordOptions

    found: list[type] = []

    def walk(cls: type) -> None:
        if cls in found:
            return
        found.append(cls)
        for tp in typing.get_type_hints(cls).values():
            for t in (tp, *typing.get_args(tp)):
                if dataclasses.is_dataclass(t):
                    walk(t)

    for cls in (PipelineOptions, TrainOptions, SynthOptions, PhotometricFaults, RecordOptions, *STAGE_OPTIONS):
        walk(cls)
    return found


#: A documentation text that starts with a type ("float One-sigma ...") comes from the numpy
#: ``name : type`` line with the description below it, which core.config does not read as a type
#: ("list of ..." is prose).
_TYPE_FIRST = re.compile(r"^(int|float|str|bool|list|tuple|dict|Path)\b(\[.*?\])?( \| None|, optional)?(?!\s+of\b)(\s|$)")


@pytest.mark.parametrize("cls", _config_classes(), ids=lambda c: c.__name__)
def test_every_config_field_is_documented_one_way(cls):
    docs = cfgmod.field_docs(cls)
    undocumented = [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)]
    assert not undocumented, f"{cls.__name__}: no 'name : text' entry in the docstring for {undocumented}"
    typed = {n: d for n, d in docs.items() if _TYPE_FIRST.match(d)}
    assert not typed, f"{cls.__name__}: documentation starts with a type (write 'name : text'): {typed}"
