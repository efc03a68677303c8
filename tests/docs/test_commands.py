"""Every command the README and the user guide show runs.

Each `dsnvo ...` line of a ``bash`` block in README.md and docs/*.md is parsed by dsnvo's own
argument parser (a renamed flag or a removed choice fails here), its ``--set`` keys are checked
against the configuration and its ``--depth`` kinds against the providers. Then the commands
run in the order the page shows them, in one scratch folder, on small inputs: the KITTI clips
of ``$DSNVO_SHARED_DATA`` stand for ``/path/to/...`` (commands on them are skipped where the
data are absent), runs and evaluations are cut to a few frames, trainings to one step and
comparisons to one run. A command whose input exists only on a user's machine (their own
model file) is parsed and checked, not run; so is ``dsnvo demo``, which renders a 300-frame
synthetic street first (``make demo`` runs it).
"""

from __future__ import annotations

import os
import re
import shlex
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def shared_data() -> Path:
    env = os.environ.get("DSNVO_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


#: the placeholders of the pages and what stands for them here
PLACEHOLDERS = {"/path/to/kitti_raw": "kitti_raw", "/path/to/kitti_depth": "kitti_depth_samples",
                "/path/to/kitti": "kitti"}


def page_commands(page: Path) -> list[tuple[int, str]]:
    """``(line, command)`` of every ``dsnvo`` or ``export`` line in the page's bash blocks
    (continuation lines joined, comments dropped), and ``(line, "write NAME")`` for a python
    block whose first line is ``# NAME.py`` (the page's example module, written before the
    commands that follow it use it)."""
    out, block, buf, start, body = [], None, "", 0, []
    for n, line in enumerate(page.read_text().splitlines(), 1):
        if line.startswith("```"):
            if block is None:
                block, body, start = line.strip()[3:], [], n
            else:
                if block == "python" and body and re.fullmatch(r"# [\w.-]+\.py", body[0].strip()):
                    out.append((start, "write " + body[0].strip()[2:]))
                    FILES[(page.name, start)] = "\n".join(body) + "\n"
                block = None
            continue
        if block is None:
            continue
        body.append(line)
        if block not in ("bash", "sh"):
            continue
        if not buf:
            start = n
        buf += line.rstrip("\\").rstrip() + " " if line.endswith("\\") else line
        if line.endswith("\\"):
            continue
        cmd, buf = " ".join(shlex.split(buf, comments=True)) if buf.strip() else "", ""
        if cmd.startswith(("dsnvo ", "export ")):
            out.append((start, cmd))
    return out


#: the example modules of the pages: (page, line) -> text
FILES: dict[tuple[str, int], str] = {}
ALL = [(p, n, c) for p in PAGES for n, c in page_commands(p) if not c.startswith("write ")]


def test_pages_show_commands():
    assert len([c for _, _, c in ALL if c.startswith("dsnvo ")]) >= 30
    assert {p.name for p, _, _ in ALL} >= {"README.md", "cli.md", "depth-providers.md", "datasets.md"} - {"datasets.md"}


@pytest.mark.parametrize("page, line, cmd", [a for a in ALL if a[2].startswith("dsnvo ")],
                         ids=[f"{p.name}:{n}" for p, n, c in ALL if c.startswith("dsnvo ")])
def test_command_parses(page, line, cmd):
    from dsnvo.cli.parser import build_parser
    from dsnvo.pipeline import load_config
    from dsnvo.pipeline.sources import validate_provider_spec

    argv = shlex.split(cmd)[1:]
    try:
        args = build_parser().parse_args(argv)
    except SystemExit:
        pytest.fail(f"{page.name}:{line}: dsnvo's parser refuses `{cmd}`")
    sets = getattr(args, "set", None) or []
    if sets:
        load_config(None, sets)  # ConfigError on an unknown key or a wrong type
    depth = getattr(args, "depth", None)
    if depth and args.command in ("run", "compare"):
        from dsnvo.depth.providers.factory import split_depth_specs

        for spec in split_depth_specs(depth) if args.command == "compare" else [depth]:
            validate_provider_spec(spec)


OUTPUT_FLAGS = ("--out", "--plot", "--json")


def input_paths(argv: list[str]) -> list[str]:
    """The files and folders a command reads: path-like arguments and the file of a ``--depth``
    spec (``onnx:FILE``, ``python:FILE.py:CALLABLE``, ``dsn:CKPT``), not the outputs it writes."""
    out = []
    for i, t in enumerate(argv):
        if t.startswith("--") or (i and argv[i - 1] in OUTPUT_FLAGS) or re.fullmatch(r"\d{4}_\d\d_\d\d/\d+", t):
            continue
        for piece in re.split(r"[:,]", t):
            if "/" in piece or re.search(r"\.(py|onnx|pt|ts|txt|png)$", piece):
                out.append(piece.split("=", 1)[-1])
    return out


def small(argv: list[str]) -> list[str]:
    """The same command on small inputs: a few frames, one training step, one run per cell."""
    sub = argv[0] if argv[0] != "depth" else f"depth {argv[1]}"
    a = list(argv)

    def setopt(flag, value):
        if flag in a:
            a[a.index(flag) + 1] = value
        else:
            a.extend([flag, value])

    if sub in ("run", "compare", "depth-eval", "demo"):
        setopt("--frames", {"demo": "30", "compare": "0:8"}.get(sub, "0:10"))
    if sub == "compare":
        setopt("--runs", "1")
        setopt("--jobs", "1")  # the cells in this process: no worker start-up per command
        if "--executor" in a:  # the Ray executor has its own tests; a local pool runs the same cells
            setopt("--executor", "local")
    depth = a[a.index("--depth") + 1] if "--depth" in a else ""
    if "/tmp/" in depth:  # a network the page trained a moment ago: one step is no metric depth yet
        a += ["--set", "depth.check_units=false"]
    if sub == "train":
        setopt("--max-steps", "1")
        setopt("--batch-size", "2")
        a = [x for x in a if x != "--uncertainty"] + ["--uncertainty"] if "--uncertainty" in a else a
    if sub == "depth info":
        setopt("--encoder", "model1")
    if "--record" in a:
        pytest.importorskip("rerun")
    return a


def test_commands_run_in_order(tmp_path, monkeypatch, capsys):
    """Every page's commands, in order, in one scratch folder per page."""
    from dsnvo.cli import main

    data = shared_data()
    monkeypatch.setenv("DSNVO_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    ran, skipped = [], []
    for page in PAGES:
        work = tmp_path / page.stem
        work.mkdir()
        (tmp_path / "tmp").mkdir(exist_ok=True)
        monkeypatch.chdir(work)
        for line, cmd in page_commands(page):
            for ph, sub in PLACEHOLDERS.items():
                cmd = cmd.replace(ph, str(data / sub))
            if cmd.startswith("write "):
                (work / cmd[len("write "):]).write_text(FILES[(page.name, line)])
                continue
            if cmd.startswith("export "):
                k, _, v = cmd[len("export "):].partition("=")
                monkeypatch.setenv(k, os.path.expandvars(v))
                continue
            cmd = cmd.replace(" /tmp/", f" {tmp_path}/tmp/").replace(":/tmp/", f":{tmp_path}/tmp/")
            argv = [os.path.expandvars(t) for t in shlex.split(cmd)[1:]]
            missing = [p for p in input_paths(argv) if not Path(p).exists()]
            if argv[0] == "demo":
                skipped.append(f"{page.name}:{line}: {cmd} (renders a 300-frame sequence)")
                continue
            if missing or (str(data) in cmd and not data.is_dir()):
                skipped.append(f"{page.name}:{line}: {cmd} (no {missing[0] if missing else data})")
                continue
            t0 = time.perf_counter()
            code = main(small(argv))
            err = capsys.readouterr().err
            if os.environ.get("DSNVO_DOC_TIMES"):
                print(f"{time.perf_counter() - t0:6.1f} s  {page.name}:{line}: {cmd}", file=sys.__stdout__, flush=True)
            assert code == 0, f"{page.name}:{line}: `{cmd}` exited {code}: {err.strip()[-400:]}"
            ran.append(f"{page.name}:{line}")
    print(f"ran {len(ran)} commands; parsed only: " + "; ".join(skipped))
    assert len(ran) >= 15
