"""Pictures of the envs: rollouts to GIF/MP4 with MuJoCo's offscreen renderer, sensor images to PNG.

`mujoco.Renderer` needs an OpenGL backend chosen *before* mujoco is first imported: run with
`MUJOCO_GL=egl` (GPU machines) or `MUJOCO_GL=osmesa` (CPU; `apt-get install -y libosmesa6`).
On this project's CPU box osmesa works and egl does not. Without a working backend the
functions raise `RuntimeError` saying so. Sensor PNGs need no OpenGL.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np
from PIL import Image

HEADLESS_GL = ("egl", "osmesa")


def _check_gl() -> None:
    backend = os.environ.get("MUJOCO_GL", "")
    if backend.lower() not in HEADLESS_GL:
        raise RuntimeError(
            f"MUJOCO_GL={backend!r}: set MUJOCO_GL to one of {HEADLESS_GL} before Python starts "
            "(osmesa needs `apt-get install -y libosmesa6`)"
        )


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """`mujoco.Renderer`, or a `RuntimeError` naming the GL problem."""
    _check_gl()
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as err:  # the GL libraries fail in many ways; report them as one
        raise RuntimeError(
            f"mujoco.Renderer failed with MUJOCO_GL={os.environ['MUJOCO_GL']!r}: {err!r}; "
            f"try the other of {HEADLESS_GL}"
        ) from err


def rollout_frames(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    mocap_pos: np.ndarray | None = None,
    height: int = 240,
    width: int = 320,
    camera: str | mujoco.MjvCamera | None = None,
    decorate: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None,
) -> np.ndarray:
    """Render one env's trajectory: qpos (T, nq) [, mocap_pos (T, nmocap, 3)] -> (T, H, W, 3) uint8.

    `model` is the task's C model as placed for the episode (e.g. `env.c_model(object_pos)`);
    qpos comes from `state.data.qpos` of an unbatched rollout. `camera` is a model camera name,
    an `MjvCamera`, or None for a view framing the scene. `decorate(model, data)` may recolour
    geoms per frame (e.g. the lever's light); colours are restored after the call.
    """
    qpos = np.asarray(qpos)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must have shape (T, {model.nq}), got {qpos.shape}")
    if mocap_pos is not None and np.shape(mocap_pos) != (qpos.shape[0], model.nmocap, 3):
        raise ValueError(f"mocap_pos must have shape ({qpos.shape[0]}, {model.nmocap}, 3), got {np.shape(mocap_pos)}")
    if camera is None:
        camera = mujoco.MjvCamera()
        camera.lookat[:] = (0.0, 0.1, 0.08)
        camera.distance, camera.azimuth, camera.elevation = 0.75, 60.0, -30.0
    data = mujoco.MjData(model)
    renderer = make_renderer(model, height, width)
    rgba0 = model.geom_rgba.copy()
    frames = []
    try:
        for t, q in enumerate(qpos):
            data.qpos[:] = q
            if mocap_pos is not None:
                data.mocap_pos[:] = mocap_pos[t]
            mujoco.mj_forward(model, data)
            if decorate is not None:
                decorate(model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(renderer.render().copy())
            model.geom_rgba[:] = rgba0
    finally:
        renderer.close()
    return np.stack(frames)


def save_gif(frames: np.ndarray, path: str | Path, fps: float = 30.0) -> Path:
    """Write frames (T, H, W, 3) uint8 as a looping GIF."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in np.asarray(frames, dtype=np.uint8)]
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return path


def ffmpeg_binary() -> str:
    """The `ffmpeg` on PATH, else the one bundled with imageio-ffmpeg (`pip install
    sacgmm-jax[video]`), else a RuntimeError saying how to get one."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is not None:
        return ffmpeg
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RuntimeError("no MP4 encoder: no `ffmpeg` on PATH and imageio-ffmpeg is not installed "
                           "(pip install 'sacgmm-jax[video]'); or use save_gif") from None
    return imageio_ffmpeg.get_ffmpeg_exe()


def save_mp4(frames: np.ndarray, path: str | Path, fps: float = 30.0) -> Path:
    """Write frames (T, H, W, 3) uint8 as H.264 MP4 through ffmpeg (`ffmpeg_binary`)."""
    ffmpeg = ffmpeg_binary()
    frames = np.asarray(frames, dtype=np.uint8)
    t, h, w, _ = frames.shape
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", str(fps), "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", str(path)]
    subprocess.run(cmd, input=frames.tobytes(), check=True)
    return path


def sensor_to_uint8(image: np.ndarray, scale: int = 4) -> np.ndarray:
    """Sensor image (C, H, W) in [0, 1] -> (H*scale, W', 3) uint8 picture.

    1 channel (depth): grey, near is bright. 3 channels: RGB. Other counts (tactile pads):
    the channels in grey side by side.
    """
    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 3:
        raise ValueError(f"sensor image must have shape (C, H, W), got {image.shape}")
    if not np.all(np.isfinite(image)):
        raise ValueError("sensor image contains NaN or inf")
    image = np.clip(image, 0.0, 1.0)
    if image.shape[0] == 1:
        rgb = np.repeat(1.0 - image, 3, axis=0)
    elif image.shape[0] == 3:
        rgb = image
    else:
        rgb = np.repeat(np.concatenate(list(image), axis=1)[None], 3, axis=0)
    rgb = np.moveaxis(rgb, 0, -1)
    rgb = np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)
    return np.round(255 * rgb).astype(np.uint8)


def save_png(image: np.ndarray, path: str | Path, scale: int = 4) -> Path:
    """Save a sensor image (C, H, W) in [0, 1] as a PNG, enlarged `scale` times."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(sensor_to_uint8(image, scale)).save(path)
    return path


def save_pngs(images: Sequence[np.ndarray], directory: str | Path, prefix: str, scale: int = 4) -> list[Path]:
    """Save several sensor images as `<prefix>_<i>.png`."""
    return [save_png(im, Path(directory) / f"{prefix}_{i}.png", scale) for i, im in enumerate(images)]
