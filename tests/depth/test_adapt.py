"""Online adaptation of the DSN (dsnvo.depth.providers.adapt): the photometric loss with known poses finds
the depth of a synthetic scene, the auto-mask drops what does not move, jobs are reproducible, and
the ``adapt=`` options of ``--depth`` are checked."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dsnvo.core.errors import ConfigError  # noqa: E402
from dsnvo.depth.providers.adapt import AdaptiveDSN, AdaptOptions, photometric_adaptation_loss  # noqa: E402

H, W, F = 64, 128, 100.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])


def _texture(X, Y):
    """A smooth, aperiodic grey texture on the plane (world metres -> [0, 1])."""
    return 0.5 + 0.2 * np.sin(3.1 * X + 0.7 * Y) + 0.15 * np.sin(1.3 * Y - 2.3 * X + 1.0) + 0.1 * np.sin(5.3 * X * 0.5 + 4.1 * Y)


def _view(C, Z=10.0):
    """The plane ``z = Z`` (world) seen by a camera at ``C`` (3,) with the world's orientation: (1,3,H,W)."""
    v, u = np.mgrid[0:H, 0:W].astype(float)
    d = Z - C[2]
    X = (u - K[0, 2]) / F * d + C[0]
    Y = (v - K[1, 2]) / F * d + C[1]
    g = _texture(X, Y).astype(np.float32)
    return torch.from_numpy(np.repeat(g[None, None], 3, 1))


def _T_s_t(C_t, C_s):
    """Pose of the target camera (centre C_t) in the source camera's frame (centre C_s), same orientation."""
    T = np.eye(4)
    T[:3, 3] = np.asarray(C_t) - np.asarray(C_s)
    return T


@pytest.mark.parametrize("start", [0.7, 1.5])
def test_photometric_loss_with_known_poses_recovers_the_depth_of_a_plane(start):
    Z = 10.0
    C_t, C_a, C_b = np.zeros(3), np.array([0.4, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])  # lateral and forward
    tgt, srcs = _view(C_t, Z), [_view(C_a, Z), _view(C_b, Z)]
    rel = [_T_s_t(C_t, C_a), _T_s_t(C_t, C_b)]
    log_d = torch.tensor(np.log(start * (Z - C_t[2])), dtype=torch.float32, requires_grad=True)
    opt = torch.optim.Adam([log_d], lr=0.03)
    for _ in range(150):
        d = torch.exp(log_d) * torch.ones(1, 1, H, W)
        loss, frac = photometric_adaptation_loss(d, tgt, srcs, K, rel, smooth_weight=0.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert abs(float(torch.exp(log_d.detach())) / Z - 1) < 0.03
    assert frac > 0.5


def test_loss_is_smallest_at_the_true_depth_and_the_auto_mask_drops_a_still_source():
    Z = 8.0
    tgt, src = _view(np.zeros(3), Z), _view(np.array([0.5, 0.0, 0.0]), Z)
    rel = [_T_s_t(np.zeros(3), [0.5, 0.0, 0.0])]
    losses = {s: float(photometric_adaptation_loss(torch.full((1, 1, H, W), s * Z), tgt, [src], K, rel, 0.0)[0])
              for s in (0.6, 0.9, 1.0, 1.1, 1.6)}
    assert min(losses, key=losses.get) == 1.0
    # a source that did not move (same image) explains every pixel without warping: nothing counts
    _, frac = photometric_adaptation_loss(torch.full((1, 1, H, W), Z), tgt, [tgt.clone()], K, [np.eye(4)], 0.0)
    assert frac == 0.0


def _records(frames, cam, inner):
    """Two keyframe records as AdaptiveDSN keeps them, with poses 1 m apart along the optical axis."""
    from dsnvo.depth.providers.base import to_tensor, network_rgb

    h, w = inner.input_size
    out = []
    for k, fr in enumerate(frames[:3]):
        T = np.eye(4)
        T[2, 3] = 1.0 * k
        out.append({"index": k, "x": to_tensor(network_rgb(fr, inner.grey_input), (h, w)),
                    "K": np.array(cam.resized(w, h).K), "f": inner.focal_factor(cam), "uv_scale": (1.0, 1.0),
                    "T_w_c": T, "uv": np.zeros((0, 2)), "z": np.zeros(0), "prev_x": None, "T_prev_k": None})
    return out


def test_an_adaptation_job_changes_the_weights_reproducibly(kitti06):
    from dsnvo.depth.providers import make_provider

    frames, cam = kitti06
    a = make_provider("dsn,adapt=1,adapt_steps=2", camera=cam, threads=2)
    b = make_provider("dsn,adapt=1,adapt_steps=2", camera=cam, threads=2)
    assert isinstance(a, AdaptiveDSN) and a.inner.engine.name == "torch"
    before = {k: v.clone() for k, v in a.inner.model.state_dict().items()}
    ra, rb = a._train(_records(frames, cam, a.inner)), b._train(_records(frames, cam, b.inner))
    changed = [k for k, v in ra["state"].items() if v.dtype.is_floating_point and not torch.equal(v, before[k])]
    assert changed, "a job must move the weights"
    assert all(torch.equal(ra["state"][k], rb["state"][k]) for k in ra["state"])
    assert np.isfinite(ra["log"]["loss_first"]) and 0 < ra["log"]["masked_in"] <= 1
    # the inference network keeps its weights until the swap
    assert all(torch.equal(v, before[k]) for k, v in a.inner.model.state_dict().items())
    a.close()
    b.close()


@pytest.mark.parametrize("spec, msg", [
    ("dsn,adapt=2", "adapt= must be 0 or 1"),
    ("dsn,adapt_steps=3", "adapt_steps= needs adapt=1"),
    ("dsn,adapt=1,adapt_steps=two", "adapt_steps must be a whole number"),
    ("dsn,adapt=1,adapt_lr=-1", "lr must be > 0"),
    ("dsn,adapt=1,engine=onnx", "runs the network in torch"),
    ("dsn,adapt=1,scale=height,height=1.65", "does not combine with scale=height"),
])
def test_bad_adapt_options_are_config_errors(spec, msg):
    from dsnvo.depth.providers import make_provider

    with pytest.raises(ConfigError, match=msg):
        make_provider(spec, threads=1)


def test_options_validate():
    with pytest.raises(ConfigError):
        AdaptOptions(window=1).validate()
    AdaptOptions().validate()
