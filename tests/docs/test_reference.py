"""The configuration reference page is generated from the option classes and current."""

from __future__ import annotations

from pathlib import Path

from dsnvo.cli import main
from dsnvo.pipeline import PipelineOptions
from dsnvo.pipeline.config import config_reference

REPO = Path(__file__).resolve().parents[2]


def test_checked_in_reference_is_current():
    page = (REPO / "docs" / "configuration.md").read_text()
    assert page == config_reference(), (
        "docs/configuration.md differs from the option classes: run `make docs` "
        "(dsnvo config doc --out docs/configuration.md)")


def test_reference_lists_every_key_with_type_and_default():
    import dataclasses

    text = config_reference()

    def keys(obj, prefix=""):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                yield from keys(v, f"{prefix}{f.name}.")
            else:
                yield f"{prefix}{f.name}", v

    rows = {line.split("|")[1].strip().strip("`"): line for line in text.splitlines() if line.startswith("| `")}
    missing = [k for k, _ in keys(PipelineOptions()) if k not in rows]
    assert not missing, f"keys missing from the reference: {missing[:10]}"
    assert "| `frontend.kf_min_dist` | `float` | `-1.0` |" in rows["frontend.kf_min_dist"]
    assert "### SeedOptions (`dsnvo.frontend.depth_filter`)" in text  # front-end keys grouped by stage
    undocumented = [k for k, line in rows.items() if line.rstrip().endswith("|  |")]
    assert not undocumented, f"keys without documentation: {undocumented[:10]}"


def test_config_doc_command_writes_the_page(tmp_path, capsys):
    out = tmp_path / "configuration.md"
    assert main(["config", "doc", "--out", str(out)]) == 0
    assert out.read_text() == config_reference()
