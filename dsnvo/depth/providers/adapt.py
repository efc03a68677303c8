"""Online self-supervised adaptation of the DSN to the drive it runs on (``--depth dsn,adapt=1``).

A depth network trained on a few drives compresses range on the drives it did not see. The VO
itself supervises it as it goes, without ground truth: its keyframes are images with poses. Every
``every`` keyframes, :class:`AdaptiveDSN` hands a worker thread the last ``window`` keyframes of
the current map (the network input of each and its pose) and the worker takes ``steps``
optimiser steps on a training copy of the network. The loss of a step is the one of
self-supervised monocular depth (Godard et al., "Digging into self-supervised monocular depth
estimation", ICCV 2019), with the poses given instead of learned:

* each keyframe's predicted depth warps its sources into it (``sources``: the keyframes before
  and after it in the window, and the frame just before it, whose pose relative to the keyframe
  is the front end's last motion); per pixel the smallest of their reconstruction errors
  (``alpha (1 - SSIM) / 2 + (1 - alpha) L1``,
  :func:`dsnvo.depth.train.photometric.reconstruction_error`) counts, and only where it is
  smaller than the error of the unwarped source (the auto-mask: pixels that do not move, such
  as the sky or a car at the camera's speed, teach nothing);
* plus ``smooth_weight`` x the edge-aware smoothness of the mean-normalised inverse depth;
* plus, optionally, ``sparse_weight`` x the mean ``|log d - log z|`` at the keyframe's map points
  seen from two keyframes or more (``z``: their depth in the keyframe). Off by default: the map's
  depths start from the network's own prior and stay close to it, so they teach the network its
  own bias (:mod:`dsnvo.frontend.depth_correction` measured that on drive 0009).

The poses are in the map's units divided by the factor the front end applies to the provider's
depth (``depth_scale``, the camera-height correction), i.e. in the provider's own metres: the
photometric loss corrects the shape of the network's depth (its range error) and leaves the global
scale to the camera height; with ``keep_level`` the adapted depth is also scaled so that the
window's median depth stays the checkpoint's (without it the depth drifted towards the map's
level, 0.92 -> 0.74 of the LiDAR's near range on drive 0009). The new weights replace the inference network's at the next job's
submission, ``every`` keyframes later (the main thread waits for the job if it is not done, so a
run is reproducible whatever the machine's speed); the network then predicts the later keyframes.
Batch-norm statistics stay frozen (the network runs in eval mode; a batch of one keyframe would
corrupt them). The range calibration of the checkpoint is applied as a factor computed from the
detached depth (its local slope is not differentiated).

The adapted network is written to the run folder (``dsn_adapted.pt``), a checkpoint that
``--depth dsn:PATH`` takes, with the adapted frames added to its ``trained_on``. What this does
to the depth and the VO is measured in ``benchmarks/adapt.py``.
"""

from __future__ import annotations

import copy
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from dsnvo.core.errors import ConfigError

__all__ = ["AdaptOptions", "AdaptiveDSN", "photometric_adaptation_loss"]


@dataclass
class AdaptOptions:
    """The online adaptation (module docstring).

    every : Keyframes between jobs (and weight swaps).
    steps : Optimiser steps per job.
    window : Newest keyframes of the map a job trains on (>= 2).
    lr : Adam learning rate.
    smooth_weight : Weight of the edge-aware smoothness.
    sparse_weight : Weight of the sparse log-depth loss at the map points (0: off).
    sources : What a keyframe is warped from: its neighbouring ``keyframes`` in the window, the
        ``frames`` just before it (a short baseline, its pose the front end's last motion), or ``both``.
    keep_level : Scale the adapted network's depth so that the window's median depth stays the
        checkpoint's: the adaptation changes the depth's shape, the camera height its level.
    """

    every: int = 2
    steps: int = 4
    window: int = 5
    lr: float = 5e-5
    smooth_weight: float = 1e-3
    sparse_weight: float = 0.0
    sources: str = "both"
    keep_level: bool = True

    def validate(self) -> None:
        """Raise :class:`ConfigError` on an out-of-range value."""
        if self.every < 1 or self.steps < 1 or self.window < 2:
            raise ConfigError(f"dsn adapt: every and steps must be >= 1 and window >= 2, got {self}")
        if not self.lr > 0 or self.smooth_weight < 0 or self.sparse_weight < 0:
            raise ConfigError(f"dsn adapt: lr must be > 0 and the weights >= 0, got {self}")
        if self.sources not in ("keyframes", "frames", "both"):
            raise ConfigError(f"dsn adapt: sources must be keyframes, frames or both, got {self.sources!r}")


def _warp(src, depth, K, Kinv, T_s_t):
    """``src`` (1,C,H,W) sampled where the pixels of the target (depth (1,1,H,W), intrinsics ``K``)
    land in it under the relative pose ``T_s_t`` (4, 4): ``(warped, valid (1,1,H,W))``."""
    import torch
    import torch.nn.functional as F

    _, _, h, w = depth.shape
    ys, xs = torch.meshgrid(torch.arange(h, dtype=depth.dtype), torch.arange(w, dtype=depth.dtype), indexing="ij")
    pix = torch.stack([xs, ys, torch.ones_like(xs)], 0).reshape(3, -1)
    X = (Kinv @ pix) * depth.reshape(1, -1)
    Xs = T_s_t[:3, :3] @ X + T_s_t[:3, 3:4]
    z = Xs[2]
    uv = (K @ Xs)[:2] / z.clamp_min(1e-3)
    u, v = uv[0].reshape(h, w), uv[1].reshape(h, w)
    grid = torch.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], -1)[None]
    out = F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=True)
    valid = ((z.reshape(h, w) > 0.1) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1))[None, None]
    return out, valid


def photometric_adaptation_loss(depth, target, sources, K, T_sources_target, smooth_weight: float = 1e-3):
    """Min-reprojection photometric loss with auto-masking for known poses (module docstring).

    depth (1,1,H,W) metres; target and each source (1,C,H,W) in [0, 1]; ``K`` (3, 3) at that
    resolution; ``T_sources_target`` the (4, 4) pose of the target camera in each source's frame.
    Returns ``(loss, fraction of pixels that counted)``.
    """
    import torch

    from ..train.photometric import reconstruction_error, smoothness

    K = torch.as_tensor(K, dtype=depth.dtype)
    Kinv = torch.linalg.inv(K)
    warped_err, ident_err = [], []
    for src, T in zip(sources, T_sources_target):
        w, valid = _warp(src, depth, K, Kinv, torch.as_tensor(T, dtype=depth.dtype))
        e = reconstruction_error(target, w)
        warped_err.append(torch.where(valid, e, torch.full_like(e, 1e3)))
        ident_err.append(reconstruction_error(target, src))
    we = torch.cat(warped_err, 1).min(1, keepdim=True).values
    ie = torch.cat(ident_err, 1).min(1, keepdim=True).values
    mask = (we < ie) & (we < 1e3)
    m = mask.to(depth.dtype)
    photo = (we * m).sum() / m.sum().clamp_min(1.0)
    return photo + smooth_weight * smoothness(depth, target).mean(), float(m.mean())


class AdaptiveDSN:
    """A :class:`~dsnvo.depth.providers.network.DSNProvider` adapted to the drive online (module docstring).

    ``predict`` is the provider's; the run calls :meth:`after_frame` after every frame (with its
    result and the front end), :meth:`close` at the end and :meth:`save` for the adapted checkpoint.
    """

    def __init__(self, inner, options: AdaptOptions | None = None, seed: int = 0):
        import torch

        self.inner = inner
        self.o = options or AdaptOptions()
        self.o.validate()
        if inner.meta.get("sparse_input"):
            raise ConfigError(f"depth provider {inner.name}: adapt= does not apply to a sparse-input checkpoint")
        if inner.engine.name != "torch":
            raise ConfigError(f"depth provider {inner.name}: adapt= runs the network in torch (engine=torch), "
                              f"not {inner.engine.name}")
        self.name = inner.name + ",adapt=1"
        self.metric, self.has_sigma, self.grey_input = inner.metric, inner.has_sigma, inner.grey_input
        self.notes = list(inner.notes) + [
            f"adapted online: {self.o.steps} Adam steps (lr {self.o.lr:g}) every {self.o.every} keyframes on the "
            f"last {self.o.window} keyframes' photometric reprojection"
            + (f" and sparse map depth (weight {self.o.sparse_weight:g})" if self.o.sparse_weight else "")]
        self._torch = torch
        self.net = copy.deepcopy(inner.model).eval()  # the training copy; BN statistics frozen
        self.ref = copy.deepcopy(inner.model).eval()  # the checkpoint's network: the level the depth keeps
        self.gain = 1.0  #: factor on the adapted network's depth that keeps the checkpoint's median depth
        for p in self.net.parameters():
            p.requires_grad_(True)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=self.o.lr)
        self._gen = torch.Generator().manual_seed(seed)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dsnvo-adapt")
        self._job = None
        self._prev = None
        self._records: deque = deque(maxlen=self.o.window)
        self._map = None
        self._n_kf = 0
        self.frames: list[int] = []  #: keyframe indices the network was adapted on
        self.log: list[dict] = []

    # -- the provider ------------------------------------------------------------------------------
    def predict(self, frame, camera):
        """The inner provider's depth, by the network's current (adapted) weights, times :attr:`gain`."""
        from dsnvo.core.types import DepthMap

        dm = self.inner.predict(frame, camera)
        if self.gain == 1.0:
            return dm
        return DepthMap(dm.depth * np.float32(self.gain), None if dm.sigma is None else dm.sigma * np.float32(self.gain))

    def focal_factor(self, camera) -> float:
        """The inner provider's focal-length factor for ``camera``."""
        return self.inner.focal_factor(camera)

    # -- the run's hooks ---------------------------------------------------------------------------
    def after_frame(self, frame, camera, res, vo) -> None:
        """The front end ``vo`` has processed ``frame`` (result ``res``): at a keyframe, record it and
        every ``every`` keyframes swap in the finished job's weights and start the next job."""
        prev, self._prev = self._prev, (frame, bool(res.status.tracked), float(getattr(vo, "depth_scale", 1.0)))
        if res.is_keyframe:
            self._keyframe(frame, camera, vo, prev)

    def _keyframe(self, frame, camera, vo, prev) -> None:
        from .base import to_tensor, network_rgb

        m = getattr(vo, "map", None)
        if m is None or frame.index not in getattr(m, "keyframes", {}):
            return
        if m is not self._map:  # a new map after a loss: its poses are in another frame
            self._records.clear()
            self._map = m
        h, w = self.inner.input_size
        cam = camera.resized(w, h)
        rec = {"index": int(frame.index), "x": to_tensor(network_rgb(frame, self.grey_input), (h, w)),
               "K": np.array(cam.K, np.float64), "f": self.inner.focal_factor(camera),
               "uv_scale": (w / camera.width, h / camera.height), "prev_x": None, "T_prev_k": None}
        s = float(getattr(vo, "depth_scale", 1.0)) or 1.0
        if (self.o.sources != "keyframes" and prev is not None and prev[0].index == frame.index - 1 and prev[1]
                and prev[2] == s):
            # the frame before the keyframe: a short baseline; its pose relative to the keyframe is the
            # front end's last motion (not defined across a scale correction, hence the scale test)
            T = np.array(vo.velocity, float)
            T[:3, 3] /= s
            rec["prev_x"] = to_tensor(network_rgb(prev[0], self.grey_input), (h, w))
            rec["T_prev_k"] = T
        self._records.append(rec)
        self._n_kf += 1
        if self._n_kf % self.o.every or len(self._records) < (1 if self.o.sources == "frames" else 2):
            return
        self._swap()
        self._job = self._pool.submit(self._train, self._snapshot(vo))

    def _snapshot(self, vo) -> list[dict]:
        """The window's records with their current poses in provider metres and their map points."""
        m = vo.map
        s = float(getattr(vo, "depth_scale", 1.0)) or 1.0
        out = []
        for r in self._records:
            i = r["index"]
            kf = m.keyframes.get(i)
            T = (kf.T_w_c if kf is not None else m.retired_ba.get(i, m.retired_kfs.get(i))).copy()
            T[:3, 3] /= s
            uv, z = [], []
            if self.o.sparse_weight > 0 and kf is not None:
                Tcw = np.linalg.inv(kf.T_w_c)
                for pid in kf.point_ids:
                    p = m.points.get(pid)
                    if p is None or len(p.obs) < 2 or i not in p.obs:
                        continue
                    zc = float(Tcw[2, :3] @ p.pos + Tcw[2, 3])
                    if zc > 0:
                        uv.append(p.obs[i][0] * np.array(r["uv_scale"]))
                        z.append(zc / s)
            out.append(dict(r, T_w_c=T, uv=np.array(uv).reshape(-1, 2), z=np.array(z)))
        return out

    def _depth(self, x, f: float):
        """The training copy's depth of input ``x`` in metres, as the provider computes it."""
        from ..net.calibration import apply_range_calibration

        raw = self.net(x)
        cal = self.inner.meta.get("calibration")
        if cal:
            r = raw.detach().numpy()[0, 0]
            fac = apply_range_calibration(r, cal) / np.maximum(r, 1e-6)
            raw = raw * self._torch.from_numpy(fac.astype(np.float32))[None, None]
        return raw * f

    def _train(self, recs: list[dict]) -> dict:
        """One job: ``steps`` steps on targets drawn from ``recs``; the new state dict and a log entry."""
        torch = self._torch
        t0 = time.perf_counter()
        losses, used = [], []
        for _ in range(self.o.steps):
            k = int(torch.randint(len(recs), (1,), generator=self._gen))
            tgt = recs[k]
            srcs, rel = [], []
            if self.o.sources != "frames":
                for n in (recs[j] for j in (k - 1, k + 1) if 0 <= j < len(recs)):
                    srcs.append(n["x"])
                    rel.append(np.linalg.inv(n["T_w_c"]) @ tgt["T_w_c"])
            if self.o.sources != "keyframes" and tgt["prev_x"] is not None:
                srcs.append(tgt["prev_x"])
                rel.append(tgt["T_prev_k"])
            if not srcs:
                continue
            d = self._depth(tgt["x"], tgt["f"])
            loss, frac = photometric_adaptation_loss(d, tgt["x"], srcs, tgt["K"], rel, self.o.smooth_weight)
            if self.o.sparse_weight > 0 and len(tgt["z"]):
                uv = torch.from_numpy(tgt["uv"]).float()
                h, w = d.shape[2:]
                g = torch.stack([2 * uv[:, 0] / (w - 1) - 1, 2 * uv[:, 1] / (h - 1) - 1], -1)[None, None]
                dz = torch.nn.functional.grid_sample(d, g, align_corners=True)[0, 0, 0]
                loss = loss + self.o.sparse_weight * (dz.clamp_min(1e-3).log()
                                                      - torch.from_numpy(tgt["z"]).float().log()).abs().mean()
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            losses.append(float(loss.detach()))
            used.append(frac)
        sd = {k: v.detach().clone() for k, v in self.net.state_dict().items()}
        gain = 1.0
        if self.o.keep_level:
            with torch.no_grad():  # the level: the median depth of the window as the checkpoint predicts it
                new = torch.cat([self.net(r["x"]).flatten() for r in recs])
                old = torch.cat([self.ref(r["x"]).flatten() for r in recs])
            gain = float(old.median() / new.median().clamp_min(1e-6))
        entry = {"keyframes": [r["index"] for r in recs], "steps": len(losses),
                 "loss_first": losses[0] if losses else None, "loss_last": losses[-1] if losses else None,
                 "masked_in": float(np.mean(used)) if used else None, "seconds": time.perf_counter() - t0}
        entry["gain"] = gain
        return {"state": sd, "gain": gain, "log": entry}

    def _swap(self) -> None:
        """The finished (or awaited) job's weights into the inference network."""
        if self._job is None:
            return
        out = self._job.result()
        self._job = None
        self.inner.model.load_state_dict(out["state"])
        self.gain = out["gain"]
        self.log.append(out["log"])
        self.frames.extend(i for i in out["log"]["keyframes"] if i not in self.frames)

    def close(self) -> None:
        """Wait for the job in flight and take its weights (for :meth:`save`); stop the worker."""
        self._swap()
        self._pool.shutdown(wait=True)

    def save(self, path, trained_on: dict | None = None):
        """The adapted network as a dsnvo checkpoint at ``path`` (``trained_on`` gets ``trained_on``,
        the drive's ``{"root", "seq", "frames"}``)."""
        from ..net.checkpoint import save_model

        meta = copy.deepcopy(self.inner.meta)
        if trained_on is not None:
            meta["trained_on"] = list(meta.get("trained_on") or []) + [trained_on]
        meta["adapted"] = {"options": vars(self.o), "keyframes": sorted(self.frames), "gain": self.gain}
        if self.gain != 1.0:  # the level factor goes into the range calibration (a shift in log depth)
            cal = dict(meta.get("calibration") or {"log_pred": [0.0, 1.0], "log_true": [0.0, 1.0]})
            cal["log_true"] = [float(v) + float(np.log(self.gain)) for v in cal["log_true"]]
            meta["calibration"] = cal
        return save_model(path, self.inner.model, meta)

    def summary(self) -> dict:
        """For metrics.json: the options and one entry per job (its keyframes, first and last loss,
        the fraction of pixels the auto-mask kept, seconds)."""
        return {"adapt": {"options": vars(self.o), "jobs": self.log}}
