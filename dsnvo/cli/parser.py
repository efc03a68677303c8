"""The ``dsnvo`` argument parser: subcommands, their options, and the adapter each one calls.

Parsing only: no work is done here. Each subcommand's ``func`` is an adapter in
:mod:`dsnvo.cli.pipeline`, :mod:`dsnvo.cli.depth` or :mod:`dsnvo.cli.tools`
(``args -> text``). The ``train`` options take their defaults and help from
:class:`dsnvo.depth.train.config.TrainOptions`, the one place they are written.
"""

from __future__ import annotations

import argparse

from dsnvo.configs import presets

from . import depth, pipeline, tools


def _add_train_args(p: argparse.ArgumentParser) -> None:
    """``dsnvo train`` options; defaults and help from :class:`~dsnvo.depth.train.config.TrainOptions`."""
    from dsnvo.core.config import field_docs
    from dsnvo.depth.train.config import TrainOptions, train_default

    docs = field_docs(TrainOptions)

    def opt(name: str, *flags, **kw):
        dest = name.replace("-", "_")
        if "default" not in kw and kw.get("action") != "store_true" and not kw.get("required"):
            kw["default"] = train_default(dest)
        kw.setdefault("help", docs.get(dest, ""))
        if "default" in kw and kw["default"] not in (None, False) and kw.get("action") != "store_true":
            kw["help"] += f" (default {kw['default']})"
        p.add_argument(f"--{name}", *flags, **kw)

    opt("data", required=True)
    opt("dataset", choices=["kitti-depth", "kitti-odometry", "kitti-raw", "synthetic"])
    opt("seqs", default=None, help="sequences (KITTI Odometry / synthetic names or raw drives such as "
                                   "2011_09_26/0009, under ROOT or beside its sequences/), comma-separated: "
                                   "SEQ, SEQ@STEP or SEQ@STEPxN (each sample N times)")
    opt("encoder")
    opt("decoder-width", type=int)
    opt("loss")
    opt("attention", action="store_true")
    opt("normals", action="store_true")
    opt("sparse-input", type=int, metavar="N")
    opt("epochs", type=int)
    opt("batch-size", type=int)
    opt("lr", type=float)
    opt("height", type=int)
    opt("width", type=int)
    opt("max-depth", type=float)
    opt("max-steps", type=int)
    opt("out", required=True)
    opt("resume", action="store_true")
    opt("init")
    opt("seed", type=int)
    opt("threads", type=int)
    opt("target", choices=["gt", "lidar", "stereo", "auto"])
    opt("max-frames", type=int)
    opt("frame-step", type=int)
    opt("save-every", type=int)
    opt("half", action="store_true")
    opt("output", choices=["log", "sigmoid"])
    opt("min-depth", type=float)
    opt("uncertainty", action="store_true")
    opt("nll-weight", type=float)
    opt("zoom", type=float)
    opt("aug-brightness", type=float)
    opt("aug-gamma", type=float)
    opt("silog-lambda", type=float)
    opt("val-frac", type=float)
    opt("val-every", type=int)
    opt("val-lidar")
    opt("right-images", action="store_true")
    opt("photometric", type=float)
    opt("quiet", action="store_true")


def _add_run_args(p: argparse.ArgumentParser) -> None:
    """Options shared by ``run`` (depth, BA, config layers, output, seed)."""
    p.add_argument("--data", help="dataset root (else $DSNVO_DATA, else config data.root)")
    p.add_argument("--depth", default=None, help="depth provider (dsnvo depth list): dsn[:CKPT], onnx:FILE, torchscript:FILE, python:MOD:FN, "
                   "monodepth2:DIR, folder:DIR, stereo, lidar, gt, none")
    p.add_argument("--ba", dest="ba", action="store_true", default=None, help="bundle adjustment after each keyframe (default)")
    p.add_argument("--no-ba", dest="ba", action="store_false", help="disable bundle adjustment")
    p.add_argument("--final-ba", action="store_true", default=None, help="full BA over all keyframes at the end")
    p.add_argument("--config", help="TOML or YAML config file")
    p.add_argument("--preset", choices=sorted(presets()), default=None,
                   help="configuration layer under --config (dsnvo/configs): 'cnn-svo' (alias 'paper') = CNN-SVO as "
                        "the paper ran it")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field")
    p.add_argument("--out", help="output directory (default ./runs)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--strict", action="store_true", default=None,
                   help="turn input-mismatch warnings into errors (e.g. a colour-trained network on a grey-only sequence)")


def build_parser() -> argparse.ArgumentParser:
    """The ``dsnvo`` parser; ``args.func(args)`` is the chosen subcommand's adapter (returns the text to print)."""
    from dsnvo import __version__
    from dsnvo.depth.eval.evaluate import REFERENCES

    parser = argparse.ArgumentParser(prog="dsnvo", description="Monocular VO with a learned depth prior (DSN + CNN-SVO + BA)")
    parser.add_argument("--version", action="version", version=f"dsnvo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("run", help="run visual odometry on one sequence")
    p.add_argument("--seq", required=True, help="KITTI Odometry sequence (07), raw drive (2011_09_26/0009) or synthetic preset (sim00..sim06)")
    p.add_argument("--frames", help="frame range A:B")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in the same output directory")
    p.add_argument("--name", help="run name (default: <depth>-<ba|noba>-s<seed>)")
    p.add_argument("--record", action="store_true",
                   help="also write a Rerun recording (RUN_DIR/recording.rrd; needs pip install 'dsnvo[viz]')")
    p.add_argument("--record-images", type=int, default=5, metavar="N",
                   help="with --record: log the camera image every N frames (default 5; 0: none)")
    _add_run_args(p)
    p.set_defaults(func=pipeline.run_cli)

    p = sub.add_parser("compare", help="table of ATE over sequences x depth sources x BA x runs")
    p.add_argument("--seqs", required=True, help="e.g. 00-10 or 06,07 or sim00,sim01")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--ba-mode", "--ba", dest="ba_mode", choices=["on", "off", "both"], default="on")
    p.add_argument("--executor", choices=["local", "ray"], default="local")
    p.add_argument("--address", help="Ray cluster address (default: local instance on loopback)")
    p.add_argument("--jobs", type=int, default=None)
    p.add_argument("--frames", help="frame range A:B for every sequence")
    p.add_argument("--data", help="dataset root")
    p.add_argument("--depth", default="dsn,none", help="comma-separated depth providers")
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", help="output directory (default ./runs)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=pipeline.compare_cli)

    p = sub.add_parser("demo", help="embedded demo on a synthetic sequence (no download)")
    p.add_argument("--out", help="output directory (default ./runs/demo)")
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=pipeline.demo_cli)

    p = sub.add_parser("view", help="open a run's Rerun recording (or print the command to open it elsewhere)")
    p.add_argument("run_dir", help="run directory (with recording.rrd) or the .rrd file")
    p.add_argument("--print-only", action="store_true", help="print the rerun command, do not start the viewer")
    p.set_defaults(func=tools.view_cli)

    p = sub.add_parser("eval", help="evaluate an estimated trajectory against ground truth")
    p.add_argument("--gt", required=True)
    p.add_argument("--est", required=True)
    p.add_argument("--format", choices=["kitti", "tum"], default="kitti")
    p.add_argument("--align", choices=["sim3", "se3"], default="sim3")
    p.add_argument("--plot", help="trajectory plot (PNG or PDF)")
    p.add_argument("--json", help="metrics JSON")
    p.set_defaults(func=tools.eval_cli)

    p = sub.add_parser("data", help="datasets")
    dsub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    q = dsub.add_parser("synth", help="render a synthetic sequence in the KITTI layout")
    q.add_argument("--seq", default="sim00", help="preset name (sim00..sim06)")
    q.add_argument("--out", required=True, help="dataset root to write into")
    q.add_argument("--frames", type=int, default=None)
    q.add_argument("--size", help="WxH, e.g. 1241x376")
    q.add_argument("--seed", type=int, default=None)
    q.set_defaults(func=tools.data_synth_cli)
    q = dsub.add_parser("check", help="list and check what dsnvo reads under a dataset root (layouts, frames, GT, LiDAR)")
    q.add_argument("--data", required=True, help="dataset root: a KITTI Odometry tree, KITTI raw date folders, or both")
    q.set_defaults(func=tools.data_check_cli)

    p = sub.add_parser("depth", help="depth network tools")
    dsub = p.add_subparsers(dest="depth_command", metavar="SUBCOMMAND")
    q = dsub.add_parser("info", help="parameter counts against the paper's encoder table")
    q.add_argument("--encoder", default="all")
    q.add_argument("--decoder-width", type=int, default=None)
    q.add_argument("--height", type=int, default=352)
    q.add_argument("--width", type=int, default=704)
    q.set_defaults(func=depth.depth_info_cli)
    q = dsub.add_parser("calibrate", help="fit a range calibration of a checkpoint on its training or held-out frames")
    q.add_argument("--ckpt", required=True, help="checkpoint to calibrate")
    q.add_argument("--data", required=True, help="the training root (as given to dsnvo train)")
    q.add_argument("--dataset", choices=["kitti-odometry", "kitti-raw", "synthetic"], default="kitti-odometry")
    q.add_argument("--seqs", required=True, help="the training sequences (as given to dsnvo train)")
    q.add_argument("--target", choices=["gt", "lidar", "stereo", "auto"], default="auto")
    q.add_argument("--val-frac", type=float, default=0.2, help="held-out fraction of the real sequences (as in training)")
    q.add_argument("--fit-on", choices=["train", "val"], default="train",
                   help="fit on the training frames or on the held-out validation frames (the bias on unseen frames)")
    q.add_argument("--min-fit-depth", type=float, default=2.0,
                   help="true depths below this (m) are left out of the fit (few, unreliable SGBM pixels on a small split)")
    q.add_argument("--out", required=True, help="calibrated checkpoint to write")
    q.set_defaults(func=depth.depth_calibrate_cli)
    q = dsub.add_parser("list", help="the depth providers: built in, and registered by installed packages")
    q.set_defaults(func=depth.depth_list_cli)
    q = dsub.add_parser("export", help="write a DSN checkpoint as an ONNX or TorchScript network (for onnx:/torchscript:)")
    q.add_argument("--ckpt", default=None, help="checkpoint to export (default: the shipped DSN)")
    q.add_argument("--format", choices=["onnx", "torchscript"], default="onnx")
    q.add_argument("--out", required=True, help="file to write")
    q.set_defaults(func=depth.depth_export_cli)

    p = sub.add_parser("depth-eval", help="depth metrics of a provider against ground-truth depth")
    p.add_argument("--data", required=True,
                   help="KITTI Depth style folder, a KITTI odometry/synthetic root, or a KITTI raw root (date folders)")
    p.add_argument("--dataset", choices=["kitti-depth", "kitti-odometry", "kitti-raw", "synthetic"], default="kitti-depth",
                   help="kitti-raw: a raw drive, its LiDAR scans projected into the camera as the reference")
    p.add_argument("--seq", help="sequence for kitti-odometry/synthetic, drive for kitti-raw (2011_09_26/0009)")
    p.add_argument("--depth", default="dsn", help="depth provider")
    p.add_argument("--cap", type=float, default=80.0, help="max depth evaluated, metres (50 or 80)")
    p.add_argument("--crop", choices=["garg", "eigen", "none"], default="garg")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--json", help="write metrics JSON")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--frames", help="frame index range A:B (B exclusive)")
    p.add_argument("--reference", choices=REFERENCES, default="auto",
                   help="reference depth of an odometry sequence: auto = depth_gt, else SGBM when it has right images, "
                        "else depth triangulated at tracked corners from the ground-truth poses")
    p.set_defaults(func=depth.depth_eval_cli)

    p = sub.add_parser("train", help="train the DSN")
    _add_train_args(p)
    p.set_defaults(func=depth.train_cli)

    p = sub.add_parser("config", help="configuration")
    csub = p.add_subparsers(dest="config_command", metavar="SUBCOMMAND")
    q = csub.add_parser("show", help="print the resolved configuration with documentation")
    q.add_argument("--config")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    q.set_defaults(func=pipeline.config_show_cli)
    q = csub.add_parser("doc", help="write the configuration reference (Markdown, docs/configuration.md)")
    q.add_argument("--out", help="file to write (default: print it)")
    q.set_defaults(func=pipeline.config_doc_cli)
    return parser
