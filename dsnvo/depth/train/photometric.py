"""Stereo photometric self-supervision (monodepth-style left-right reconstruction).

SGBM keeps about a third of a KITTI image's pixels (``meta["sgbm_kept"]``);
sky, road far ahead and textureless walls get no target. With the other image
of the rectified pair, every pixel still supervises the depth: a pixel ``p``
of the training image at depth ``d`` shows the same scene point as pixel
``p + v * (f B) / d`` of the pair, ``f B`` the focal length (px) times the
baseline (m) and ``v`` a unit vector (``(-1, 0)`` for a left image and its
right pair, ``(+1, 0)`` the other way, mirrored by a horizontal flip and turned
by the augmentation's rotation; see :func:`dsnvo.depth.train.samples.augment`).
Sampling the pair there reconstructs the image; the loss is the
reconstruction error of Godard et al. (CVPR 2017, "Unsupervised monocular depth
estimation with left-right consistency"): ``alpha (1 - SSIM) / 2 + (1 - alpha) |I - I'|``
with ``alpha = 0.85`` and a 3x3 SSIM, plus their edge-aware smoothness of the
mean-normalised inverse depth. Pixels whose match falls outside the pair count
nowhere. Written here because no kept library offers it for plain torch
(kornia has SSIM but not the warp by depth, and is not a dependency).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

#: SSIM weight of the reconstruction error (monodepth)
ALPHA = 0.85


def ssim_distance(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel ``(1 - SSIM) / 2`` in [0, 1] over 3x3 windows (reflection padded), (B,C,H,W)."""
    c1, c2 = 0.01**2, 0.03**2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mx, my = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sx = F.avg_pool2d(x * x, 3, 1) - mx**2
    sy = F.avg_pool2d(y * y, 3, 1) - my**2
    sxy = F.avg_pool2d(x * y, 3, 1) - mx * my
    n = (2 * mx * my + c1) * (2 * sxy + c2)
    d = (mx**2 + my**2 + c1) * (sx + sy + c2)
    return torch.clamp((1 - n / d) / 2, 0, 1)


def warp_pair(pair: torch.Tensor, depth: torch.Tensor, shift: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pair image sampled where each pixel's scene point lies in it, and the in-image mask.

    pair : (B,C,H,W) image; depth : (B,1,H,W) m; shift : (B,2) ``v * f B`` (px m) per sample.
    """
    b, _, h, w = depth.shape
    ys, xs = torch.meshgrid(torch.arange(h, dtype=depth.dtype, device=depth.device),
                            torch.arange(w, dtype=depth.dtype, device=depth.device), indexing="ij")
    inv = 1.0 / depth.clamp_min(1e-3)[:, 0]
    u = xs[None] + shift[:, 0, None, None] * inv
    v = ys[None] + shift[:, 1, None, None] * inv
    grid = torch.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], dim=-1)
    out = F.grid_sample(pair, grid, mode="bilinear", padding_mode="border", align_corners=True)
    inside = ((u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1))[:, None]
    return out, inside


def reconstruction_error(image: torch.Tensor, recon: torch.Tensor) -> torch.Tensor:
    """Per-pixel ``alpha (1 - SSIM) / 2 + (1 - alpha) L1``, averaged over channels: (B,1,H,W)."""
    l1 = (image - recon).abs().mean(1, keepdim=True)
    return ALPHA * ssim_distance(image, recon).mean(1, keepdim=True) + (1 - ALPHA) * l1


def smoothness(depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised inverse depth (per sample mean), (B,)."""
    inv = 1.0 / depth.clamp_min(1e-3)
    inv = inv / inv.mean((2, 3), keepdim=True).clamp_min(1e-6)
    gx = (inv[..., :, 1:] - inv[..., :, :-1]).abs()
    gy = (inv[..., 1:, :] - inv[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (gx * torch.exp(-ix)).mean((1, 2, 3)) + (gy * torch.exp(-iy)).mean((1, 2, 3))


def stereo_photometric_loss(depth: torch.Tensor, image: torch.Tensor, pair: torch.Tensor, shift: torch.Tensor,
                            has_pair: torch.Tensor, smooth_weight: float = 1e-3) -> torch.Tensor:
    """Mean reconstruction error over the in-image pixels of the samples that have a pair
    (``has_pair`` (B,) bool), plus ``smooth_weight`` x the edge-aware smoothness; 0 without any."""
    if not bool(has_pair.any()):
        return depth.sum() * 0.0
    d, im, pr, sh = depth[has_pair], image[has_pair], pair[has_pair], shift[has_pair]
    recon, inside = warp_pair(pr, d, sh)
    err = reconstruction_error(im, recon)
    m = inside.to(err.dtype)
    photo = (err * m).sum() / m.sum().clamp_min(1.0)
    return photo + smooth_weight * smoothness(d, im).mean()
