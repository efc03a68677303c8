"""The tree speaks of dsnvo itself: no development history in tracked text.

Docs, docstrings, comments, tests and CLI output say what dsnvo does and why; how it got
there lives in git and CHANGELOG.md. A small word list catches the usual slips: issue
numbers, development sessions, people, and paths of the machines dsnvo was developed on.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: (pattern, what it is): case-insensitive
WORDS = (
    (r"\bissues?\s*#?\d+", "an issue number"),
    (r"_issue\d+", "an issue-numbered file"),
    (r"\bsessions?\b", "a development session"),
    (r"FE_RESULTS", "a file that does not exist"),
    (r"\bengineers?\b", "who did the work"),
    (r"\.\./shared|/work/main|/tmp/dsnvo_depth", "a path of the development machines"),
    (r"this project's (2-core )?(CPU )?machines?\b", "the development machine"),
    (r"\b(first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|thirteenth)"
     r" (session|round|wave)\b", "a round of past work"),
    (r"\bthe old behaviour\b|\bbefore the [\w-]+ fix\b", "a before/after diary"),
)

#: legitimate uses: pytest fixture scopes, ONNX Runtime's InferenceSession and its options
ALLOW = re.compile(r'scope="session"|InferenceSession|session_config|self\.session|session\.(run|get_|intra_op)'
                   r'|\bsession = ')

#: files that may speak of history or locate the shared test data
EXEMPT = {"CHANGELOG.md", "tests/docs/test_wording.py", "tests/conftest.py", "benchmarks/_doc.py"}

TEXT = (".py", ".md", ".toml", ".txt", ".cfg", ".yaml", ".yml", ".sh", ".html", ".js", ".css", "Makefile", "run")


def tracked_text_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are not known")
    return [f for f in out.splitlines() if f.endswith(TEXT) and f not in EXEMPT and (REPO / f).is_file()]


def test_no_development_history_in_tracked_text():
    hits = []
    for name in tracked_text_files():
        for n, line in enumerate((REPO / name).read_text(errors="replace").splitlines(), 1):
            clean = ALLOW.sub("", line)
            for pat, what in WORDS:
                if re.search(pat, clean, re.I):
                    hits.append(f"{name}:{n}: {what}: {line.strip()[:120]}")
    assert not hits, f"{len(hits)} lines speak of the development, not of dsnvo:\n" + "\n".join(hits[:60])


@pytest.mark.parametrize("line, bad", [
    ("see issue 12 for the numbers", True), ("docs/benchmarks/speed_issue13.md", True),
    ("measured in the ninth session", True), ("data in ../shared/data/kitti", True),
    ('@pytest.fixture(scope="session")', False), ("ort.InferenceSession(path)", False),
    ("the map of one tracking run", False),
])
def test_word_list_catches_what_it_should(line, bad):
    clean = ALLOW.sub("", line)
    assert any(re.search(p, clean, re.I) for p, _ in WORDS) == bad
