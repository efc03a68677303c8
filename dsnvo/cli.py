"""Command line: argument parsing, dispatch and exit codes, nothing else.

Every subcommand handler calls one library function and prints its result.
Errors derived from :class:`dsnvo.core.errors.DsnvoError` are caught once in
:func:`main` and printed as a single line; the exit code is the error class's
``exit_code`` (see README, "Exit codes").
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from dsnvo.core.errors import ConfigError, DsnvoError


# --------------------------------------------------------------------------- eval
def _cmd_eval(args) -> int:
    from dsnvo.eval.report import evaluate_files, format_report

    result = evaluate_files(args.gt, args.est, fmt=args.format, align=args.align, plot=args.plot, json_out=args.json)
    print(format_report(result))
    return 0


# --------------------------------------------------------------------------- data
def _cmd_data_synth(args) -> int:
    from dsnvo.data.synthetic import synthesize_sequence

    size = None
    if args.size:
        try:
            w, h = (int(x) for x in args.size.lower().split("x"))
        except ValueError:
            raise ConfigError(f"--size must look like 1241x376, got {args.size!r}") from None
        size = (w, h)
    path = synthesize_sequence(args.seq, args.out, n_frames=args.frames, size=size, seed=args.seed)
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------- depth
def _cmd_depth_info(args) -> int:
    from dsnvo.depth.info import format_depth_info

    print(format_depth_info(args.encoder, decoder_width=args.decoder_width, height=args.height, width=args.width))
    return 0


def _cmd_depth_calibrate(args) -> int:
    from dsnvo.depth.calibration import calibrate_checkpoint
    from dsnvo.depth.checkpoint import read_checkpoint
    from dsnvo.depth.train import TrainConfig

    meta = read_checkpoint(args.ckpt)["meta"]
    h, w = meta["input_size"]
    cfg = TrainConfig(data=args.data, out="", dataset=args.dataset, seqs=[s for s in args.seqs.split(",") if s],
                      target=args.target, val_frac=args.val_frac, height=int(h), width=int(w),
                      max_depth=float(meta["max_depth"]))
    cal = calibrate_checkpoint(args.ckpt, cfg, args.out)
    knots = ", ".join(f"{np.exp(x):.1f}->{np.exp(y):.1f} m" for x, y in zip(cal["log_pred"], cal["log_true"]))
    print(f"calibration (prediction -> true median per range bin): {knots}\nfitted on {cal['fitted_on']}; wrote {args.out}")
    return 0


def _cmd_depth_eval(args) -> int:
    from dsnvo.depth.evaluate import depth_eval_cli

    print(depth_eval_cli(args))
    return 0


def _cmd_train(args) -> int:
    from dsnvo.depth.train import train_cli

    print(train_cli(args))
    return 0


# --------------------------------------------------------------------------- pipeline
def _cmd_run(args) -> int:
    from dsnvo.pipeline import run_cli

    print(run_cli(args))
    return 0


def _cmd_compare(args) -> int:
    from dsnvo.pipeline import compare_cli

    print(compare_cli(args))
    return 0


def _cmd_demo(args) -> int:
    from dsnvo.pipeline import demo_cli

    print(demo_cli(args))
    return 0


def _cmd_view(args) -> int:
    from dsnvo.viz import view

    print(view(args.run_dir, spawn=not args.print_only))
    return 0


def _cmd_config_show(args) -> int:
    from dsnvo.pipeline import config_show_cli

    print(config_show_cli(args))
    return 0


# --------------------------------------------------------------------------- parser
def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", help="dataset root (else $DSNVO_DATA, else config data.root)")
    p.add_argument("--depth", default=None, help="depth provider: dsn[:CKPT], torchscript:FILE, folder:DIR, stereo, gt, none")
    p.add_argument("--ba", dest="ba", action="store_true", default=None, help="bundle adjustment after each keyframe (default)")
    p.add_argument("--no-ba", dest="ba", action="store_false", help="disable bundle adjustment")
    p.add_argument("--final-ba", action="store_true", default=None, help="full BA over all keyframes at the end")
    p.add_argument("--config", help="TOML or YAML config file")
    p.add_argument("--preset", choices=["paper"], default=None,
                   help="configuration layer under --config: 'paper' = CNN-SVO's vo_kitti.yaml parameters, no BA depth priors")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config field")
    p.add_argument("--out", help="output directory (default ./runs)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    from dsnvo import __version__

    parser = argparse.ArgumentParser(prog="dsnvo", description="Monocular VO with a learned depth prior (DSN + CNN-SVO + BA)")
    parser.add_argument("--version", action="version", version=f"dsnvo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("run", help="run visual odometry on one sequence")
    p.add_argument("--seq", required=True, help="KITTI id (00..21) or synthetic preset (sim00..)")
    p.add_argument("--frames", help="frame range A:B")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in the same output directory")
    p.add_argument("--name", help="run name (default: <depth>-<ba|noba>-s<seed>)")
    p.add_argument("--record", action="store_true",
                   help="also write a Rerun recording (RUN_DIR/recording.rrd; needs pip install 'dsnvo[viz]')")
    p.add_argument("--record-images", type=int, default=5, metavar="N",
                   help="with --record: log the camera image every N frames (default 5; 0: none)")
    _add_run_args(p)
    p.set_defaults(func=_cmd_run)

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
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("demo", help="embedded demo on a synthetic sequence (no download)")
    p.add_argument("--out", help="output directory (default ./runs/demo)")
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("view", help="open a run's Rerun recording (or print the command to open it elsewhere)")
    p.add_argument("run_dir", help="run directory (with recording.rrd) or the .rrd file")
    p.add_argument("--print-only", action="store_true", help="print the rerun command, do not start the viewer")
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("eval", help="evaluate an estimated trajectory against ground truth")
    p.add_argument("--gt", required=True)
    p.add_argument("--est", required=True)
    p.add_argument("--format", choices=["kitti", "tum"], default="kitti")
    p.add_argument("--align", choices=["sim3", "se3"], default="sim3")
    p.add_argument("--plot", help="trajectory plot (PNG or PDF)")
    p.add_argument("--json", help="metrics JSON")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("data", help="datasets")
    dsub = p.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    q = dsub.add_parser("synth", help="render a synthetic sequence in the KITTI layout")
    q.add_argument("--seq", default="sim00", help="preset name (sim00..sim06)")
    q.add_argument("--out", required=True, help="dataset root to write into")
    q.add_argument("--frames", type=int, default=None)
    q.add_argument("--size", help="WxH, e.g. 1241x376")
    q.add_argument("--seed", type=int, default=None)
    q.set_defaults(func=_cmd_data_synth)

    p = sub.add_parser("depth", help="depth network tools")
    dsub = p.add_subparsers(dest="depth_command", metavar="SUBCOMMAND")
    q = dsub.add_parser("info", help="parameter counts against the paper's encoder table")
    q.add_argument("--encoder", default="all")
    q.add_argument("--decoder-width", type=int, default=None)
    q.add_argument("--height", type=int, default=352)
    q.add_argument("--width", type=int, default=704)
    q.set_defaults(func=_cmd_depth_info)
    q = dsub.add_parser("calibrate", help="fit a range calibration of a checkpoint on its training frames")
    q.add_argument("--ckpt", required=True, help="checkpoint to calibrate")
    q.add_argument("--data", required=True, help="the training root (as given to dsnvo train)")
    q.add_argument("--dataset", choices=["kitti-odometry", "synthetic"], default="kitti-odometry")
    q.add_argument("--seqs", required=True, help="the training sequences (SEQ or SEQ@STEP, as given to dsnvo train)")
    q.add_argument("--target", choices=["gt", "stereo", "auto"], default="auto")
    q.add_argument("--val-frac", type=float, default=0.2, help="held-out fraction left out of the fit (as in training)")
    q.add_argument("--out", required=True, help="calibrated checkpoint to write")
    q.set_defaults(func=_cmd_depth_calibrate)

    p = sub.add_parser("depth-eval", help="depth metrics of a provider against ground-truth depth")
    p.add_argument("--data", required=True, help="KITTI Depth style folder, or a KITTI odometry/synthetic root")
    p.add_argument("--dataset", choices=["kitti-depth", "kitti-odometry", "synthetic"], default="kitti-depth")
    p.add_argument("--seq", help="sequence for kitti-odometry/synthetic")
    p.add_argument("--depth", default="dsn", help="depth provider")
    p.add_argument("--cap", type=float, default=80.0, help="max depth evaluated, metres (50 or 80)")
    p.add_argument("--crop", choices=["garg", "eigen", "none"], default="garg")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--json", help="write metrics JSON")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--frames", help="frame index range A:B (B exclusive)")
    p.set_defaults(func=_cmd_depth_eval)

    p = sub.add_parser("train", help="train the DSN")
    p.add_argument("--data", required=True)
    p.add_argument("--dataset", choices=["kitti-depth", "kitti-odometry", "synthetic"], default="synthetic")
    p.add_argument("--seqs", help="sequences for kitti-odometry/synthetic, comma-separated")
    p.add_argument("--encoder", default="model1")
    p.add_argument("--decoder-width", type=int, default=None)
    p.add_argument("--loss", default="silog+")
    p.add_argument("--attention", action="store_true", help="wrap the loss in the attention loss L_a")
    p.add_argument("--normals", action="store_true")
    p.add_argument("--sparse-input", type=int, default=0, metavar="N")
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=416)
    p.add_argument("--max-depth", type=float, default=80.0)
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--out", required=True, help="checkpoint directory")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--init", help="initialise weights from this checkpoint (fine-tuning)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (fixed for repeatable runs)")
    p.add_argument("--target", choices=["gt", "stereo", "auto"], default="gt",
                   help="training target: ground-truth depth, SGBM stereo depth, or auto (ground truth where the dataset has it, else SGBM)")
    p.add_argument("--max-frames", type=int, default=None, help="frames per sequence")
    p.add_argument("--frame-step", type=int, default=1, help="use every N-th frame")
    p.add_argument("--save-every", type=int, default=200, help="steps between resumable checkpoints")
    p.add_argument("--half", action="store_true", help="store model.pt weights as float16")
    p.add_argument("--output", choices=["log", "sigmoid"], default="log",
                   help="depth output: log-spaced between --min-depth and --max-depth, or the paper's sigmoid x max depth")
    p.add_argument("--min-depth", type=float, default=0.5, help="lower end of the log output (m)")
    p.add_argument("--uncertainty", action="store_true", help="train a per-pixel uncertainty head (Laplacian NLL)")
    p.add_argument("--nll-weight", type=float, default=1.0, help="weight of the uncertainty NLL term")
    p.add_argument("--zoom", type=float, default=1.0, help="max zoom of the focal-consistent scale augmentation (1 = off)")
    p.add_argument("--val-frac", type=float, default=0.0, help="hold out the last fraction of each stereo-target sequence")
    p.add_argument("--val-every", type=int, default=250, help="steps between validations (val.csv, best.pt)")
    p.add_argument("--val-lidar", help="KITTI-Depth folder of real LiDAR to report at every validation (never trained on)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("config", help="configuration")
    csub = p.add_subparsers(dest="config_command", metavar="SUBCOMMAND")
    q = csub.add_parser("show", help="print the resolved configuration with documentation")
    q.add_argument("--config")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    q.set_defaults(func=_cmd_config_show)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except DsnvoError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"dsnvo: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("dsnvo: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
