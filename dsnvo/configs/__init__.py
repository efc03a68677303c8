"""The ``--preset`` configuration layers: one TOML file per preset in this folder.

A preset is a partial configuration tree (the keys of ``dsnvo config show``) put between the
defaults and the ``--config`` file; a top-level ``aliases = [...]`` gives it more names. Only
the standard library is used here, so the command line can list presets without importing
the pipeline.
"""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PRESET_DIR = Path(__file__).resolve().parent


def presets() -> dict[str, Path]:
    """Every preset name (file stems and their aliases) -> its TOML file."""
    out: dict[str, Path] = {}
    for f in sorted(PRESET_DIR.glob("*.toml")):
        out[f.stem] = f
        with open(f, "rb") as fh:
            for alias in tomllib.load(fh).get("aliases", []):
                out[str(alias)] = f
    return out
