import cv2
import numpy as np
import pytest

from dsnvo.core.camera import PinholeCamera

P0 = np.array([[718.856, 0, 607.1928, 0], [0, 718.856, 185.2157, 0], [0, 0, 1, 0]])
P1 = P0.copy()
P1[0, 3] = -386.1448


def cam():
    return PinholeCamera.from_kitti(P0, 1241, 376, P1)


def test_from_kitti_reads_intrinsics_and_baseline():
    c = cam()
    assert (c.fx, c.fy, c.cx, c.cy) == (718.856, 718.856, 607.1928, 185.2157)
    assert c.baseline == pytest.approx(386.1448 / 718.856)
    np.testing.assert_allclose(c.P(right=True)[0, 3], -386.1448)


def test_project_backproject_round_trip():
    c = cam()
    r = np.random.default_rng(1)
    uv = r.uniform([0, 0], [1240, 375], size=(100, 2))
    d = r.uniform(1, 80, size=100)
    np.testing.assert_allclose(c.project(c.backproject(uv, d)), uv, atol=1e-9)
    np.testing.assert_allclose(c.backproject(uv, d)[:, 2], d)


def _render_dot_image(c: PinholeCamera, point):
    """Gaussian blob at the projection of a 3-D point, to compare resizes."""
    u, v = c.project(np.asarray(point)[None])[0]
    yy, xx = np.mgrid[0 : c.height, 0 : c.width].astype(float)
    return np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 6.0**2))


def _peak(img):
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]].astype(float)
    w = img / img.sum()
    return np.array([(xx * w).sum(), (yy * w).sum()])


@pytest.mark.parametrize("size", [(620, 188), (704, 352), (311, 94)])
def test_resized_camera_agrees_with_resized_image(size):
    c = cam()
    X = np.array([3.0, -1.0, 20.0])
    img = _render_dot_image(c, X)
    small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    cs = c.resized(*size)
    np.testing.assert_allclose(_peak(small), cs.project(X[None])[0], atol=0.05)


def test_pyramid_level_agrees_with_box_half_sampling():
    c = cam()
    X = np.array([-2.0, 0.5, 15.0])
    img = _render_dot_image(c, X)
    for level in range(1, 4):
        h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2
        img = img[:h, :w].reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))
        cl = c.pyramid_level(level)
        assert (cl.width, cl.height) == (img.shape[1], img.shape[0])
        np.testing.assert_allclose(_peak(img), cl.project(X[None])[0], atol=0.1)


def test_pyramid_level_agrees_with_pyrdown():
    c = cam()
    X = np.array([-2.0, 0.5, 15.0])
    img = _render_dot_image(c, X).astype(np.float32)
    for level in range(1, 4):
        img = cv2.pyrDown(img)
        cl = c.pyramid_level(level, method="pyrdown")
        assert (cl.width, cl.height) == (img.shape[1], img.shape[0])
        np.testing.assert_allclose(_peak(img), cl.project(X[None])[0], atol=0.1)


def test_crop_shifts_principal_point():
    c = cam()
    X = np.array([1.0, 0.2, 10.0])
    cc = c.cropped(100, 50, 400, 200)
    np.testing.assert_allclose(cc.project(X[None])[0], c.project(X[None])[0] - [100, 50])


def test_in_image_border():
    c = cam()
    m = c.in_image(np.array([[0, 0], [5, 5], [1240, 375], [1236, 371]]), border=4)
    assert m.tolist() == [False, True, False, True]
