"""In-graph pinhole camera by ray casting: depth and shaded RGB images from `mjx.ray`.

One ray per pixel through the pixel centre of a MuJoCo `<camera>`. Directions have unit
depth along the optical axis (camera frame z = -1), so the distance `mjx.ray` returns is the
planar depth. Everything is pure and jittable; add a batch axis with `vmap` over `mjx.Data`.

Limits inherited from `mjx.ray`: cylinders and alpha-0 geoms are invisible, and the cost is
pixels x geoms (there is no BVH), so pass `geomgroup` to keep only the geoms that matter.
"""
from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

BACKGROUND_RGB = (0.0, 0.0, 0.0)
HIGHEST = jax.lax.Precision.HIGHEST  # full float32, not TF32 (the GPU default): pixel-exact rays


@struct.dataclass
class PinholeCamera:
    """A MuJoCo camera sampled on an H x W pixel grid.

    dirs:      (H, W, 3) ray directions in the camera frame, unit depth (z = -1).
    cam_id:    index of the `<camera>` in the model.
    geomgroup: 6 flags, geom groups the rays see (empty: all groups).
    near, far: depths (m) mapped to 0 and 1 in `depth_image`; misses read as `far`.
    focal:     focal length in pixels (same for rows and columns: square pixels).
    """

    dirs: jax.Array
    cam_id: int = struct.field(pytree_node=False)
    geomgroup: tuple[int, ...] = struct.field(pytree_node=False)
    near: float = struct.field(pytree_node=False)
    far: float = struct.field(pytree_node=False)
    focal: float = struct.field(pytree_node=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.dirs.shape[0], self.dirs.shape[1]


def make_camera(
    model: mujoco.MjModel,
    name: str,
    height: int = 64,
    width: int = 64,
    geomgroup: Sequence[int] = (),
    near: float = 0.0,
    far: float = 1.0,
    fovy: float | None = None,
) -> PinholeCamera:
    """Pixel grid of the model's camera `name` with its vertical `fovy` (degrees; None: the
    model's, as MuJoCo renders it)."""
    names = [model.camera(i).name for i in range(model.ncam)]
    if name not in names:
        raise ValueError(f"unknown camera {name!r}; the model has cameras {names}")
    if height < 1 or width < 1:
        raise ValueError(f"image size must be positive, got height={height}, width={width}")
    if not 0 <= near < far < np.inf:
        raise ValueError(f"need 0 <= near < far < inf, got near={near}, far={far}")
    if len(geomgroup) not in (0, mujoco.mjNGROUP):
        raise ValueError(f"geomgroup needs {mujoco.mjNGROUP} flags or none, got {tuple(geomgroup)}")
    if model.nmat == 0:
        raise ValueError("mjx.ray needs at least one <material> in the model; add e.g. <material name='m'/>")
    if fovy is not None and not 0 < fovy < 180:
        raise ValueError(f"fovy must lie in (0, 180) degrees, got {fovy}")
    cam_id = names.index(name)
    fovy = model.cam_fovy[cam_id] if fovy is None else fovy
    focal = 0.5 * height / np.tan(0.5 * np.deg2rad(fovy))
    cols = (np.arange(width) + 0.5 - 0.5 * width) / focal
    rows = (0.5 * height - np.arange(height) - 0.5) / focal  # row 0 is the top (camera +y)
    x, y = np.meshgrid(cols, rows)
    dirs = np.stack([x, y, -np.ones_like(x)], axis=-1).astype(np.float32)
    return PinholeCamera(
        dirs=jnp.asarray(dirs),
        cam_id=cam_id,
        geomgroup=tuple(int(g) for g in geomgroup),
        near=float(near),
        far=float(far),
        focal=float(focal),
    )


def world_rays(cam: PinholeCamera, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Ray origin (3,) and world-frame directions (H, W, 3) at the camera's current pose."""
    origin = data.cam_xpos[cam.cam_id]
    dirs = jnp.matmul(cam.dirs, data.cam_xmat[cam.cam_id].T, precision=HIGHEST)
    return origin, dirs


def cast(cam: PinholeCamera, model: mjx.Model, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Planar depth (H, W) in metres (misses: `far`) and hit geom ids (H, W) int (misses: -1)."""
    origin, dirs = world_rays(cam, data)
    h, w = cam.shape

    def one(vec):
        return mjx.ray(model, data, origin, vec, geomgroup=cam.geomgroup)

    with jax.default_matmul_precision("highest"):  # mjx.ray's own frame transforms
        dist, geom = jax.vmap(one)(dirs.reshape(h * w, 3))
    dist = jnp.where(geom >= 0, dist, cam.far)
    return dist.reshape(h, w), geom.reshape(h, w)


def depth_image(cam: PinholeCamera, model: mjx.Model, data: mjx.Data) -> jax.Array:
    """(1, H, W) float32 (depth - near) / (far - near) clipped to [0, 1]; 1 is far or empty."""
    dist, _ = cast(cam, model, data)
    return jnp.clip((dist - cam.near) / (cam.far - cam.near), 0.0, 1.0)[None].astype(jnp.float32)


def _local_normal(kind: jax.Array, size: jax.Array, p: jax.Array) -> jax.Array:
    """Outward normal (3,) in the geom frame at surface point p (3,) of a geom of type `kind`."""
    box_axis = jnp.argmax(jnp.abs(p) / jnp.maximum(size, 1e-9))
    box = jnp.zeros(3).at[box_axis].set(jnp.sign(p[box_axis]))
    capsule = p - jnp.array([0.0, 0.0, 1.0]) * jnp.clip(p[2], -size[1], size[1])
    ellipsoid = p / jnp.maximum(size, 1e-9) ** 2
    plane = jnp.array([0.0, 0.0, 1.0])
    g = mujoco.mjtGeom  # int() because comparing a jax array with the enum object is silently False
    return jnp.select(
        [
            kind == int(g.mjGEOM_PLANE),
            kind == int(g.mjGEOM_SPHERE),
            kind == int(g.mjGEOM_CAPSULE),
            kind == int(g.mjGEOM_ELLIPSOID),
            kind == int(g.mjGEOM_BOX),
        ],
        [plane, p, capsule, ellipsoid, box],
        default=jnp.zeros(3),  # meshes: no analytic normal; `rgb_image` then faces the camera
    )


def rgb_image(
    cam: PinholeCamera,
    model: mjx.Model,
    data: mjx.Data,
    light_dir: Sequence[float] = (0.3, 0.5, -1.0),
    ambient: float = 0.35,
) -> jax.Array:
    """(3, H, W) float32 in [0, 1]: geom colours with Lambert shading.

    Light is half a headlight (along each ray) and half a fixed directional light `light_dir`
    (world frame, pointing from the light into the scene). Normals are analytic per geom type.
    """
    dist, geom = cast(cam, model, data)
    origin, dirs = world_rays(cam, data)
    hit = geom >= 0
    g = jnp.maximum(geom, 0)
    points = origin + dirs * dist[..., None]
    xmat = data.geom_xmat[g]  # (H, W, 3, 3)
    local = jnp.einsum("hwji,hwj->hwi", xmat, points - data.geom_xpos[g], precision=HIGHEST)
    kind = jnp.asarray(model.geom_type)[g]
    normal_local = jax.vmap(jax.vmap(_local_normal))(kind, model.geom_size[g], local)
    normal = jnp.einsum("hwij,hwj->hwi", xmat, normal_local, precision=HIGHEST)
    view = dirs / jnp.linalg.norm(dirs, axis=-1, keepdims=True)
    norm = jnp.linalg.norm(normal, axis=-1, keepdims=True)
    normal = jnp.where(norm > 1e-9, normal / jnp.maximum(norm, 1e-9), -view)
    normal = jnp.where(jnp.sum(normal * view, -1, keepdims=True) > 0, -normal, normal)  # face the camera
    light = jnp.asarray(light_dir, dtype=jnp.float32)
    light = light / jnp.linalg.norm(light)
    head = jnp.clip(-jnp.sum(normal * view, -1), 0.0, 1.0)
    sun = jnp.clip(-jnp.matmul(normal, light, precision=HIGHEST), 0.0, 1.0)
    shade = ambient + (1.0 - ambient) * (0.5 * head + 0.5 * sun)
    matid = jnp.asarray(model.geom_matid)[g]
    colour = jnp.where((matid >= 0)[..., None], model.mat_rgba[jnp.maximum(matid, 0), :3], model.geom_rgba[g, :3])
    rgb = jnp.where(hit[..., None], colour * shade[..., None], jnp.asarray(BACKGROUND_RGB))
    return jnp.clip(jnp.moveaxis(rgb, -1, 0), 0.0, 1.0).astype(jnp.float32)


def project(cam: PinholeCamera, data: mjx.Data, point: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pixel (row, col) as floats (2,) and planar depth () of a world point (3,).

    Pixel centres are at integer + 0.5; `floor` gives the index of the pixel that shows it.
    """
    local = jnp.matmul(data.cam_xmat[cam.cam_id].T, point - data.cam_xpos[cam.cam_id], precision=HIGHEST)
    depth = -local[2]
    h, w = cam.shape
    col = 0.5 * w + cam.focal * local[0] / depth
    row = 0.5 * h - cam.focal * local[1] / depth
    return jnp.stack([row, col]), depth
