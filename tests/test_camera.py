"""The optic-flow camera against flows derived by hand.

Odd image sizes put a pixel centre exactly on the principal point and on the horizon row, so
pixel (row 30, column 40 + k) of an 81×61 image looks along azimuth atan(k / f), elevation 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import corridor

from bee_sitl.camera import CameraConfig, FlowCamera, yaw_matrix

W, H = 81, 61
CU, CV = 40, 30  # principal point pixel


@pytest.fixture
def cam() -> FlowCamera:
    return FlowCamera(CameraConfig(width=W, height=H))


def test_focal_length_from_120_degree_fov(cam: FlowCamera) -> None:
    assert math.isclose(cam.f, W / (2 * math.tan(math.radians(60))))
    assert cam.obs_shape == (3, H, W)


def test_side_wall_depth_range_and_flow(cam: FlowCamera) -> None:
    d, v = 2.0, 1.5
    t = corridor(starboard_y=d)
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), np.eye(3), np.array([v, 0.0, 0.0]))
    for k in (5, 15, 25, 40):
        theta = math.atan(k / cam.f)
        j = CU + k
        assert math.isclose(fr.range[CV, j], d / math.sin(theta), rel_tol=1e-9)
        assert math.isclose(fr.depth[CV, j], d / math.tan(theta), rel_tol=1e-9)
        # |flow| = f·v·tan²θ / d px/s, pointing away from the centre (+u), none vertically
        assert math.isclose(fr.flow[0, CV, j], cam.f * v * math.tan(theta) ** 2 / d, rel_tol=1e-9)
        assert abs(fr.flow[1, CV, j]) < 1e-9
        assert math.isclose(fr.obs[0, CV, j], v * math.tan(theta) ** 2 / d, rel_tol=1e-6)
        assert fr.obs[1, CV, j] == pytest.approx(1.0) and fr.obs[2, CV, j] == pytest.approx(0.0)


def test_range_is_not_used_as_depth(cam: FlowCamera) -> None:
    # A wall across the view at 3 m (facing +y): planar depth is 3 everywhere on it.
    t = corridor(starboard_y=3.0)
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), yaw_matrix(math.pi / 2), np.zeros(3))
    wall = fr.hit == 2
    assert wall.sum() > 0.5 * W * H
    np.testing.assert_allclose(fr.depth[wall], 3.0, rtol=1e-9)
    assert fr.range[wall].max() > 2 * 3.0  # edge rays: range / depth = 1/cos up to 60°+


def test_flying_at_a_wall_expands_from_the_principal_point(cam: FlowCamera) -> None:
    d, v = 3.0, 2.0
    t = corridor(starboard_y=d)
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), yaw_matrix(math.pi / 2),
                    np.array([0.0, v, 0.0]))
    assert np.hypot(*fr.flow[:, CV, CU]) < 1e-12  # focus of expansion
    uu, vv = np.meshgrid(cam.u.reshape(H, W)[0], cam.v.reshape(H, W)[:, 0])
    wall = fr.hit == 2
    # planar depth is d on the whole wall, so flow = (u, v)·v/d exactly
    np.testing.assert_allclose(fr.flow[0][wall], uu[wall] * v / d, atol=1e-9)
    np.testing.assert_allclose(fr.flow[1][wall], vv[wall] * v / d, atol=1e-9)


def test_moving_sideways_past_a_wall(cam: FlowCamera) -> None:
    d, v = 2.5, 1.2
    t = corridor(starboard_y=d)
    # facing the starboard wall, moving along +x, i.e. to the camera's left
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), yaw_matrix(math.pi / 2),
                    np.array([v, 0.0, 0.0]))
    assert math.isclose(fr.flow[0, CV, CU], cam.f * v / d, rel_tol=1e-9)  # scene moves right
    assert abs(fr.flow[1, CV, CU]) < 1e-12


def test_column_edge_is_a_flow_discontinuity(cam: FlowCamera) -> None:
    t = corridor(port_y=-30.0, starboard_y=30.0,
                 columns=[{"x": 0.0, "y": 5.0, "dx": 1.0, "dy": 1.0}])
    # facing the column (and the wall 30 m behind it), sliding past it along +x
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), yaw_matrix(math.pi / 2),
                    np.array([1.0, 0.0, 0.0]))
    mag = fr.obs[0, CV]
    edge = CU + cam.f * math.tan(math.asin(0.5 / 5.0))  # silhouette, in pixels from centre
    inner, outer = math.floor(edge), math.ceil(edge)
    assert fr.hit[CV, inner] != fr.hit[CV, outer]
    assert fr.hit[CV, outer] == 2  # the wall behind
    # column at ≈5 m, the wall behind it at 30 m: the magnitude jumps by ~6× at the edge
    assert mag[inner] / mag[outer] > 4
    smooth = np.abs(np.diff(mag[CU:inner])) / mag[CU:inner - 1]
    assert smooth.max() < 0.05


def test_sky_has_zero_flow_and_max_range_depth(cam: FlowCamera) -> None:
    t = corridor(starboard_y=5.0, height=3.0)
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), np.eye(3), np.array([2.0, 0.5, 0.0]))
    sky = fr.hit == -1
    assert sky[0].all()  # the top row looks ≥ 45° up: over 3 m walls 5 m and 50 m away
    assert np.all(fr.depth[sky] == cam.config.max_range)
    assert np.all(fr.flow[:, sky] == 0.0) and np.all(fr.obs[:, sky] == 0.0)


def test_attitude_tilts_the_view(cam: FlowCamera) -> None:
    t = corridor(port_y=-300.0, starboard_y=300.0)
    pitch = math.radians(-30.0)  # nose down 30°
    c, s = math.cos(pitch), math.sin(pitch)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # body -> world for a pitch rotation
    fr = cam.render(t, np.array([0.0, 0.0, -1.5]), R, np.zeros(3))
    assert fr.hit[CV, CU] == 0  # the optical axis now meets the floor
    assert math.isclose(fr.range[CV, CU], 1.5 / math.sin(math.radians(30)), rel_tol=1e-9)


def test_angular_term_off_by_default_and_on_by_flag() -> None:
    t = corridor(starboard_y=2.0)
    p, R, v = np.array([0.0, 0.0, -1.5]), np.eye(3), np.zeros(3)
    rates = np.array([0.0, 0.0, 0.5])  # yawing right at 0.5 rad/s (FRD body z)
    off = FlowCamera(CameraConfig(width=W, height=H)).render(t, p, R, v, rates)
    assert np.all(off.flow == 0.0)
    cam = FlowCamera(CameraConfig(width=W, height=H, angular=True))
    on = cam.render(t, p, R, v, rates)
    # turning right sweeps the scene left: u̇ = -(f + u²/f)·ω at the horizon
    for k in (0, 10, 30):
        u = float(k)
        assert math.isclose(on.flow[0, CV, CU + k], -(cam.f + u * u / cam.f) * 0.5, rel_tol=1e-9)


def test_magnitude_does_not_depend_on_image_size() -> None:
    t = corridor(starboard_y=2.0)
    args = (t, np.array([0.0, 0.0, -1.5]), np.eye(3), np.array([1.5, 0.0, 0.0]))
    small = FlowCamera(CameraConfig(width=81, height=61)).render(*args)
    big = FlowCamera(CameraConfig(width=243, height=183)).render(*args)  # f three times larger
    # the same direction: 20 px right of centre at 81 wide is 60 px right at 243 wide
    assert math.isclose(small.obs[0, 30, 60], big.obs[0, 91, 181], rel_tol=1e-6)
    assert math.isclose(small.flow[0, 30, 60] * 3, big.flow[0, 91, 181], rel_tol=1e-9)
    assert big.obs.shape == (3, 183, 243) and big.obs.dtype == np.float32


def test_default_and_paper_sizes_and_log_magnitude() -> None:
    t = corridor(starboard_y=2.0)
    args = (t, np.array([0.0, 0.0, -1.5]), np.eye(3), np.array([1.5, 0.0, 0.0]))
    lin = FlowCamera().render(*args)
    assert lin.obs.shape == (3, 60, 80) and lin.depth.shape == (60, 80)
    assert lin.flow.shape == (2, 60, 80)
    log = FlowCamera(CameraConfig(log_magnitude=True)).render(*args)
    np.testing.assert_allclose(log.obs[0], np.log1p(lin.obs[0]), rtol=1e-6)
    np.testing.assert_array_equal(log.obs[1:], lin.obs[1:])
    big = FlowCamera(CameraConfig(width=320, height=240)).render(*args)
    assert big.obs.shape == (3, 240, 320)
    norm = np.hypot(lin.obs[1], lin.obs[2])
    moving = lin.obs[0] > 0
    np.testing.assert_allclose(norm[moving], 1.0, rtol=1e-6)


def test_bad_camera_config() -> None:
    with pytest.raises(ValueError, match="fov"):
        CameraConfig(fov_deg=190)
    with pytest.raises(ValueError, match="camera size"):
        CameraConfig(width=1)
