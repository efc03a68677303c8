"""Depth quality of a DSN checkpoint on real frames: metrics, bias per range, uncertainty calibration.

    python benchmarks/depth_quality.py [--ckpt dsnvo/depth/weights/dsn_default.pt] [--shared $DSNVO_SHARED_DATA]
        [--zoom 1.4+2] [--height 1.65] [--json out.json] [--no-write]

Rewrites the ``depth_quality`` block of BENCHMARKS.md (with the commit; not with
``--ckpt`` or ``--no-write``).

Evaluation sets (all real, none trained on by the shipped checkpoint):

* ``kitti_depth_samples``: annotated LiDAR (3 frames of other drives);
* ``r26a`` validation frames (the last 20 % of the raw training drive, held
  out), against SGBM stereo depth with the left-right check;
* KITTI odometry 06 (51 frames) against the same SGBM depth;
* KITTI odometry 07 (160 frames, monocular) against depth triangulated at
  tracked corners from its ground-truth poses (:mod:`dsnvo.depth.eval.pose_depth`,
  sparse: the pixels the VO tracks).

For each: AbsRel, delta1, the median pred/true per range bin (all pixels and
the front end's corners), and, when the checkpoint has an uncertainty head,
the Laplacian NLL of the log-depth error and the sparsification curve: AbsRel
of the pixels left after removing the most uncertain 0, 10, ..., 90 %
(by the predicted sigma/depth) next to the oracle curve (removing the largest
errors first) and the area between them (AUSE; lower is better).

Every set is evaluated three times: the network on the whole image (``dsn``), with
its zoomed centre crops (``dsn,zoom=Z``, ``--zoom``; ``--zoom ""`` skips it) and
with the camera-height scale adapter (``dsn,scale=height,height=H``, ``--height``,
KITTI's 1.65 m; ``--height ""`` skips it; a fresh adapter per set, so its running
factor starts anew on each drive). On the LiDAR sets with right images (drive
0009) the stereo provider is evaluated too: its dense SGBM map (``stereo,corners=0``)
and its own matches at the corners the front end detects (``stereo``, what the front
end reads; each matched corner takes the nearest LiDAR pixel within 2 px): its bias
per range and whether its sigma (the disparity model) covers its error. For every
provider with a sigma, the median of |error| / sigma per range bin (0.67 where the
sigma is a calibrated Gaussian's; larger: the sigma is too small).
"""

from __future__ import annotations

import argparse
import os
import json
import sys
import time
from pathlib import Path

import numpy as np


#: the folder of real KITTI clips (``$DSNVO_SHARED_DATA``, as in benchmarks/_doc.py)
SHARED = Path(os.environ.get("DSNVO_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data")

def sparsification(rel_err: np.ndarray, unc: np.ndarray, steps: int = 10) -> dict:
    """AbsRel after removing the most uncertain fractions 0, 1/steps, ...; oracle; AUSE."""
    fr = np.arange(steps) / steps
    order_u = np.argsort(-unc)
    order_o = np.argsort(-rel_err)
    n = rel_err.size
    curve = [float(rel_err[order_u[int(f * n):]].mean()) for f in fr]
    oracle = [float(rel_err[order_o[int(f * n):]].mean()) for f in fr]
    ause = float(np.mean(np.array(curve) - np.array(oracle)))
    return {"fractions": fr.tolist(), "abs_rel": curve, "oracle": oracle, "ause": ause}


def binned_median(values: np.ndarray, true: np.ndarray) -> list[float]:
    """The median of ``values`` per ground-truth range bin of ``true`` (NaN for an empty bin)."""
    from dsnvo.depth.eval.metrics import RANGE_BINS

    sel = [(true > lo) & (true <= hi) for lo, hi in RANGE_BINS]
    return [float(np.median(values[b])) if b.any() else float("nan") for b in sel]


def evaluate(provider, items, name: str) -> dict:
    from dsnvo.depth.eval.evaluate import evaluate_provider
    from dsnvo.depth.eval.metrics import eval_mask

    items = list(items)
    m = evaluate_provider(provider, items, bins=True, corners=True)
    out = {"set": name, "frames": m["frames"], "abs_rel": m["abs_rel"], "d1": m["d1"], "rmse": m["rmse"],
           "bins": m["bins"], "corner_bins": m["corner_bins"], "frame_ratio": m["frame_ratio"]}
    if provider.has_sigma:
        errs, uncs, nll, true, z = [], [], [], [], []
        for fr, cam, gt in items:
            dm = provider.predict(fr, cam)
            ok = eval_mask(gt) & (dm.depth > 0) & np.isfinite(dm.sigma) & (dm.sigma > 0)
            r = np.abs(dm.depth[ok] - gt[ok]) / gt[ok]
            b = dm.sigma[ok] / dm.depth[ok] / np.sqrt(2.0)  # Laplace scale of the log error
            lr = np.abs(np.log(dm.depth[ok]) - np.log(gt[ok]))
            errs.append(r)
            uncs.append(b)
            nll.append(lr / b + np.log(b) + np.log(2.0))
            true.append(gt[ok])
            z.append(np.abs(dm.depth[ok] - gt[ok]) / dm.sigma[ok])
        out["nll"] = float(np.mean(np.concatenate(nll)))
        out["sparsification"] = sparsification(np.concatenate(errs), np.concatenate(uncs))
        out["err_sigma"] = binned_median(np.concatenate(z), np.concatenate(true))
    return out


def corner_matches(provider, items, name: str, radius: int = 2) -> dict:
    """The stereo provider's own matches at the corners the front end detects (what the front end
    reads: :meth:`CornerStereoDepth.sample`) against the reference, each matched corner taking the
    nearest valid reference pixel within ``radius`` px: a row of the table (per range bin the median
    pred/true, AbsRel, delta1 and the median |error| / sigma)."""
    import cv2

    from dsnvo.depth.eval.metrics import RANGE_BINS, depth_errors, eval_mask
    from dsnvo.frontend.features import detect_corners
    from dsnvo.frontend.options import FrontendOptions

    k = np.arange(-radius, radius + 1)
    du, dv = (a.ravel() for a in np.meshgrid(k, k))
    near = np.argsort(du**2 + dv**2, kind="stable")  # offsets, nearest first
    du, dv = du[near], dv[near]
    pred, true, sig = [], [], []
    for fr, cam, gt in items:
        img = np.asarray(fr.image)
        uv, _ = detect_corners(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img, FrontendOptions())
        d, sd = provider.predict(fr, cam).sample(uv)
        ok, (h, w) = eval_mask(gt), gt.shape
        u = np.rint(uv[:, 0]).astype(int)[:, None] + du[None]
        v = np.rint(uv[:, 1]).astype(int)[:, None] + dv[None]
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        valid = np.zeros(u.shape, bool)
        valid[inside] = ok[v[inside], u[inside]]
        rows = np.flatnonzero(valid.any(1) & np.isfinite(d) & (d > 0) & np.isfinite(sd) & (sd > 0))
        j = np.argmax(valid[rows], 1)
        pred.append(d[rows])
        sig.append(sd[rows])
        true.append(gt[v[rows, j], u[rows, j]])
    p, g, sd = (np.concatenate(a) for a in (pred, true, sig))
    r = p / g
    bins = []
    for lo, hi in RANGE_BINS:
        b = (g > lo) & (g <= hi)
        bins.append({"lo": lo, "hi": hi, "n": int(b.sum()), "ratio": float(np.median(r[b])) if b.any() else float("nan"),
                     "abs_rel": float(np.mean(np.abs(r[b] - 1))) if b.any() else float("nan")})
    e = depth_errors(p, g)
    return {"set": name, "frames": len(items), "abs_rel": e["abs_rel"], "d1": e["d1"], "rmse": e["rmse"],
            "bins": bins, "corner_bins": bins, "frame_ratio": {"frames": 0},
            "err_sigma": binned_median(np.abs(p - g) / sd, g), "matches": int(len(g))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", default=None)
    ap.add_argument("--shared", default=str(SHARED))
    ap.add_argument("--json", default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--zoom", default="1.4+2", help="also evaluate dsn,zoom=THIS (empty: only the whole image)")
    ap.add_argument("--height", default="1.65", help="also evaluate dsn,scale=height,height=THIS (metres; empty: skip)")
    ap.add_argument("--no-write", action="store_true", help="do not rewrite BENCHMARKS.md's depth_quality block")
    args = ap.parse_args()
    t0 = time.perf_counter()

    from dsnvo.data.kitti import KittiOdometry
    from dsnvo.depth.eval.evaluate import _odometry_items, _open_reader, kitti_depth_items
    from dsnvo.depth.providers import StereoProvider, make_provider

    shared = Path(args.shared)
    base = f"dsn:{args.ckpt}" if args.ckpt else "dsn"
    specs = ([base] + ([f"{base},zoom={args.zoom}"] if args.zoom else [])
             + ([f"{base},scale=height,height={args.height}"] if args.height else []))
    sets = []
    lidar = shared / "kitti_depth_samples"
    if lidar.is_dir():
        sets.append(("kitti_depth_samples (LiDAR)", list(kitti_depth_items(lidar))))
    ref = StereoProvider()
    r26a = shared / "kitti_train"
    if (r26a / "sequences" / "r26a").is_dir():
        sets.append(("r26a frames 151-188 (SGBM)", list(_odometry_items(KittiOdometry(r26a, "r26a"), ref, (151, None)))))
    k06 = shared / "kitti"
    if (k06 / "sequences" / "06" / "image_1").is_dir():
        sets.append(("KITTI 06 frames 0-50 (SGBM)", list(_odometry_items(KittiOdometry(k06, "06"), ref))))
    if (k06 / "poses" / "07.txt").is_file() and (k06 / "sequences" / "07").is_dir():
        from dsnvo.depth.eval.pose_depth import PoseDepthReference

        tri = PoseDepthReference(KittiOdometry(k06, "07"))
        sets.append(("KITTI 07 frames 0-159 (GT poses, triangulated)", list(_odometry_items(KittiOdometry(k06, "07"), tri))))
    raw = shared / "kitti_raw"
    if (raw / "2011_09_26" / "2011_09_26_drive_0009_sync").is_dir():
        sets.append(("raw 2011_09_26_drive_0009 frames 0-50 (LiDAR)",
                     list(_odometry_items(_open_reader(raw, "2011_09_26/0009", "kitti-raw"), None))))
    # one provider per spec, but the height adapter anew for each set: its running factor is per drive
    stateless = {spec: make_provider(spec, threads=args.threads) for spec in specs if "scale=height" not in spec}
    res = []
    for name, items in sets:
        for spec in specs:
            p = stateless.get(spec) or make_provider(spec, threads=args.threads)
            r = evaluate(p, items, name)
            r["provider"] = spec.replace(base, "dsn", 1)
            res.append(r)
        if "LiDAR" in name and all(fr.right is not None for fr, _, _ in items):
            r = evaluate(make_provider("stereo,corners=0"), items, name)
            r["provider"] = "stereo,corners=0"
            res.append(r)
            r = corner_matches(make_provider("stereo"), items, name)
            r["provider"] = "stereo"
            res.append(r)
    prov = stateless[base]
    print(f"checkpoint: {prov.notes[0]}")
    for r in res:
        bins = " ".join(f"{b['lo']:.0f}-{b['hi']:.0f}:{b['ratio']:.3f}" for b in r["bins"])
        cb = " ".join(f"{b['ratio']:.3f}" for b in r["corner_bins"])
        fr = r["frame_ratio"]
        line = (f"{r['set']:<30} {r['provider']:<14} AbsRel {r['abs_rel']:.3f} d1 {r['d1']:.3f} | pred/true {bins} | corners {cb}"
                + (f" | per frame p10-p90 {fr['p10']:.3f}-{fr['p90']:.3f}" if fr["frames"] else ""))
        if "nll" in r:
            line += (f" | NLL {r['nll']:.3f} AUSE {r['sparsification']['ause']:.4f} | |err|/sigma "
                     + " ".join(f"{v:.2f}" for v in r["err_sigma"]))
        print(line)
        if "sparsification" in r:
            sp = r["sparsification"]
            print(f"{'':45} sparsification AbsRel " + " ".join(f"{v:.3f}" for v in sp["abs_rel"])
                  + " | oracle " + " ".join(f"{v:.3f}" for v in sp["oracle"]))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    if not args.no_write and not args.ckpt:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from benchmarks._doc import commit, write_block

        write_block("depth_quality", "benchmarks/depth_quality.py",
                    markdown(res, commit(), prov.notes[0], time.perf_counter() - t0))


def markdown(res: list[dict], sha: str, checkpoint: str, wall: float) -> str:
    """The depth-quality table of BENCHMARKS.md: one row per evaluation set."""
    from benchmarks._doc import measured_at

    lines = [f"{measured_at(sha)}, `python benchmarks/depth_quality.py` "
             f"({wall:.0f} s); {checkpoint}. pred/true = median predicted / true depth per range bin "
             "(0-10, 10-20, 20-40, 40-80 m), over all valid pixels and over the front end's corners; "
             "per frame: 10th-90th percentile over the frames of each frame's median pred/true (the scale's change "
             "from scene to scene); "
             "`dsn,zoom=Z`: the same network with its zoomed centre crops (`DSNProvider`); "
             "`dsn,scale=height,height=H`: with the camera-height scale adapter (road plane rescaled to H m, "
             "running median over the set's frames); on the LiDAR sets with right images, `stereo,corners=0`: the "
             "stereo provider's dense SGBM map, `stereo`: its own matches at the front end's corners (what the front end "
             "reads; the nearest LiDAR pixel within 2 px of each; pred/true over the matches); |err| / sigma: the median per range bin of the error over the provider's "
             "sigma (0.67 for a calibrated Gaussian sigma; larger: the sigma is too small).", "",
             "| set | provider | AbsRel | delta1 | pred/true (all) | pred/true (corners) | per frame | NLL | AUSE | "
             "\\|err\\| / sigma |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res:
        bins = " / ".join(f"{b['ratio']:.2f}" for b in r["bins"])
        cb = " / ".join(f"{b['ratio']:.2f}" for b in r["corner_bins"])
        nll = f"{r['nll']:.3f}" if "nll" in r else "-"
        ause = f"{r['sparsification']['ause']:.4f}" if "sparsification" in r else "-"
        fr = r["frame_ratio"]
        pf = f"{fr['p10']:.2f}-{fr['p90']:.2f}" if fr["frames"] else "-"
        es = " / ".join(f"{v:.2f}" for v in r["err_sigma"]) if "err_sigma" in r else "-"
        lines.append(f"| {r['set']} | `{r['provider']}` | {r['abs_rel']:.3f} | {r['d1']:.3f} | {bins} | {cb} | {pf} | {nll} | "
                     f"{ause} | {es} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
