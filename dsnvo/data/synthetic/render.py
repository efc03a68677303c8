"""Rendering a whole sequence in memory, with the photometric faults applied.

:func:`render_frames` yields left/right grey images and left depth per frame;
:func:`_photometric` applies a config's :class:`~.presets.PhotometricFaults`
(exposure jumps and drift, gain steps, black frames, vignetting, sensor noise)
to the linear render before quantisation.
"""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np

from dsnvo.core.lie import SE3

from .path import camera_path
from .presets import PhotometricFaults, SynthOptions, resolve, synth_camera
from .scene import StreetWorld


# ------------------------------------------------------------------------------- photometry
def _photometric(img: np.ndarray, index: int, faults: PhotometricFaults | None, seed: int, cam: int) -> np.ndarray:
    """Apply exposure/gain/vignetting/noise to a float display-scale image, return uint8."""
    if faults is None:
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if index in set(int(b) for b in faults.black_frames):
        return np.zeros(img.shape, np.uint8)
    stops = sum(float(st) for f, st in faults.exposure_jumps if index >= f)
    stops += faults.exposure_drift * math.sin(2 * math.pi * index / 150.0)
    gain = 1.0
    for f, g in faults.gain_steps:
        if index >= f:
            gain *= float(g)
    lin = (np.clip(img, 0, 255) / 255.0) ** 2.2 * (2.0**stops) * gain
    if faults.vignetting > 0:
        H, W = img.shape
        yy, xx = np.mgrid[0:H, 0:W]
        r2 = ((xx - (W - 1) / 2) / ((W - 1) / 2)) ** 2 + ((yy - (H - 1) / 2) / ((H - 1) / 2)) ** 2
        lin = lin * (1.0 - faults.vignetting * r2 / 2.0)
    out = 255.0 * np.clip(lin, 0, 1) ** (1 / 2.2)
    if faults.noise_sigma > 0:
        rng = np.random.default_rng([seed, 5, index, cam])
        out = out + rng.normal(0.0, faults.noise_sigma, out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)



def render_frames(config: SynthOptions | str) -> Iterator[tuple[int, SE3, np.ndarray, np.ndarray, np.ndarray]]:
    """Render a sequence in memory, frame by frame.

    Parameters
    ----------
    config : SynthOptions or str
        The sequence, or a preset name.

    Yields
    ------
    (int, SE3, ndarray, ndarray, ndarray)
        ``(index, T_w_c, left, right, depth)``: ``left``/``right`` are (H, W)
        uint8 grey images (photometric faults applied), ``depth`` the left
        z-depth (H, W) float32 metres, 0 = sky.
    """
    if not isinstance(config, SynthOptions):
        config = resolve(config)[1]
    poses = camera_path(config)
    world = StreetWorld(config, poses)
    cam = synth_camera(config)
    right_off = SE3(t=[cam.baseline, 0.0, 0.0])
    for i, T in enumerate(poses):
        lf, depth = world._render_linear(T, cam)
        rf, _ = world._render_linear(T @ right_off, cam)
        left = _photometric(lf, i, config.photometric, config.seed, 0)
        right = _photometric(rf, i, config.photometric, config.seed, 1)
        yield i, T, left, right, depth
