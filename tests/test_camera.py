"""Ray-cast camera: depth equals C mj_ray, projection inverts the rays, Lambert shading, pictures."""
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from PIL import Image

from envs import camera, render
from envs.door import DoorEnv
from envs.handle_task import SCENE_GROUPS
from envs.lever import LeverEnv

PIXELS = [(0, 0), (10, 50), (32, 32), (40, 20), (63, 63), (50, 40)]


def posed(env, qpos, object_pos):
    """C model and data of `env` at qpos with the object at object_pos, after mj_forward."""
    m = env.c_model(np.asarray(object_pos))
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    return m, d


@pytest.fixture(scope="module")
def scenes():
    lever, door = LeverEnv(), DoorEnv()
    out = []
    for env, qpos, obj in [
        (lever, [0.01, 0.05, 0.1, 0, 0, 0.02], [0.02, 0.15, 0.0]),
        (door, [0.03, 0.1, 0.24, 0, 0, 0.3], [-0.05, 0.2, 0.0]),
    ]:
        m, d = posed(env, qpos, obj)
        out.append((env, m, d, mjx.put_model(m), mjx.put_data(m, d)))
    return out


@pytest.fixture(scope="module")
def casts(scenes):
    return [jax.jit(lambda mx, dx, cam=env.camera: camera.cast(cam, mx, dx))(mx, dx) for env, _, _, mx, dx in scenes]


def test_depth_matches_c_mj_ray(scenes, casts):
    group = np.array(SCENE_GROUPS, np.uint8)
    for (env, m, d, _, dx), (dist, geom) in zip(scenes, casts):
        origin, dirs = (np.asarray(x) for x in camera.world_rays(env.camera, dx))
        hits = 0
        for r, c in PIXELS:
            geomid = np.zeros(1, np.int32)
            ref = mujoco.mj_ray(m, d, origin, dirs[r, c], group, 1, -1, geomid)
            if geomid[0] < 0:
                assert geom[r, c] == -1 and dist[r, c] == env.camera.far
            else:
                hits += 1
                assert geom[r, c] == geomid[0]
                assert dist[r, c] == pytest.approx(ref, abs=1e-5)
        assert hits >= 4


def test_ray_length_is_planar_depth(scenes, casts):
    # unit camera depth: the hit point's depth along the optical axis equals the returned distance
    env, _, _, _, dx = scenes[0]
    dist, geom = casts[0]
    origin, dirs = camera.world_rays(env.camera, dx)
    points = origin + dirs * dist[..., None]
    axis = -np.asarray(dx.cam_xmat[env.camera.cam_id])[:, 2]
    planar = (np.asarray(points) - np.asarray(origin)) @ axis
    hit = np.asarray(geom) >= 0
    np.testing.assert_allclose(planar[hit], np.asarray(dist)[hit], rtol=1e-5)


def test_project_inverts_pixel_rays(scenes, casts):
    env, _, _, _, dx = scenes[0]
    dist, _ = casts[0]
    origin, dirs = camera.world_rays(env.camera, dx)
    for r, c in PIXELS:
        rc, depth = camera.project(env.camera, dx, origin + dirs[r, c] * dist[r, c])
        np.testing.assert_allclose(rc, [r + 0.5, c + 0.5], atol=1e-3)
        assert depth == pytest.approx(float(dist[r, c]), rel=1e-5)


def test_depth_image_scaling(scenes, casts):
    env, _, _, mx, dx = scenes[0]
    image = np.asarray(camera.depth_image(env.camera, mx, dx))
    dist = np.asarray(casts[0][0])
    cam = env.camera
    assert image.shape == (1, 64, 64) and image.dtype == np.float32
    # atol: the jitted cast and this eager one round a float32 depth differently (~1e-6 m)
    np.testing.assert_allclose(image[0], np.clip((dist - cam.near) / (cam.far - cam.near), 0, 1), atol=1e-5)


def test_lambert_shading_closed_form():
    # a camera straight above a grey plane: normal (0, 0, 1), headlight term = cos(view angle)
    xml = """<mujoco><asset><material name="m"/></asset><worldbody>
      <geom type="plane" size="1 1 0.1" rgba="0.8 0.6 0.4 1"/>
      <camera name="top" pos="0 0 1" fovy="60"/></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam = camera.make_camera(m, "top", 16, 16)
    light, ambient = np.array([0.0, 0.6, -0.8]), 0.35
    rgb = np.asarray(camera.rgb_image(cam, mjx.put_model(m), mjx.put_data(m, d), tuple(light), ambient))
    view = np.asarray(cam.dirs) / np.linalg.norm(np.asarray(cam.dirs), axis=-1, keepdims=True)
    head = -view[..., 2]  # camera axes equal world axes here
    sun = 0.8
    expected = np.array([0.8, 0.6, 0.4])[:, None, None] * (ambient + (1 - ambient) * 0.5 * (head + sun))
    np.testing.assert_allclose(rgb, expected, atol=1e-5)


def test_rgb_uses_geom_colours(scenes):
    env, m, _, mx, dx = scenes[1]
    rgb = np.asarray(camera.rgb_image(env.camera, mx, dx))
    _, geom = camera.cast(env.camera, mx, dx)
    geom = np.asarray(geom)
    for g in np.unique(geom[geom >= 0]):
        colour = m.geom_rgba[g, :3]
        pix = rgb[:, geom == g].T
        # every pixel of geom g is its colour times one shade in [ambient, 1]
        shade = pix @ colour / (colour @ colour)
        np.testing.assert_allclose(pix, shade[:, None] * colour, atol=1e-5)
        assert np.all((shade > 0.35 - 1e-5) & (shade < 1 + 1e-5))


def test_fovy_override_narrows_the_view():
    m = LeverEnv().mj_model
    wide, narrow = camera.make_camera(m, "depth_cam", 64, 64), camera.make_camera(m, "depth_cam", 64, 64, fovy=25.0)
    assert wide.focal == pytest.approx(32 / np.tan(np.deg2rad(m.cam_fovy[0]) / 2))
    assert narrow.focal == pytest.approx(32 / np.tan(np.deg2rad(12.5)))
    # the top-left pixel's ray leaves the axis at half the field of view (less half a pixel)
    d = np.asarray(narrow.dirs)[0, 0]
    assert np.arctan2(d[1], -d[2]) == pytest.approx(np.arctan(31.5 / 32 * np.tan(np.deg2rad(12.5))), rel=1e-5)


def test_bad_inputs():
    m = LeverEnv().mj_model
    with pytest.raises(ValueError, match="fovy must lie in"):
        camera.make_camera(m, "depth_cam", fovy=0.0)
    with pytest.raises(ValueError, match="nope"):
        camera.make_camera(m, "nope")
    with pytest.raises(ValueError, match="geomgroup"):
        camera.make_camera(m, "depth_cam", geomgroup=(1, 1))
    with pytest.raises(ValueError, match="far"):
        camera.make_camera(m, "depth_cam", near=0.5, far=0.4)
    bare = mujoco.MjModel.from_xml_string('<mujoco><worldbody><camera name="c"/></worldbody></mujoco>')
    with pytest.raises(ValueError, match="material"):
        camera.make_camera(bare, "c")
    with pytest.raises(ValueError, match=r"\(C, H, W\)"):
        render.save_png(np.zeros((64, 64)), "/tmp/never.png")


def test_save_png(tmp_path, scenes, casts):
    env, _, _, mx, dx = scenes[0]
    image = np.asarray(camera.depth_image(env.camera, mx, dx))
    path = render.save_png(image, tmp_path / "depth.png", scale=2)
    picture = np.asarray(Image.open(path))
    assert picture.shape == (128, 128, 3)
    np.testing.assert_array_equal(picture[::2, ::2, 0], np.round(255 * (1 - image[0])).astype(np.uint8))


RENDER_SCRIPT = """
import sys, numpy as np
from envs import render
from envs.lever import LeverEnv
env = LeverEnv()
model = env.c_model(np.array([0.0, 0.15, 0.0]))
qpos = np.zeros((3, model.nq))
qpos[:, 0:3] = [[0.0, -0.05, 0.15], [0.0, 0.05, 0.1], [-0.03, 0.15, 0.055]]
qpos[2, 5] = 0.06  # lever at its end stop: the light turns on in the last frame
try:
    frames = render.rollout_frames(model, qpos, height=60, width=80, decorate=env.decorate_scene)
except RuntimeError as err:
    print(err)
    sys.exit(3)
render.save_gif(frames, sys.argv[1])
np.save(sys.argv[2], frames)
"""


def test_render_rollout_gif(tmp_path):
    gif, npy = tmp_path / "roll.gif", tmp_path / "frames.npy"
    path = os.pathsep.join(filter(None, [str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "osmesa"), "PYTHONPATH": path}
    proc = subprocess.run([sys.executable, "-c", RENDER_SCRIPT, str(gif), str(npy)], env=env,
                          capture_output=True, text=True, timeout=120)
    if proc.returncode == 3:
        pytest.skip(f"no headless OpenGL here: {proc.stdout.strip()}")
    assert proc.returncode == 0, proc.stderr
    frames = np.load(npy)
    assert frames.shape == (3, 60, 80, 3) and Image.open(gif).n_frames == 3
    assert np.abs(frames[1].astype(int) - frames[0]).mean() > 1  # the gripper moved


def test_save_mp4_round_trip(tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    # A bright square moving across 12 odd-sized frames (the encoder pads them to even sizes).
    frames = np.zeros((12, 45, 61, 3), np.uint8)
    for t in range(12):
        frames[t, 10:30, 4 * t:4 * t + 16] = 230
    path = render.save_mp4(frames, tmp_path / "roll.mp4", fps=15)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    decoded = np.stack([np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3) for f in reader])
    assert meta["size"] == (62, 46) and abs(meta["fps"] - 15) < 1e-6 and decoded.shape[0] == 12
    # Lossy, but the square is where it was in every frame.
    assert np.abs(decoded[:, :45, :61].astype(int) - frames).mean() < 8
    col = decoded[:, 20, :61, 0].argmax(axis=1)
    assert np.all(np.diff(col) > 0)


def test_render_needs_headless_gl(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        render.make_renderer(LeverEnv().mj_model, 32, 32)


def test_camera_moves_with_gripper(scenes):
    # eye in hand: moving the gripper moves the whole picture, a static camera's does not
    env, m, d, mx, _ = scenes[1]
    d2 = mujoco.MjData(m)
    d2.qpos[:] = d.qpos
    d2.qpos[0] += 0.02
    mujoco.mj_forward(m, d2)
    shifted = np.asarray(d2.cam_xpos[env.camera.cam_id]) - np.asarray(d.cam_xpos[env.camera.cam_id])
    np.testing.assert_allclose(shifted, [0.02, 0.0, 0.0], atol=1e-9)
    a = camera.depth_image(env.camera, mx, mjx.put_data(m, d))
    b = camera.depth_image(env.camera, mx, mjx.put_data(m, d2))
    assert float(jnp.mean(jnp.abs(a - b))) > 1e-3
