"""constraints.txt, the measured library versions `make setup` installs with: it pins every
dependency that pyproject.toml declares (required and every extra), each to one version within
the declared range, and names each package once."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[2]


def read_constraints(path: Path) -> dict[str, Version]:
    """``name -> version`` of a file of ``name==version`` lines (comments and blanks skipped);
    ValueError naming the line on anything else or on a name given twice."""
    pins: dict[str, Version] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if not m:
            raise ValueError(f"{path.name}:{n}: expected NAME==VERSION, got {line!r}")
        name = canonicalize_name(m.group(1))
        if name in pins:
            raise ValueError(f"{path.name}:{n}: {name} is pinned twice")
        pins[name] = Version(m.group(2))
    return pins


def declared() -> list[Requirement]:
    """Every requirement of pyproject.toml that applies on this Python: required and extras."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project.get("optional-dependencies", {}).values():
        reqs += [Requirement(r) for r in extra]
    return [r for r in reqs if r.marker is None or r.marker.evaluate()]


def test_every_declared_dependency_is_pinned_within_its_range():
    pins = read_constraints(REPO / "constraints.txt")
    missing = [str(r) for r in declared() if canonicalize_name(r.name) not in pins]
    assert not missing, f"constraints.txt pins no version of {missing}"
    outside = [f"{r} (pinned {pins[canonicalize_name(r.name)]})" for r in declared()
               if not r.specifier.contains(pins[canonicalize_name(r.name)], prereleases=True)]
    assert not outside, f"constraints.txt pins versions outside pyproject.toml's ranges: {outside}"


def test_malformed_or_repeated_pins_are_refused(tmp_path):
    bad = tmp_path / "constraints.txt"
    bad.write_text("# measured\nnumpy==2.4.6\nnumpy>=2\n")
    with pytest.raises(ValueError, match=r"constraints.txt:3: expected NAME==VERSION"):
        read_constraints(bad)
    bad.write_text("numpy==2.4.6\nNumPy==2.4.6\n")
    with pytest.raises(ValueError, match="pinned twice"):
        read_constraints(bad)
    bad.write_text("numpy==2.4.6  # the figures' version\n\n")
    assert read_constraints(bad) == {"numpy": Version("2.4.6")}
