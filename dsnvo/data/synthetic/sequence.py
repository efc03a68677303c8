"""Writing a synthetic sequence to disk (KITTI Odometry layout) and the preset cache.

:func:`synthesize_sequence` renders a preset or config into a dataset root,
atomically; :func:`ensure_preset` renders a preset into the cache on first use
and reuses it while its recorded configuration matches.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from dsnvo.core.errors import DataError

from .presets import SynthOptions, resolve, synth_camera
from .render import render_frames


_MARKER = ".complete"


def _config_json(cfg: SynthOptions) -> str:
    d = asdict(cfg)
    if not d.get("guard_rail"):
        d.pop("guard_rail", None)  # unchanged JSON (and caches) for the older presets
    return json.dumps(d, sort_keys=True)


def synthesize_sequence(name_or_config, root, n_frames=None, size=None, seed=None) -> Path:
    """Render a sequence into ``ROOT`` in the KITTI Odometry layout; returns the sequence dir.

    Writes ``ROOT/sequences/<name>/{image_0,image_1,depth_0}/NNNNNN.png`` (grey
    left/right, KITTI-depth uint16 metres x 256), ``calib.txt`` (P0..P3),
    ``times.txt`` (0.1 s steps), ``config.json`` and ``ROOT/poses/<name>.txt``.
    The sequence is rendered into a hidden ``.<name>.partial-PID`` folder, renamed
    into place (replacing an older copy), then the poses and last the
    ``.complete`` marker are written, so a crash never leaves a half sequence
    under the real name or one that looks complete.
    A preset name, or a :class:`SynthOptions` (named ``synth_<path>_<seed>``), is
    accepted; ``n_frames``/``size`` ``(W, H)``/``seed`` override it. Depths beyond
    255.99 m (KITTI-depth range) are stored as 0. Same config -> byte-identical files.

    Parameters
    ----------
    name_or_config : str or SynthOptions
        Preset name or config (see :func:`~.presets.resolve`).
    root : str or Path
        Dataset root to write into.
    n_frames, size, seed : optional
        Overrides of the config (``size`` = ``(W, H)`` px).

    Returns
    -------
    Path
        ``ROOT/sequences/<name>``.

    Raises
    ------
    DataError
        When an image cannot be written.
    """
    from ..kitti_depth import write_depth_png
    from ..trajio import atomic_write_text, write_kitti_poses
    from dsnvo.core.types import Trajectory

    name, cfg = resolve(name_or_config, n_frames, size, seed)
    root = Path(root)
    seq = root / "sequences" / name
    # render into a private folder, then swap it in: a crash never leaves a
    # half-written sequence under the real name
    tmp = root / "sequences" / f".{name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    for sub in ("image_0", "image_1", "depth_0"):
        (tmp / sub).mkdir(parents=True)
    (root / "poses").mkdir(parents=True, exist_ok=True)
    cam = synth_camera(cfg)
    poses = []
    try:
        for i, T, left, right, depth in render_frames(cfg):
            for sub, img in (("image_0", left), ("image_1", right)):
                if not cv2.imwrite(str(tmp / sub / f"{i:06d}.png"), img):
                    raise DataError(f"{seq / sub / f'{i:06d}.png'}: could not write image")
            write_depth_png(tmp / "depth_0" / f"{i:06d}.png", depth)
            poses.append(T)
        P0, P1 = cam.P(), cam.P(right=True)
        calib = [("P0", P0), ("P1", P1), ("P2", P0), ("P3", P1)]
        lines = [f"{k}: " + " ".join("%.17g" % x for x in P.reshape(-1)) for k, P in calib]
        atomic_write_text(tmp / "calib.txt", "\n".join(lines) + "\n")
        times = np.arange(cfg.n_frames) * 0.1
        atomic_write_text(tmp / "times.txt", "".join(f"{t:.6e}\n" for t in times))
        atomic_write_text(tmp / "config.json", _config_json(cfg) + "\n")
        old = None
        if seq.exists():
            old = root / "sequences" / f".{name}.old-{os.getpid()}"
            os.replace(seq, old)
        os.replace(tmp, seq)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        write_kitti_poses(root / "poses" / f"{name}.txt", Trajectory.from_se3(times, poses))
        atomic_write_text(seq / _MARKER, _config_json(cfg) + "\n")  # last: the sequence is complete
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return seq


def default_cache_dir() -> Path:
    """Where rendered presets are cached.

    Returns
    -------
    Path
        ``$DSNVO_CACHE`` when set, else ``~/.cache/dsnvo/synthetic``.
    """
    env = os.environ.get("DSNVO_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "dsnvo" / "synthetic"


def ensure_preset(name: str, cache_dir=None) -> Path:
    """Return a KITTI root holding preset ``name``, rendering it on first use.

    An existing sequence is reused only when its completion marker exists and
    records the same configuration; otherwise it is (re)rendered.

    Parameters
    ----------
    name : str
        A key of :data:`~.presets.PRESETS`.
    cache_dir : str or Path, optional
        Dataset root of the cache (default :func:`default_cache_dir`).

    Returns
    -------
    Path
        The dataset root holding ``sequences/<name>``.
    """
    _, cfg = resolve(name)
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    marker = root / "sequences" / name / _MARKER
    if marker.exists() and marker.read_text().strip() == _config_json(cfg):
        return root
    synthesize_sequence(name, root)
    return root
