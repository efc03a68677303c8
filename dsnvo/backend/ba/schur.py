"""A Schur-complement Levenberg-Marquardt for BA windows (``BAOptions.solver = "schur"``).

Why dsnvo has its own solver next to GTSAM: a local window is a few free
keyframes and up to a thousand points. GTSAM eliminates every point as its own
clique through its generic multifrontal machinery, which costs ~15 ms per
linear solve and ~6 ms per linearisation at 1,000 points
(``benchmarks/ba_speed.py``), so a window takes 120-260 ms. The
classical BA structure (Triggs et al., "Bundle Adjustment - A Modern
Synthesis", 2000, section 6.1) needs far less: every point's 3x3 block is
inverted on its own and the poses solve a dense ``6F x 6F`` reduced camera
system (``F`` free keyframes). Ceres' ``DENSE_SCHUR`` does exactly this, but its
Python bindings take reprojection costs only from pycolmap and would call back
into Python for every depth prior. So the few lines of algebra live here, as
numba loops over observations and points (no per-factor Python, and no BLAS:
a fixed summation order, so the result does not depend on the thread count;
the asynchronous BA worker runs with one thread, the pipeline with two).

The cost is the one :mod:`dsnvo.backend.ba` builds in GTSAM, term by term:

* reprojection ``(pi(T_w_c^-1 p) - u) / (sigma_px 2^L)`` with Huber
  ``huber_sigmas`` on the whitened 2-vector's norm; a point behind the camera
  contributes GTSAM's constant ``2 fx / sigma`` with zero Jacobian;
* depth priors: the range form ``(||p - t|| - d b) / (s b)`` or the exact
  z-form ``(z - d) / s`` (``depth_prior_factor``) for a free keyframe, the
  exact z-form (linear in ``p``) for a fixed one; Huber ``depth_prior_huber``;
* the scale gauge along the baseline of :func:`.graph.scale_gauge_target`.

Poses are updated on the right, ``T <- T Exp(xi)`` on SE(3) with GTSAM's
``Pose3`` tangent order ``xi = (omega, v)``; points additively. Each
iteration linearises once and damps as GTSAM's ``LevenbergMarquardtOptimizer``
does by default (``lambda I`` added to every variable's block, lambda from
1e-5, x10 after a step that does not lower the robust cost, /10 after one that
does, up to 1e5); it stops when the relative decrease is below
``relative_error_tol`` or after ``iterations`` accepted steps. With the same
cost, retraction and damping it takes GTSAM's steps: on every recorded window of
three real runs the poses agree with GTSAM's to 1.5e-9 m (07 ``dsn``), 1.9e-14 m
(07 ``none``) and 3.1e-12 m (06 ``stereo``) with the same iteration counts and
inliers, in a fifth of the time (``benchmarks/ba_speed.py --clips``). A window whose
relative decrease lands on ``relative_error_tol`` can still stop one iteration
apart (one of 47 windows of ``sim00`` with ``gt`` depth). The reduced system
is dense, so problems with many free keyframes (``full_ba`` of a long run) go
to GTSAM instead (:data:`MAX_DENSE`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dsnvo.core.bundle import BAProblem
from dsnvo.core.numba_linalg import cholesky_solve

from .graph import Selection, prior_ray_norms, scale_gauge_target
from .options import BAOptions

#: The dense blocks of a problem (free keyframes x free points x 18 numbers) above
#: which :func:`dsnvo.backend.optimize` hands a ``"schur"`` problem to GTSAM.
MAX_DENSE = 20_000_000

_LAMBDA0, _LAMBDA_MAX = 1e-5, 1e5


@njit(cache=True)
def _accumulate(ci, pi, r, Jc, Jp, U, W, V, gc, gp):  # pragma: no cover - compiled
    """Add the blocks' ``J^T J`` and ``J^T r`` into ``U (F,6,6)``, ``W (F,6,Pv,3)``, ``V (Pv,3,3)``, ``gc``, ``gp``."""
    n, d = r.shape
    for i in range(n):
        k, j = ci[i], pi[i]
        for e in range(d):
            re = r[i, e]
            if k >= 0:
                for a in range(6):
                    ja = Jc[i, e, a]
                    gc[k, a] += ja * re
                    for b in range(6):
                        U[k, a, b] += ja * Jc[i, e, b]
                    if j >= 0:
                        for b in range(3):
                            W[k, a, j, b] += ja * Jp[i, e, b]
            if j >= 0:
                for a in range(3):
                    ja = Jp[i, e, a]
                    gp[j, a] += ja * re
                    for b in range(3):
                        V[j, a, b] += ja * Jp[i, e, b]


@njit(cache=True)
def _reprojection(R, t, pts, obs_kf, obs_pt, obs_uv, sigma, f, c, jacobians):  # pragma: no cover - compiled
    """Whitened residuals (n, 2) and, with ``jacobians``, d r / d (omega, v) (n, 2, 6) and d r / d p (n, 2, 3).

    A point behind the camera (z <= 1e-9) gets GTSAM's cheirality residual ``2 fx / sigma`` and zero Jacobians.
    """
    n = obs_kf.shape[0]
    r = np.empty((n, 2))
    Jc = np.zeros((n if jacobians else 0, 2, 6))
    Jp = np.zeros((n if jacobians else 0, 2, 3))
    for i in range(n):
        k, j = obs_kf[i], obs_pt[i]
        d0, d1, d2 = pts[j, 0] - t[k, 0], pts[j, 1] - t[k, 1], pts[j, 2] - t[k, 2]
        x = R[k, 0, 0] * d0 + R[k, 1, 0] * d1 + R[k, 2, 0] * d2
        y = R[k, 0, 1] * d0 + R[k, 1, 1] * d1 + R[k, 2, 1] * d2
        z = R[k, 0, 2] * d0 + R[k, 1, 2] * d1 + R[k, 2, 2] * d2
        s = sigma[i]
        if z <= 1e-9:
            r[i, 0] = r[i, 1] = 2.0 * f[0] / s
            continue
        iz = 1.0 / z
        r[i, 0] = (f[0] * x * iz + c[0] - obs_uv[i, 0]) / s
        r[i, 1] = (f[1] * y * iz + c[1] - obs_uv[i, 1]) / s
        if not jacobians:
            continue
        # d uv / d p_c, whitened
        a0, a2 = f[0] * iz / s, -f[0] * x * iz * iz / s
        b1, b2 = f[1] * iz / s, -f[1] * y * iz * iz / s
        # d p_c / d omega = [p_c]x, d p_c / d v = -I
        Jc[i, 0, 0], Jc[i, 0, 1], Jc[i, 0, 2] = -a2 * y, a2 * x - a0 * z, a0 * y
        Jc[i, 1, 0], Jc[i, 1, 1], Jc[i, 1, 2] = b1 * z - b2 * y, b2 * x, -b1 * x
        Jc[i, 0, 3], Jc[i, 0, 4], Jc[i, 0, 5] = -a0, 0.0, -a2
        Jc[i, 1, 3], Jc[i, 1, 4], Jc[i, 1, 5] = 0.0, -b1, -b2
        # d p_c / d p_w = R^T
        for e in range(3):
            Jp[i, 0, e] = a0 * R[k, e, 0] + a2 * R[k, e, 2]
            Jp[i, 1, e] = b1 * R[k, e, 1] + b2 * R[k, e, 2]
    return r, Jc, Jp


@njit(cache=True)
def _reduced_system(U, W, Vinv, mask, gc, gp, lam):  # pragma: no cover - compiled
    """The damped reduced camera system ``S dc = rhs`` (dense, ``6F x 6F``), block by block.

    ``S = U + lam I - sum_j W_j V_j^-1 W_j^T``, ``rhs = -gc + sum_j W_j V_j^-1 gp_j`` over the
    keyframes that see point j (``mask``). Plain loops in a fixed order (no BLAS), so the result is
    the same bit for bit whatever the thread count.
    """
    F, _, Pv, _ = W.shape
    S = np.zeros((6 * F, 6 * F))
    rhs = np.zeros(6 * F)
    for k in range(F):
        for a in range(6):
            rhs[6 * k + a] = -gc[k, a]
            for b in range(6):
                S[6 * k + a, 6 * k + b] = U[k, a, b]
            S[6 * k + a, 6 * k + a] += lam
    ks = np.empty(F, np.int64)
    Y = np.empty((F, 6, 3))
    for j in range(Pv):
        n = 0
        for k in range(F):
            if mask[k, j]:
                ks[n] = k
                n += 1
        for q in range(n):
            k = ks[q]
            for a in range(6):
                for c in range(3):
                    Y[q, a, c] = W[k, a, j, 0] * Vinv[j, 0, c] + W[k, a, j, 1] * Vinv[j, 1, c] + \
                        W[k, a, j, 2] * Vinv[j, 2, c]
                rhs[6 * k + a] += Y[q, a, 0] * gp[j, 0] + Y[q, a, 1] * gp[j, 1] + Y[q, a, 2] * gp[j, 2]
        for q in range(n):
            k = ks[q]
            for r in range(n):
                m = ks[r]
                for a in range(6):
                    for b in range(6):
                        S[6 * k + a, 6 * m + b] -= Y[q, a, 0] * W[m, b, j, 0] + Y[q, a, 1] * W[m, b, j, 1] + \
                            Y[q, a, 2] * W[m, b, j, 2]
    return S, rhs


@njit(cache=True)
def _back_substitute(W, Vinv, mask, gp, dc):  # pragma: no cover - compiled
    """Point steps ``dp_j = -V_j^-1 (gp_j + sum_k W_kj^T dc_k)``."""
    F, _, Pv, _ = W.shape
    dp = np.empty((Pv, 3))
    for j in range(Pv):
        g0, g1, g2 = gp[j, 0], gp[j, 1], gp[j, 2]
        for k in range(F):
            if mask[k, j]:
                for a in range(6):
                    d = dc[6 * k + a]
                    g0 += W[k, a, j, 0] * d
                    g1 += W[k, a, j, 1] * d
                    g2 += W[k, a, j, 2] * d
        for c in range(3):
            dp[j, c] = -(Vinv[j, c, 0] * g0 + Vinv[j, c, 1] * g1 + Vinv[j, c, 2] * g2)
    return dp


def _rot_apply_t(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R[n]^T v[n]`` for (n, 3, 3) and (n, 3)."""
    return np.matmul(np.transpose(R, (0, 2, 1)), v[:, :, None])[:, :, 0]


def _skew(v: np.ndarray) -> np.ndarray:
    """(n, 3) -> (n, 3, 3) cross-product matrices."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def _exp_se3(xi: np.ndarray):
    """(n, 6) tangents ``(omega, v)`` -> rotations (n, 3, 3) and translations (n, 3) of ``Exp(xi)`` on SE(3).

    Rodrigues for the rotation, the SO(3) left Jacobian for the translation: the batched form of
    :meth:`dsnvo.core.lie.SE3.exp` (which takes ``(v, omega)``), one keyframe per row."""
    w, v = xi[:, :3], xi[:, 3:]
    th = np.linalg.norm(w, axis=-1)[:, None, None]
    K = _skew(w)
    KK = K @ K
    small = th < 1e-10
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1.0 - np.cos(ths)) / ths**2)
    c = np.where(small, 1.0 / 6.0, (ths - np.sin(ths)) / ths**3)
    V = np.eye(3) + b * K + c * KK
    return np.eye(3) + a * K + b * KK, np.matmul(V, v[:, :, None])[:, :, 0]


def _huber(x: np.ndarray, k: float | None):
    """Robust cost and IRLS weight of whitened residual norms ``x``."""
    if k is None:
        return 0.5 * x**2, np.ones_like(x)
    inside = x <= k
    cost = np.where(inside, 0.5 * x**2, k * x - 0.5 * k * k)
    return cost, np.where(inside, 1.0, k / np.maximum(x, 1e-300))


class _Terms:
    """The residual blocks of one problem: index arrays into the free variables, built once."""

    def __init__(self, problem: BAProblem, options: BAOptions, sel: Selection, active: np.ndarray):
        K, P = problem.num_keyframes, problem.num_points
        self.kvar = np.flatnonzero(sel.kf_var)
        self.pvar = np.flatnonzero(sel.pt_var & ~sel.pt_fixed)
        self.kf_col = np.full(K, -1)
        self.kf_col[self.kvar] = np.arange(len(self.kvar))
        self.pt_col = np.full(P, -1)
        self.pt_col[self.pvar] = np.arange(len(self.pvar))
        cam = problem.camera
        self.f = np.array([cam.fx, cam.fy])
        self.c = np.array([cam.cx, cam.cy])
        m = np.flatnonzero(active & sel.pt_var[problem.obs_point])
        self.obs_kf, self.obs_pt = problem.obs_kf[m], problem.obs_point[m]
        self.obs_uv = problem.obs_uv[m]
        self.obs_sigma = options.sigma_px * 2.0 ** problem.obs_level[m]
        self.huber = options.huber_sigmas
        # depth priors (as in graph._add_depth_priors)
        self.pr_kf = self.pr_pt = np.zeros(0, np.int64)
        if sel.use_priors:
            pj, pk = problem.prior_point, problem.prior_kf
            use = sel.pt_var[pj] & ~(sel.pt_fixed[pj] & ~sel.kf_var[pk])
            q = np.flatnonzero(use)
            self.pr_kf, self.pr_pt = pk[q], pj[q]
            self.pr_d, self.pr_s = problem.prior_depth[q], problem.prior_sigma[q]
            ray = prior_ray_norms(problem)[q]
            # free keyframe + "range": distance along the observed ray; otherwise the exact z-form
            self.pr_range = sel.kf_var[self.pr_kf] & (options.depth_prior_factor == "range")
            self.pr_d = np.where(self.pr_range, self.pr_d * ray, self.pr_d)
            self.pr_s = np.where(self.pr_range, self.pr_s * ray, self.pr_s)
        self.pr_huber = options.depth_prior_huber
        self.gauge = scale_gauge_target(problem, sel.kf_fixed, sel.pt_var & sel.pt_fixed, sel.use_priors)
        if self.gauge is not None:
            k, u = self.gauge
            self.gauge = (k, u / np.linalg.norm(u), problem.kf_poses[k, :3, 3].copy(), options.scale_gauge_sigma)
        # the variable columns of each term group, in evaluate()'s block order (-1: a constant), and the
        # (F, Pv) keyframe-point pairs that share a term: the structure is fixed for the whole solve
        groups = [(self.obs_kf, self.obs_pt)]
        if len(self.pr_pt):
            groups.append((self.pr_kf, self.pr_pt))
        if self.gauge is not None:
            groups.append((np.array([self.gauge[0]]), np.array([-1])))
        self.columns = [(self.kf_col[kf], np.where(pt >= 0, self.pt_col[np.maximum(pt, 0)], -1)) for kf, pt in groups]
        self.mask = np.zeros((len(self.kvar), len(self.pvar)), bool)
        for ci, pi in self.columns:
            both = (ci >= 0) & (pi >= 0)
            self.mask[ci[both], pi[both]] = True

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, R, t, pts, jacobians: bool):
        """Robust cost; with ``jacobians`` also the weighted blocks of the normal equations.

        Returns ``cost`` or ``(cost, blocks)`` where ``blocks`` is a list of
        ``(r, Jc, Jp)``, one per term group of :attr:`columns`: whitened residuals
        (n, d) times sqrt(weight), Jacobians (n, d, 6) / (n, d, 3) likewise.
        """
        cost = 0.0
        blocks = []
        # reprojection
        r, Jc, Jp = _reprojection(R, t, pts, self.obs_kf, self.obs_pt, self.obs_uv, self.obs_sigma, self.f, self.c,
                                  jacobians)
        c, w = _huber(np.sqrt((r * r).sum(1)), self.huber)
        cost += float(c.sum())
        if jacobians:
            sw = np.sqrt(w)[:, None]
            blocks.append((r * sw, Jc * sw[:, :, None], Jp * sw[:, :, None]))
        # depth priors
        if len(self.pr_pt):
            Rk, tk = R[self.pr_kf], t[self.pr_kf]
            dp = pts[self.pr_pt] - tk
            dist = np.linalg.norm(dp, axis=1)
            zc = (Rk[:, :, 2] * dp).sum(1)
            val = np.where(self.pr_range, dist, zc)
            r = (val - self.pr_d) / self.pr_s
            c, w = _huber(np.abs(r), self.pr_huber)
            cost += float(c.sum())
            if jacobians:
                u = dp / np.maximum(dist, 1e-12)[:, None]
                pcp = _rot_apply_t(Rk, dp)
                Jc = np.zeros((len(r), 1, 6))
                Jp = np.zeros((len(r), 1, 3))
                rg = self.pr_range
                Jc[rg, 0, 3:] = -np.matmul(u[rg, None, :], Rk[rg])[:, 0]
                Jp[rg, 0] = u[rg]
                zf = ~rg
                Jc[zf, 0, 0], Jc[zf, 0, 1], Jc[zf, 0, 5] = -pcp[zf, 1], pcp[zf, 0], -1.0
                Jp[zf, 0] = Rk[zf, :, 2]
                sw = (np.sqrt(w) / self.pr_s)[:, None]
                blocks.append((r[:, None] * np.sqrt(w)[:, None], Jc * sw[:, :, None], Jp * sw[:, :, None]))
        if self.gauge is not None:
            k, u, t0, sg = self.gauge
            r = np.array([[u @ (t[k] - t0) / sg]])
            cost += 0.5 * float(r[0, 0] ** 2)
            if jacobians:
                Jc = np.zeros((1, 1, 6))
                Jc[0, 0, 3:] = u @ R[k] / sg
                blocks.append((r, Jc, np.zeros((1, 1, 3))))
        return (cost, blocks) if jacobians else cost

    # ------------------------------------------------------------------ normal equations
    def normal_equations(self, blocks):
        """``U (F,6,6), W (F,6,Pv,3), V (Pv,3,3), gc (F,6), gp (Pv,3)`` of ``J^T J`` and ``J^T r``."""
        F, Pv = len(self.kvar), len(self.pvar)
        U, W, V = np.zeros((F, 6, 6)), np.zeros((F, 6, Pv, 3)), np.zeros((Pv, 3, 3))
        gc, gp = np.zeros((F, 6)), np.zeros((Pv, 3))
        for (ci, pi), (r, Jc, Jp) in zip(self.columns, blocks):
            _accumulate(ci, pi, np.ascontiguousarray(r, np.float64), np.ascontiguousarray(Jc, np.float64),
                        np.ascontiguousarray(Jp, np.float64), U, W, V, gc, gp)
        return U, W, V, gc, gp


def _damped(H: np.ndarray, lam: float) -> np.ndarray:
    """``H + lam I`` for every block of the batch."""
    return H + lam * np.eye(H.shape[-1])


def _step(U, W, V, gc, gp, mask, lam):
    """Solve the damped normal equations by the Schur complement on the points: ``(dc (F,6), dp (Pv,3))``."""
    F, Pv = W.shape[0], W.shape[2]
    Vinv = np.linalg.inv(_damped(V, lam)) if Pv else V
    if F == 0:
        return np.zeros((0, 6)), -np.matmul(Vinv, gp[:, :, None])[:, :, 0]
    S, rhs = _reduced_system(U, W, Vinv, mask, gc, gp, lam)
    dc, ok = cholesky_solve(S, rhs)
    if not ok:  # not positive definite at this damping: an infinite-cost step, so the LM damps more
        return np.full((F, 6), np.nan), np.full((Pv, 3), np.nan)
    return dc.reshape(F, 6), _back_substitute(W, Vinv, mask, gp, dc)


def schur_lm(problem: BAProblem, options: BAOptions, sel: Selection, active: np.ndarray, poses: np.ndarray,
             points: np.ndarray, iterations: int):
    """Levenberg-Marquardt on the observations ``active`` (M,) from ``poses`` (K,4,4), ``points`` (P,3).

    Returns ``(poses, points, iterations)``; constants come back unchanged.
    """
    terms = _Terms(problem, options, sel, active)
    R, t, pts = poses[:, :3, :3].copy(), poses[:, :3, 3].copy(), points.copy()
    kv, pv = terms.kvar, terms.pvar
    cost, blocks = terms.evaluate(R, t, pts, True)
    lam, done = _LAMBDA0, 0
    while done < iterations:
        U, W, V, gc, gp = terms.normal_equations(blocks)
        improved = False
        while lam < _LAMBDA_MAX:
            dc, dp = _step(U, W, V, gc, gp, terms.mask, lam)
            R2, t2, p2 = R.copy(), t.copy(), pts.copy()
            if len(kv):
                dR, dt = _exp_se3(dc)  # T <- T Exp(xi), as GTSAM's Pose3 retract
                R2[kv] = R[kv] @ dR
                t2[kv] = t[kv] + np.matmul(R[kv], dt[:, :, None])[:, :, 0]
            p2[pv] = pts[pv] + dp
            new = terms.evaluate(R2, t2, p2, False)
            if np.isfinite(new) and new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        done += 1
        rel = (cost - new) / max(cost, 1e-300)
        R, t, pts = R2, t2, p2
        lam = lam / 10.0
        if rel < options.relative_error_tol:
            cost = new
            break
        cost, blocks = terms.evaluate(R, t, pts, True)
    out = poses.copy()
    out[:, :3, :3], out[:, :3, 3] = R, t
    return out, pts, done
