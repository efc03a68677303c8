"""Per-pixel procedural shading of ray hits (numba) and the noise tiles it samples.

The material table (ids ``M_*`` and per-material texture frequency and
contrast), the 1/f ("pink", natural-image spectrum) periodic noise tile and its
blurred copy, the ray set-up kernel :func:`fill_rays` and the shading kernel
:func:`shade_kernel`: pink noise sampled bilinearly (the blurred copy for
distant, aliasing-prone hits) plus brick, window, paving-slab and
lane-marking patterns, lit by a Lambert sun + ambient term. Rays that hit
nothing are sky and get depth 0.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# material ids ------------------------------------------------------------------
M_ROAD, M_SIDEWALK, M_KERB, M_GROUND, M_FACADE, M_ROOF, M_POLE, M_CAR, M_CARGLASS, M_TRUNK, M_CROWN = range(11)
#: texture-noise frequency (texels of the 512-texel tile per metre) per material
_MAT_TEX_SCALE = np.array([60.0, 40.0, 50.0, 12.0, 25.0, 10.0, 40.0, 20.0, 10.0, 30.0, 18.0], np.float32)
#: contrast of the fine noise (grey levels per unit noise) per material
_MAT_FINE_AMP = np.array([16.0, 10.0, 8.0, 22.0, 9.0, 8.0, 6.0, 4.0, 4.0, 18.0, 34.0], np.float32)
#: contrast of the coarse (0.07x frequency) noise per material
_MAT_COARSE_AMP = np.array([10.0, 10.0, 6.0, 22.0, 12.0, 8.0, 6.0, 6.0, 4.0, 10.0, 22.0], np.float32)


def pink_tile(rng: np.random.Generator, n: int = 512, beta: float = 1.0) -> np.ndarray:
    """Periodic ``n x n`` noise with amplitude spectrum ``1/f**beta`` (natural-image statistics), std 1."""
    fx = np.fft.fftfreq(n)[None, :]
    fy = np.fft.fftfreq(n)[:, None]
    f = np.sqrt(fx**2 + fy**2)
    f[0, 0] = 1.0
    amp = 1.0 / f**beta
    amp[0, 0] = 0.0
    amp[f > 0.35] *= 0.3  # keep texel-level aliasing down
    spec = amp * np.exp(2j * np.pi * rng.random((n, n)))
    tile = np.real(np.fft.ifft2(spec))
    tile = (tile - tile.mean()) / tile.std()
    return tile.astype(np.float32)


def periodic_blur(tile: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (``sigma`` texels) with wrap-around, renormalised to std 1."""
    n = tile.shape[0]
    f = np.fft.fftfreq(n)
    g = np.exp(-2 * (np.pi * sigma) ** 2 * (f[None, :] ** 2 + f[:, None] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(tile) * g))
    return (out / max(float(out.std()), 1e-6)).astype(np.float32)


# ------------------------------------------------------------------------------- shading kernel
_BASE_ALBEDO = np.array([85, 150, 170, 105, 0, 95, 120, 0, 40, 70, 80], np.float32)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _samp2(tile2, u, v):
    """Bilinear periodic lookup of both channels (fine, blurred) at texel coords (u = column, v = row)."""
    n = tile2.shape[0]
    u = u - math.floor(u / n) * n
    v = v - math.floor(v / n) * n
    i0 = int(math.floor(u))
    j0 = int(math.floor(v))
    fu = u - i0
    fv = v - j0
    i0 %= n
    j0 %= n
    i1 = (i0 + 1) % n
    j1 = (j0 + 1) % n
    w00 = (1 - fu) * (1 - fv)
    w10 = fu * (1 - fv)
    w01 = (1 - fu) * fv
    w11 = fu * fv
    a = w00 * tile2[j0, i0, 0] + w10 * tile2[j0, i1, 0] + w01 * tile2[j1, i0, 0] + w11 * tile2[j1, i1, 0]
    b = w00 * tile2[j0, i0, 1] + w10 * tile2[j0, i1, 1] + w01 * tile2[j1, i0, 1] + w11 * tile2[j1, i1, 1]
    return a, b


@numba.njit(cache=True)
def fill_rays(b, R, t, rays):  # pragma: no cover - compiled
    """rays[i] = (t, R @ b[i]): origins and world directions of the pixel rays (z-component 1 in camera)."""
    for i in range(b.shape[0]):
        x, y, z = b[i, 0], b[i, 1], b[i, 2]
        rays[i, 0] = t[0]
        rays[i, 1] = t[1]
        rays[i, 2] = t[2]
        rays[i, 3] = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z
        rays[i, 4] = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z
        rays[i, 5] = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z


@numba.njit(cache=True, error_model="numpy")
def shade_kernel(t, prim, bary, nrm, dirs, tris, vuv, tmat, tobj, alb_o, wdx_o, fh_o, ww_o, brick_o, off_o,
                  tile2, sun, fx, hwid, out, depth):  # pragma: no cover - compiled
    """Per-pixel procedural shading (see module docstring); writes ``out`` (grey) and ``depth`` (0 = sky)."""
    n = t.shape[0]
    for i in range(n):
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        dn = math.sqrt(dx * dx + dy * dy + dz * dz)
        th = t[i]
        if not math.isfinite(th):
            depth[i] = 0.0
            up = -dy / dn
            e = min(max(up, 0.02), 1.0)
            den = dy - 1e-3
            cl = _samp2(tile2, dx / den * 40.0, dz / den * 40.0)[1]
            cl = min(max(cl, -1.5), 2.5)
            out[i] = 215.0 - 55.0 * e + 10.0 * cl * min(e * 4.0, 1.0)
            continue
        depth[i] = th
        p = prim[i]
        w1 = bary[i, 0]
        w2 = bary[i, 1]
        w0 = 1.0 - w1 - w2
        a0, a1, a2 = tris[p, 0], tris[p, 1], tris[p, 2]
        tu = w0 * vuv[a0, 0] + w1 * vuv[a1, 0] + w2 * vuv[a2, 0]
        tv = w0 * vuv[a0, 1] + w1 * vuv[a1, 1] + w2 * vuv[a2, 1]
        mat = tmat[p]
        obj = tobj[p]
        nx, ny, nz = nrm[i, 0], nrm[i, 1], nrm[i, 2]
        if nx * dx + ny * dy + nz * dz > 0:
            nx, ny, nz = -nx, -ny, -nz
        lam = max(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
        light = 0.55 + 0.5 * lam + 0.08 * min(max(-ny, 0.0), 1.0)
        scale = _MAT_TEX_SCALE[mat]
        footprint = th * dn / fx  # metres per pixel, frontal
        mip = min(max(footprint * scale / 3.0, 0.0), 1.0)
        off = (obj % 97) * 37.0
        su = tu * scale + off
        sv = tv * scale
        fine, blur = _samp2(tile2, su, sv)
        coarse = _samp2(tile2, tu * scale * 0.07 + 101.0, tv * scale * 0.07 + off)[1]
        noise = fine * (1 - mip) + blur * mip * 0.6
        if mat == M_FACADE or mat == M_CAR:
            alb = alb_o[obj]
        else:
            alb = _BASE_ALBEDO[mat]
        alb += _MAT_FINE_AMP[mat] * noise + _MAT_COARSE_AMP[mat] * coarse
        aa = 1.0 - min(max(footprint / 0.06, 0.0), 1.0)  # fade of fine patterns where they alias
        if mat == M_ROAD:
            ad = abs(tv)
            mark = (ad < 0.08 and (tu - math.floor(tu / 9.0) * 9.0) < 3.0) or abs(ad - (hwid - 0.25)) < 0.1
            if abs(ad - 3.5) < 0.07 and ((tu + 1.5) - math.floor((tu + 1.5) / 6.0) * 6.0) < 1.0:
                mark = True
            if mark:
                alb = 215.0 * (0.8 + 0.2 * fine)
        elif mat == M_SIDEWALK:
            fu = tu - math.floor(tu / 0.5) * 0.5
            fv = tv - math.floor(tv / 0.5) * 0.5
            if min(fu, 0.5 - fu) < 0.012 or min(fv, 0.5 - fv) < 0.012:
                alb -= 45.0 * aa
        elif mat == M_FACADE:
            wdx = wdx_o[obj]
            fh = fh_o[obj]
            ww = ww_o[obj]
            x = tu + off_o[obj]
            fu = x - math.floor(x / wdx) * wdx
            fv = tv - math.floor(tv / fh) * fh
            wh = 0.45 * fh
            win = fu < ww and fv > 0.9 and fv < 0.9 + wh and tv > 1.0
            frame = (not win) and fu < ww + 0.09 and fv > 0.81 and fv < 0.99 + wh and tv > 1.0
            if win:
                alb = 38.0 + 22.0 * coarse + 30.0 * (fv - 0.9) / wh + 8.0 * noise
            elif frame:
                alb = 225.0 + 5.0 * noise
            elif brick_o[obj]:
                row = math.floor(tv / 0.075)
                xb = tu + 0.12 * (row % 2)
                bu = xb - math.floor(xb / 0.24) * 0.24
                bv = tv - row * 0.075
                if bu < 0.012 or bv < 0.012:
                    alb += 35.0 * aa
        elif mat == M_CARGLASS:
            alb = 30.0 + 25.0 * min(max(tv / 0.5, 0.0), 1.0) + 6.0 * noise
        ao = 1.0
        if abs(ny) < 0.5 and mat != M_CROWN:
            ao = 0.75 + 0.25 * min(max(tv / 1.2, 0.0), 1.0)
        out[i] = min(max(alb, 0.0), 255.0) * light * ao
