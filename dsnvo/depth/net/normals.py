"""Surface normals for the DSN (paper section "SIDE with Surface Normals Cues Pipeline").

* :func:`depth_to_points` - point cloud from depth through the pinhole model
  (paper Eq. ``pinhole``: ``x = z (u - o_x) / f_x``, ``y = z (v - o_y) / f_y``).
* :func:`sobel_edges` - Sobel gradients (Eqs. ``eqgrad``-``eqmagang``,
  ``H_x = [[-1,0,1],[-2,0,2],[-1,0,1]]``, ``H_y = -H_x^T``) of the grey input after
  a Gaussian blur with sigma 1.76 (Eq. ``gauss``).
* :class:`NormalsHead` - the light head: concatenation of the shared decoder
  features, the predicted depth, its point cloud and the Sobel magnitude and
  gradients, two 3x3 convs, unit-normalised 3-vector.
* :func:`normals_from_depth` - ground-truth normals by the least-squares plane fit
  of Eq. ``MMQ2``, ``s = (D^T D)^-1 D^T c / ||.||`` with ``c = 1`` over an ``m = k x k``
  neighbourhood (Qi et al. GeoNet), oriented towards the camera.
* :func:`normals_loss` / :func:`loss_25d` - ``Phi = 1 - cos(n, n*)`` and the 2.5D
  loss ``L_2.5D = L(y, y*) + psi * Phi`` (Eq. ``l25d``).
* :func:`normals_metrics` - mean / median / RMSE angle (degrees) and the percentage
  of pixels under 11.25, 22.5 and 30 degrees (Fouhey et al.).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

GAUSS_SIGMA = 1.76


def default_intrinsics(batch: int, height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(B, 4) ``fx, fy, cx, cy`` with ``fx = fy = 0.58 * width`` (KITTI-like), centred."""
    f = 0.58 * width
    k = torch.tensor([f, f, (width - 1) / 2.0, (height - 1) / 2.0], device=device, dtype=dtype)
    return k.expand(batch, 4)


def depth_to_points(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Depth (B, 1, H, W) metres, intrinsics (B, 4) px -> points (B, 3, H, W) metres (Eq. pinhole)."""
    b, _, h, w = depth.shape
    v, u = torch.meshgrid(
        torch.arange(h, device=depth.device, dtype=depth.dtype), torch.arange(w, device=depth.device, dtype=depth.dtype), indexing="ij"
    )
    fx, fy, cx, cy = (intrinsics[:, i].view(b, 1, 1, 1).to(depth.dtype) for i in range(4))
    z = depth
    x = z * (u - cx) / fx
    y = z * (v - cy) / fy
    return torch.cat([x, y, z], 1)


def gaussian_kernel(sigma: float = GAUSS_SIGMA) -> torch.Tensor:
    """Normalised (2r+1)^2 Gaussian kernel, r = ceil(3 sigma) (Eq. gauss)."""
    r = int(math.ceil(3 * sigma))
    x = torch.arange(-r, r + 1, dtype=torch.float32)
    g = torch.exp(-(x[:, None] ** 2 + x[None, :] ** 2) / (2 * sigma**2)) / (2 * math.pi * sigma**2)
    return g / g.sum()


SOBEL_X = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]])


def sobel_edges(image: torch.Tensor, sigma: float = GAUSS_SIGMA) -> torch.Tensor:
    """RGB or grey (B, C, H, W) in [0, 1] -> (B, 3, H, W): ``I_x``, ``I_y``, magnitude ``H``.

    The grey image is blurred with a Gaussian of ``sigma`` px first (Eq. gauss),
    then convolved with ``H_x`` and ``H_y = -H_x^T`` (Eq. eqmagang).
    """
    grey = image.mean(1, keepdim=True) if image.shape[1] != 1 else image
    g = gaussian_kernel(sigma).to(grey)[None, None]
    r = g.shape[-1] // 2
    blurred = F.conv2d(F.pad(grey, (r, r, r, r), mode="replicate"), g)
    hx = SOBEL_X.to(grey)
    k = torch.stack([hx, -hx.T])[:, None]
    grads = F.conv2d(F.pad(blurred, (1, 1, 1, 1), mode="replicate"), k)
    mag = torch.sqrt(grads.pow(2).sum(1, keepdim=True) + 1e-12)
    return torch.cat([grads, mag], 1)


class NormalsHead(nn.Module):
    """Light surface-normals head on the shared decoder features (paper Fig. fig28)."""

    def __init__(self, feat_channels: int, hidden: int = 32):
        super().__init__()
        cin = feat_channels + 1 + 3 + 3
        self.body = nn.Sequential(
            nn.Conv2d(cin, hidden, 3, padding=1), nn.ELU(inplace=True), nn.Conv2d(hidden, 3, 3, padding=1)
        )

    def forward(self, feats: torch.Tensor, depth: torch.Tensor, image: torch.Tensor, intrinsics: torch.Tensor | None = None) -> torch.Tensor:
        """Unit surface normals from decoder features, depth, image edges and the back-projected points.

        Parameters
        ----------
        feats : torch.Tensor
            (B, C, H, W) decoder features (``feat_channels`` of the constructor).
        depth : torch.Tensor
            (B, 1, H, W) predicted depth, metres.
        image : torch.Tensor
            (B, 3, H, W) RGB in [0, 1] (Sobel edges are taken of it).
        intrinsics : torch.Tensor, optional
            (B, 4) ``fx, fy, cx, cy`` in px (default: :func:`default_intrinsics`).

        Returns
        -------
        torch.Tensor
            (B, 3, H, W) unit normals in camera coordinates.
        """
        b, _, h, w = depth.shape
        if intrinsics is None:
            intrinsics = default_intrinsics(b, h, w, depth.device, depth.dtype)
        pts = depth_to_points(depth, intrinsics)
        # scale-normalised point cloud so the head sees O(1) inputs
        pts = pts / depth.detach().mean(dim=(1, 2, 3), keepdim=True).clamp_min(1e-3)
        x = torch.cat([feats, depth / depth.detach().amax(dim=(1, 2, 3), keepdim=True).clamp_min(1e-3), pts, sobel_edges(image)], 1)
        n = self.body(x)
        return F.normalize(n, dim=1, eps=1e-6)


def normals_from_depth(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, k: int = 5) -> np.ndarray:
    """Ground-truth normals (H, W, 3) from depth (H, W) metres by Eq. MMQ2.

    For every pixel the ``k x k`` neighbourhood's points ``D`` (m x 3, valid
    pixels only) give ``s = (D^T D)^-1 D^T 1``, normalised; ``s`` is flipped to
    face the camera (``s . p < 0``). Pixels with fewer than 3 valid neighbours or
    a singular system get NaN.  Vectorised with box sums of ``D^T D`` entries.
    """
    import cv2

    d = np.asarray(depth, dtype=np.float64)
    h, w = d.shape
    valid = np.isfinite(d) & (d > 0)
    z = np.where(valid, d, 0.0)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = z * (u - cx) / fx
    y = z * (v - cy) / fy
    P = [x, y, z]

    def box(a):
        return cv2.boxFilter(a, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)

    A = np.empty((h, w, 3, 3))
    bvec = np.empty((h, w, 3))
    for i in range(3):
        bvec[..., i] = box(P[i])
        for j in range(i, 3):
            A[..., i, j] = A[..., j, i] = box(P[i] * P[j])
    cnt = box(valid.astype(np.float64))
    det = np.linalg.det(A)
    scale = np.abs(A).reshape(h, w, -1).max(-1) ** 3 + 1e-300
    ok = valid & (cnt >= 3) & (np.abs(det) / scale > 1e-12)
    s = np.full((h, w, 3), np.nan)
    if ok.any():
        s_ok = np.linalg.solve(A[ok], bvec[ok][..., None])[..., 0]
        s_ok /= np.linalg.norm(s_ok, axis=1, keepdims=True)
        p_ok = np.stack([x[ok], y[ok], z[ok]], 1)
        flip = (s_ok * p_ok).sum(1) > 0
        s_ok[flip] *= -1
        s[ok] = s_ok
    return s.astype(np.float32)


def normals_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``Phi(n, n*) = 1 - <n, n*> / (|n| |n*|)`` averaged over valid pixels (Eq. l25d)."""
    cos = F.cosine_similarity(pred, target, dim=1, eps=1e-8)
    m = mask.reshape(cos.shape).bool()
    return (1.0 - cos[m]).mean()


def loss_25d(depth_loss: torch.Tensor, pred_n: torch.Tensor, target_n: torch.Tensor, mask_n: torch.Tensor, psi: float = 1.0) -> torch.Tensor:
    """2.5D loss ``L_2.5D = L(y, y*) + psi * Phi(n, n*)`` (Eq. l25d)."""
    return depth_loss + psi * normals_loss(pred_n, target_n, mask_n)


def normals_metrics(pred: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> dict:
    """Angular errors (degrees) between (N, 3) or (H, W, 3) normal fields (Fouhey et al.)."""
    p = np.asarray(pred, float).reshape(-1, 3)
    t = np.asarray(target, float).reshape(-1, 3)
    m = np.all(np.isfinite(p), 1) & np.all(np.isfinite(t), 1)
    if mask is not None:
        m &= np.asarray(mask, bool).reshape(-1)
    p, t = p[m], t[m]
    cos = (p * t).sum(1) / (np.linalg.norm(p, axis=1) * np.linalg.norm(t, axis=1) + 1e-12)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    if len(ang) == 0:
        return {k: float("nan") for k in ("mean", "median", "rmse", "a11.25", "a22.5", "a30")}
    return {
        "mean": float(ang.mean()),
        "median": float(np.median(ang)),
        "rmse": float(np.sqrt((ang**2).mean())),
        "a11.25": float((ang < 11.25).mean() * 100),
        "a22.5": float((ang < 22.5).mean() * 100),
        "a30": float((ang < 30).mean() * 100),
    }
