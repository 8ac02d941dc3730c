"""Image flow (``CameraConfig(source="image")``) against numbers derived by hand.

The scenes are ``conftest.corridor``'s: a camera at (0, 0, -1.5) with yaw π/2 faces the
starboard wall (the plane y = d) square on, so every wall pixel has planar depth d, and a
world shift along x moves the whole wall picture by f·dx/d pixels. With yaw π/2 the body's
+y axis (the camera's +x, right) points to world −x.

The default 80×60 camera with a 120° view has f = 40 / tan 60° ≈ 23.09 px.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from conftest import corridor
from scipy import ndimage

import tunnels
from bee_sitl.camera import (
    CameraConfig,
    EstimatorConfig,
    FlowCamera,
    PictureConfig,
    yaw_matrix,
)
from bee_sitl.camera import picture as picture_mod
from bee_sitl.camera.estimate import FlowEstimator
from bee_sitl.camera.picture import PictureCamera
from bee_sitl.camera.texture import TEXELS, TextureMap
from tunnels import FLOOR, SKY, Texture, TunnelError

W, H = 80, 60
F = W / (2 * math.tan(math.radians(60)))
P0 = np.array([0.0, 0.0, -1.5])
FACING_WALL = yaw_matrix(math.pi / 2)
STARBOARD = 2  # hit code of the corridor's starboard wall (1 + segment 1)
DT = 0.05  # the camera's period (the task's dt)
QUIET = PictureConfig(shot=0.0, read=0.0, vignetting=0.0)  # noise-free, no fall-off


def textured(tunnel: tunnels.Tunnel, **texture: float) -> tunnels.Tunnel:
    """The same tunnel with another [texture]."""
    return dataclasses.replace(tunnel, texture=Texture(**texture))  # type: ignore[arg-type]


def hits(tunnel: tunnels.Tunnel, position: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(H, W) hit codes of the default camera's pixels (the pictures cast the same rays)."""
    return FlowCamera(CameraConfig()).render(tunnel, position, R, np.zeros(3)).hit


def image_camera(picture: PictureConfig | None = None, seed: int = 0,
                 **estimator: object) -> FlowCamera:
    cfg = CameraConfig(source="image", picture=picture or PictureConfig(),
                       estimator=EstimatorConfig(**estimator))  # type: ignore[arg-type]
    return FlowCamera(cfg, period=DT, seed=seed)


# ---- the texture and the picture -------------------------------------------------------------

def test_focal_length() -> None:
    assert math.isclose(PictureCamera(CameraConfig(source="image")).pinhole.f, F)


def test_a_world_point_keeps_its_grey_level_from_another_pose() -> None:
    # Shift the camera by dx = 3·d/f along the wall: wall content moves 3 px to the right
    # (camera right is world −x, so u = f·(c − X)/d grows with c). Column 38 (u = −1.5) of the
    # first picture and column 41 (u = +1.5) of the second see the same point along rays of
    # the same length and obliquity, so the same mip level: the same grey level.
    wall = corridor(starboard_y=2.0)
    cam = PictureCamera(CameraConfig(source="image", picture=QUIET))
    dx = 3 * 2.0 / F
    a = cam.picture(wall, P0, FACING_WALL, None).astype(int)
    b = cam.picture(wall, P0 + np.array([dx, 0.0, 0.0]), FACING_WALL, None).astype(int)
    rows = (hits(wall, P0, FACING_WALL)[:, 38] == STARBOARD)
    assert rows.sum() > 40
    assert np.abs(a[rows, 38] - b[rows, 41]).max() <= 1
    # ... whereas the same column of the two pictures sees different texture
    assert np.abs(a[rows, 38] - b[rows, 38]).mean() > 10


def test_the_texture_repeats_after_one_period() -> None:
    # default texture: finest feature 0.4/2⁵ m, 2 texels each, 1024 texels a period = 6.4 m
    tex = TextureMap(Texture())
    assert math.isclose(tex.period, 6.4)
    wall = corridor(starboard_y=2.0)
    cam = PictureCamera(CameraConfig(source="image", picture=QUIET))
    a = cam.picture(wall, P0, FACING_WALL, None).astype(int)
    b = cam.picture(wall, P0 + np.array([6.4, 0.0, 0.0]), FACING_WALL, None).astype(int)
    assert np.abs(a - b).max() <= 1 and a.std() > 10


def test_texture_levels_have_the_asked_mean_and_contrast() -> None:
    # level = albedo + contrast/2 · noise normalised to mean 0, std 1 (no clipping at 0.5 ± 0.1·k)
    tex = TextureMap(Texture(seed=9, contrast=0.2, albedo=0.5))
    finest = tex.flat[:TEXELS * TEXELS]
    assert finest.mean() == pytest.approx(0.5, abs=1e-5)
    assert finest.std() == pytest.approx(0.1, rel=1e-4)
    np.testing.assert_array_equal(finest, TextureMap(Texture(seed=9, contrast=0.2)).flat[
        :TEXELS * TEXELS])


def test_a_blank_wall_has_the_grey_level_of_its_shading() -> None:
    # level = 255 · exposure · albedo · (AMBIENT + (1 − AMBIENT)·|n·LIGHT|), AMBIENT = 0.35,
    # LIGHT = (0.35, −0.45, −0.82)/0.99870. Wall (n = ±y): |n·L| = 0.45059 → shading 0.64288;
    # floor (n = −z): |n·L| = 0.82106 → 0.88369. Exposure 1.2, albedo 0.4: 78.69 → 79, 108.16 → 108.
    light = np.array([0.35, -0.45, -0.82]) / np.linalg.norm([0.35, -0.45, -0.82])
    wall_level = 255 * 1.2 * 0.4 * (0.35 + 0.65 * abs(light[1]))
    floor_level = 255 * 1.2 * 0.4 * (0.35 + 0.65 * abs(light[2]))
    assert round(wall_level) == 79 and round(floor_level) == 108
    blank = textured(corridor(starboard_y=2.0), contrast=0.0, albedo=0.4)
    cam = PictureCamera(CameraConfig(source="image", picture=dataclasses.replace(
        QUIET, exposure=1.2)))
    pic = cam.picture(blank, P0, FACING_WALL, None)
    hit = hits(blank, P0, FACING_WALL)
    assert (hit == STARBOARD).sum() > 2000 and (hit == FLOOR).sum() > 500
    assert set(pic[hit == STARBOARD].tolist()) == {79}
    assert set(pic[hit == FLOOR].tolist()) == {108}


def test_sky_is_flat_radiance_times_the_vignetting_gain() -> None:
    # sky level = round(255 · exposure · sky · ((1 − v) + v·cos⁴θ)), cos θ = f/√(u² + v² + f²);
    # e.g. the top row's centre pixel (u = 0.5, v = −29.5): cos⁴θ = 0.1443 → 0.8·0.85·0.7433 → 129
    low = corridor(port_y=-2.0, starboard_y=2.0, height=3.0)
    pic_cfg = PictureConfig(exposure=0.8, sky=0.85, vignetting=0.3, shot=0.0, read=0.0)
    pic = PictureCamera(CameraConfig(source="image", picture=pic_cfg)).picture(
        low, P0, np.eye(3), None)
    hit = hits(low, P0, np.eye(3))
    u, v = np.meshgrid(np.arange(W) + 0.5 - W / 2, np.arange(H) + 0.5 - H / 2)
    cos4 = (F * F / (u * u + v * v + F * F)) ** 2
    expected = np.floor(255 * 0.8 * 0.85 * (0.7 + 0.3 * cos4) + 0.5)
    sky = hit == SKY
    assert sky.sum() > 800 and hit[0, 40] == SKY and pic[0, 40] == 129
    np.testing.assert_array_equal(pic[sky], expected[sky])


def test_pictures_are_seeded() -> None:
    t = tunnels.load("basic")
    cam = PictureCamera(CameraConfig(source="image"))
    pose = (np.array([-3.0, 0.0, -1.5]), np.eye(3))

    def take(seed: int, tunnel: tunnels.Tunnel = t) -> np.ndarray:
        return cam.picture(tunnel, *pose, np.random.default_rng(seed))

    np.testing.assert_array_equal(take(4), take(4))
    noise = take(4).astype(int) - take(5)
    assert 1.0 < noise.std() < 4.0  # √(0.02·level + 1²) for levels of 60..220
    clean = cam.picture(t, *pose, None)
    assert not np.array_equal(clean, cam.picture(textured(t, seed=1), *pose, None))
    np.testing.assert_array_equal(clean, cam.picture(textured(t, seed=0), *pose, None))


def test_the_noise_window_wraps_round_the_bank() -> None:
    # 6 pixels, a bank of 4 deviates, the window starting at 3: deviates 3, 0, 1, 2, 3, 0.
    # level 100 (radiance 1, gain 100), read noise 10, no shot: 100 + 10·deviate.
    bank = np.array([0.1, 0.2, 0.3, 0.4], dtype=np.float32)
    out = np.zeros(6, dtype=np.uint8)
    picture_mod._sensor(np.ones(6), 1, 6, np.full(6, 100.0), bank, 3, 0.0, 10.0, out)
    np.testing.assert_array_equal(out, [104, 101, 102, 103, 104, 101])


@pytest.mark.parametrize(("make", "expected"), [
    (lambda: PictureConfig(exposure=0.0), "camera picture.exposure = 0.0: must be in [0.01, 10]"),
    (lambda: PictureConfig(supersample=2.0), "camera picture.supersample: must be an integer"),
    (lambda: PictureConfig(read=True), "camera picture.read: must be a number, got True"),
    (lambda: CameraConfig(source="image", picture={"iso": 100}),
     "camera.picture: unknown field 'iso'; expected one of exposure, read, shot, sky"),
    (lambda: CameraConfig(picture=3), "camera.picture: a table of PictureConfig fields, got int"),
    (lambda: CameraConfig(source="video"), "flow source 'video': choose one of"),
    (lambda: CameraConfig(width=2048, height=1024, source="image",
                          picture={"supersample": 2}), "too large"),
    (lambda: CameraConfig(source="image", angular=True), "set estimator.derotate = false"),
    (lambda: EstimatorConfig(method="lk"), "flow estimator 'lk': choose one of"),
    (lambda: EstimatorConfig(patch_stride=9), "estimator.patch_stride = 9: must be in [0, 8]"),
    (lambda: EstimatorConfig(iterations=2.5), "estimator.iterations: must be an integer"),
])
def test_bad_picture_and_estimator_config_is_one_line(make, expected: str) -> None:
    with pytest.raises(ValueError) as err:
        make()
    assert expected in str(err.value) and "\n" not in str(err.value)


# ---- estimation ------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["dis", "farneback"])
@pytest.mark.parametrize("vy", [1.0, -2.0])
def test_sideways_past_a_wall(method: str, vy: float) -> None:
    # camera-frame Vx = body vy, Vz = 0, depth Z = 2 m on the whole wall: u̇ = −f·vy/Z
    # (−11.5 px/s at 1 m/s), v̇ = 0. World velocity: R·(0, vy, 0) = (−vy, 0, 0).
    wall = corridor(starboard_y=2.0)
    velocity = FACING_WALL @ np.array([0.0, vy, 0.0])
    cam = image_camera(seed=3, method=method)
    cam.reset(wall, P0, FACING_WALL, velocity)
    frame = cam.render(wall, P0, FACING_WALL, velocity)
    geometric = FlowCamera(CameraConfig()).render(wall, P0, FACING_WALL, velocity)
    near_centre = np.zeros((H, W), bool)
    near_centre[25:35, 20:60] = True
    m = near_centre & (frame.hit == STARBOARD)
    assert m.sum() == 400
    expected = -F * vy / 2.0
    assert np.median(geometric.flow[0][m]) == pytest.approx(expected, rel=1e-9)
    assert np.median(frame.flow[0][m]) == pytest.approx(expected, rel=0.15)
    assert abs(np.median(frame.flow[1][m])) < 0.1 * abs(expected)
    assert frame.image is not None and frame.image.shape == (H, W)


@pytest.mark.parametrize("derotate", [True, False])
def test_pure_yaw_in_front_of_a_wall(derotate: bool) -> None:
    # yaw rate r about body z = camera y: ωy = r, so u̇ = −(f + u²/f)·r, v̇ = −u·v/f·r
    # (about −f·r = −23 px/s at the centre for r = 1 rad/s); derotation removes all of it.
    wall = corridor(starboard_y=2.0)
    r, psi = 1.0, math.pi / 2
    cfg = CameraConfig(source="image", estimator=EstimatorConfig(derotate=derotate))
    pictures, estimator = PictureCamera(cfg), FlowEstimator(cfg)
    noise = np.random.default_rng(5)
    prev = pictures.picture(wall, P0, yaw_matrix(psi), noise)
    cur = pictures.picture(wall, P0, yaw_matrix(psi + r * DT), noise)
    flow = estimator.flow(prev, cur, DT, np.array([0.0, 0.0, r])).reshape(2, H, W)
    rotational = FlowCamera(CameraConfig(angular=True)).render(
        wall, P0, yaw_matrix(psi + r * DT), np.zeros(3), np.array([0.0, 0.0, r]))
    m = np.zeros((H, W), bool)
    m[20:40, 20:60] = True
    m &= rotational.hit == STARBOARD
    assert m.sum() == 800
    u = np.arange(W) + 0.5 - W / 2
    np.testing.assert_allclose(rotational.flow[0, 30], -(F + u * u / F) * r)
    if derotate:
        assert np.median(np.hypot(*flow[:, m])) < 0.15 * F * r
    else:
        error = np.hypot(*(flow[:, m] - rotational.flow[:, m]))
        assert np.median(error) < 0.15 * F * r
        assert np.median(flow[0][m]) == pytest.approx(np.median(rotational.flow[0][m]),
                                                      rel=0.15)


def test_sky_away_from_any_edge_has_zero_flow() -> None:
    # Rotating without derotation: the sky's true flow is the rotation's (tens of px/s), but
    # a flat sky carries nothing to measure, so where a pixel's whole 5×5 contrast window is
    # sky its flow is 0. (Without vignetting: the cos⁴ ramp of the 120° lens alone has a
    # local std near the 5-level threshold at the top of the view.)
    low = corridor(port_y=-2.0, starboard_y=2.0, height=3.0)
    r = 1.0
    cfg = CameraConfig(source="image", picture=PictureConfig(vignetting=0.0),
                       estimator=EstimatorConfig(derotate=False))
    pictures, estimator = PictureCamera(cfg), FlowEstimator(cfg)
    noise = np.random.default_rng(5)
    prev = pictures.picture(low, P0, yaw_matrix(0.0), noise)
    cur = pictures.picture(low, P0, yaw_matrix(r * DT), noise)
    flow = estimator.flow(prev, cur, DT, np.array([0.0, 0.0, r])).reshape(2, H, W)
    sky = hits(low, P0, yaw_matrix(r * DT)) == SKY
    inner = sky & ~ndimage.binary_dilation(~sky, np.ones((5, 5), bool))
    assert inner.sum() > 700
    assert np.all(flow[:, inner] == 0.0)
    assert np.median(np.abs(flow[0][~sky])) > 0.5 * F * r  # the walls' flow is measured


def test_dis_takes_the_stride_and_iterations_or_keeps_the_presets() -> None:
    ours = FlowEstimator(CameraConfig(source="image"))._dis
    assert (ours.getPatchStride(), ours.getGradientDescentIterations()) == (5, 16)
    medium = FlowEstimator(CameraConfig(source="image", estimator={
        "preset": "medium", "patch_stride": 0, "iterations": 0}))._dis
    assert (medium.getPatchStride(), medium.getGradientDescentIterations()) == (3, 25)


@pytest.mark.parametrize(("scale", "step", "dark"), [
    # scale 1: a pixel checker of levels 100 and 100 + step; a 5×5 window holds 13 of one
    # and 12 of the other, variance (13·12/25²)·step²: step 10 gives std 4.996 (< 5: no
    # texture), step 11 gives 5.50
    (1, 10, True), (1, 11, False),
    # scale 2: the window is 5×5 camera px, 10×10 picture px, 50 of each level, variance
    # step²/4: step 10 gives exactly 5.00 (not below 5: texture), step 9 gives 4.5
    (2, 10, False), (2, 9, True),
])
def test_the_textureless_rule_on_a_checker(scale: int, step: int, dark: bool) -> None:
    cfg = CameraConfig(source="image", estimator={"scale": scale})
    y, x = np.mgrid[:H * scale, :W * scale]
    picture = (100 + step * ((x + y) % 2)).astype(np.uint8)
    picture[:, : W * scale // 2] = 100  # the left half flat: never any texture
    got = FlowEstimator(cfg).textureless(picture).reshape(H, W)
    assert got[:, : W // 2 - 2].all()  # windows wholly on the flat half
    assert (got[:, W // 2 + 2:] == dark).all()  # wholly on the checker, edges reflected


def test_a_blank_tunnel_gives_no_flow() -> None:
    # 1 m from a tall wall the whole 120° view is wall (the floor starts 56° down, the view
    # ends 52° down); moving along it at 1 m/s the textured wall gives ≈ f px/s, a blank one 0
    wall = corridor(starboard_y=1.0)
    velocity = FACING_WALL @ np.array([0.0, 1.0, 0.0])
    assert np.all(hits(wall, P0, FACING_WALL) == STARBOARD)
    for tunnel, contrast in ((wall, 0.5), (textured(wall, contrast=0.0), 0.0)):
        assert tunnel.texture.contrast == contrast
        cam = image_camera(seed=1)
        cam.reset(tunnel, P0, FACING_WALL, velocity)
        frame = cam.render(tunnel, P0, FACING_WALL, velocity)
        if contrast:
            assert np.median(frame.flow[0]) == pytest.approx(-F, rel=0.15)
        else:
            assert np.all(frame.flow == 0.0) and np.all(frame.obs == 0.0)


def test_reset_at_rest_gives_zero_flow() -> None:
    t = tunnels.load("basic")
    p = np.array([-3.0, 0.0, -1.5])
    cam = image_camera(picture=PictureConfig(shot=0.0, read=0.0))
    cam.reset(t, p, np.eye(3), np.zeros(3))
    first = cam.last_picture
    frame = cam.render(t, p, np.eye(3), np.zeros(3))
    np.testing.assert_array_equal(frame.image, first)
    assert np.all(frame.flow == 0.0) and np.all(frame.obs == 0.0)
    # moving forward at 1.5 m/s the previous picture is from 7.5 cm back: flow appears
    cam.reset(t, p, np.eye(3), np.array([1.5, 0.0, 0.0]))
    moving = cam.render(t, p, np.eye(3), np.array([1.5, 0.0, 0.0]))
    assert np.median(moving.obs[0]) > 0.1


# ---- the env, frames, tunnel files, render ---------------------------------------------------

def test_env_with_image_flow() -> None:
    from bee_sitl.env import BeeTunnelEnv

    def run(seed: int, camera: dict | None) -> tuple[list[np.ndarray], np.ndarray]:
        env = BeeTunnelEnv(tunnels=["basic"], spawn="test", camera=camera)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(12):  # 2.4 m/s² forward: about 0.4 m/s after 0.6 s
            obs, *_, info = env.step(np.array([0.8, 0.0], np.float32))
            out.append(obs)
        assert env.observation_space.shape == (3, H, W)
        for o in out:
            assert o.shape == (3, H, W) and o.dtype == np.float32
            assert np.all(np.isfinite(o)) and env.observation_space.contains(o)
        return out, info["position"]

    a, at = run(11, {"source": "image"})
    b, _ = run(11, {"source": "image"})
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)  # noise included
    geometric, gt = run(11, None)
    np.testing.assert_array_equal(at, gt)  # the camera does not touch the flight
    assert np.median(a[-1][0]) == pytest.approx(np.median(geometric[-1][0]), rel=0.4)


def test_geometric_env_is_unchanged_by_image_flow() -> None:
    # the numbers of the geometric env before pictures existed (commit 02dff3e), seed 7
    from bee_sitl.env import BeeTunnelEnv

    env = BeeTunnelEnv(tunnels=["basic"], spawn="train", camera=None)
    obs, info = env.reset(seed=7)
    np.testing.assert_allclose(info["position"][:2], [-2.4996181335813334, 0.7944276019391509],
                               rtol=1e-12)
    assert float(obs.sum()) == 0.0  # at rest
    obs, *_ = env.step(np.array([0.5, 0.2], np.float32))
    assert float(obs.astype(np.float64).sum()) == pytest.approx(197.83142322144576, rel=1e-6)
    spawns = [env.reset()[1]["position"][:2] for _ in range(2)]
    np.testing.assert_allclose(spawns, [[-4.099171240037633, -0.3996674301775491],
                                        [-4.978938781737701, 0.6424568367655326]], rtol=1e-12)
    image = BeeTunnelEnv(tunnels=["basic"], spawn="train", camera={"source": "image"})
    np.testing.assert_array_equal(image.reset(seed=7)[1]["position"],
                                  env.reset(seed=7)[1]["position"])  # spawn drawn first


def test_flow_frame_says_its_source() -> None:
    from bee_sitl.frames import FLOW_HEADER, FlowFrame

    obs = np.arange(3 * 4 * 5, dtype=np.float32).reshape(3, 4, 5)
    frame = FlowFrame(seq=9, t=0.45, position=np.array([1.0, 2.0, -1.5]),
                      velocity=np.array([0.5, 0.0, 0.0]), euler=np.zeros(3), obs=obs, source=1)
    payload, att = frame.encode()
    assert len(att) == FLOW_HEADER.size == 104
    assert att[12:14] == (1).to_bytes(2, "little") and att[14:16] == b"\0\0"
    back = FlowFrame.decode(payload, att)
    assert back.source == 1 and back.source_name == "image" and back.seq == 9
    np.testing.assert_array_equal(back.obs, obs)
    assert FlowFrame(**{**vars(frame), "source": 7}).source_name == "unknown (7)"


def test_tunnel_texture_table() -> None:
    base = tomllib.loads((tunnels.TUNNEL_DIR / "basic.toml").read_text())
    texture = {"seed": 5, "contrast": 0.25, "scale": 1.5, "octaves": 2, "albedo": 0.3}
    t = tunnels.from_dict({**base, "texture": texture})
    assert t.texture == Texture(**texture)  # type: ignore[arg-type]
    assert tunnels.from_dict(base).texture == Texture()
    text = tunnels.dumps(t)
    assert "[texture]" in text and "[texture]" not in tunnels.dumps(tunnels.from_dict(base))
    assert tunnels.from_dict(tomllib.loads(text)).texture == t.texture
    partial = tunnels.dumps(textured(t, contrast=0.0))
    assert "contrast = 0.0" in partial and "seed =" not in partial


@pytest.mark.parametrize(("texture", "expected"), [
    ({"contrast": 2.0}, "texture.contrast: 2 is outside [0, 1]"),
    ({"albedo": 0.0}, "texture.albedo: 0 is outside [0.05, 0.95]"),
    ({"octaves": 9}, "texture.octaves: 9 is outside [1, 8]"),
    ({"bogus": 1}, "texture.bogus: unknown key"),
    ({"octaves": 2.5}, "texture.octaves: must be an integer 1 .. 8, got 2.5"),
    ({"seed": True}, "texture.seed: must be an integer"),
    ({"scale": "big"}, "texture.scale: must be a number, got 'big'"),
    ({"scale": math.nan}, "texture.scale: must be finite"),
    (3, "texture: must be a table, got int"),
])
def test_bad_texture_is_one_line(texture: object, expected: str) -> None:
    base = tomllib.loads((tunnels.TUNNEL_DIR / "basic.toml").read_text())
    with pytest.raises(TunnelError) as err:
        tunnels.from_dict({**base, "texture": texture}, source="t.toml")
    assert str(err.value).startswith("t.toml: ") and expected in str(err.value)
    assert "\n" not in str(err.value)


def test_render_writes_the_picture(tmp_path) -> None:
    from matplotlib.image import imread

    from bee_sitl.cli import main

    out, png = tmp_path / "f.npz", tmp_path / "f.png"
    assert main(["render", "--flow-source", "image", "--pose", "-3,0,-1.5,0", "--velocity",
                 "1.5,0,0", "--out", str(out), "--png", str(png)]) == 0
    z = np.load(out)
    assert z["image"].shape == (H, W) and z["image"].dtype == np.uint8
    assert str(z["source"]) == "image"
    # the picture is the camera's second (seed 0): the first was the previous picture, taken
    # one period (0.05 s) back on the velocity, 7.5 cm behind; the flow is estimated between
    cfg = CameraConfig(source="image")
    t, p, v = tunnels.load("basic"), np.array([-3.0, 0.0, -1.5]), np.array([1.5, 0.0, 0.0])
    noise = np.random.default_rng(0)
    pictures = PictureCamera(cfg)
    prev = pictures.picture(t, p - DT * v, np.eye(3), noise)
    cur = pictures.picture(t, p, np.eye(3), noise)
    np.testing.assert_array_equal(z["image"], cur)
    np.testing.assert_allclose(z["flow"].reshape(2, -1),
                               FlowEstimator(cfg).flow(prev, cur, DT, np.zeros(3)))
    h, w = imread(png).shape[:2]
    assert w > 3.8 * h  # top view, flow and the picture side by side (without it: about 3:1)
    assert main(["render", "--pose", "-3,0,-1.5,0", "--out", str(tmp_path / "g.npz")]) == 0
    assert "image" not in np.load(tmp_path / "g.npz")
