"""Ray-cast tactile image of a held object, one channel per gel pad.

What it measures, and why. A gel pad (DIGIT / GelSight style) that holds an object always
shows the object's imprint, so the raw imprint is never "blank". Such sensors are used with a
*reference frame* taken at grasp time and the difference image as the signal; that is what this
module returns. The imprint is a grid of short `mjx.ray` casts per pad (taxels), each starting
`gel` behind the pad's contact face and pointing inwards, seeing only the object's geom group:
the hit distance is the depth of the object surface in the gel. The image is the positive
part of the indentation change,

    clip((depth_reference - depth - deadband) / scale, 0, 1),

where a miss counts as the far end of the ray: what the pad feels pressed harder than at grasp
time, as a clipped difference frame of a gel sensor shows (where the object recedes the frame
goes dark). Free space (the object sitting in its nominal grasp) gives exact zeros. When the
object is pushed against something, its pose in the grasp changes (see the compliant mount in
`envs/peg.py`) and the image shows where its edges moved and how its faces tilted. Keeping the
sign matters: a shift toward one pad presses that pad and relieves the other, and an edge that
moves out over the pad lights up where one that moves in does not, so contacts on opposite sides
give opposite images (an absolute difference made them look alike). The reference is computed
once from the nominal configuration with C `mj_ray`, which agrees with `mjx.ray` to ~1e-7 m
(far below the deadband).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx


@dataclasses.dataclass(frozen=True)
class TactileSensor:
    """Static description of the taxel rays; `image` is the pure per-state function.

    pad_geoms:   (P,) pad geom ids, one image channel each.
    origins:     (P, H*W, 3) ray origins in each pad's geom frame.
    direction:   (P, 3) inward ray direction in each pad's geom frame.
    reference:   (P, H, W) nominal depth (m) of the object in the gel.
    object_group / exclude_body: which geoms the rays see / which body they ignore.
    """

    pad_geoms: np.ndarray
    origins: np.ndarray
    direction: np.ndarray
    reference: np.ndarray
    object_group: int
    exclude_body: int
    reach: float
    deadband: float
    scale: float

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.reference.shape

    def depth(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
        """Object depth in the gel per taxel (P, H, W), `reach` where nothing is hit."""
        geomgroup = tuple(int(g == self.object_group) for g in range(mujoco.mjNGROUP))
        xpos = d.geom_xpos[self.pad_geoms]      # (P, 3)
        xmat = d.geom_xmat[self.pad_geoms]      # (P, 3, 3)
        pnt = xpos[:, None, :] + jnp.einsum("pij,pnj->pni", xmat, self.origins)
        vec = jnp.broadcast_to(jnp.einsum("pij,pj->pi", xmat, self.direction)[:, None, :], pnt.shape)
        cast = jax.vmap(lambda p, v: mjx.ray(m, d, p, v, geomgroup, True, self.exclude_body)[0])
        dist = cast(pnt.reshape(-1, 3), vec.reshape(-1, 3)).reshape(self.shape)
        return jnp.where((dist < 0) | (dist > self.reach), self.reach, dist)

    def image(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
        """Pressed-harder image (P, H, W) float32 in [0, 1]; zeros where the data is not finite."""
        pressed = self.reference - self.depth(m, d)
        img = jnp.clip((pressed - self.deadband) / self.scale, 0.0, 1.0)
        return jnp.where(jnp.isfinite(img), img, 0.0).astype(jnp.float32)


def make_tactile(
    mj_model: mujoco.MjModel,
    nominal: mujoco.MjData,
    pad_names: tuple[str, ...],
    object_group: int,
    exclude_body: str,
    size: int,
    *,
    gel: float = 0.003,
    deadband: float = 2e-4,
    scale: float = 2e-3,
) -> TactileSensor:
    """Taxel rays over the contact face of each box pad, referenced to `nominal` (forwarded data).

    The contact face is the pad's thin axis side facing the object's geoms in `nominal`;
    taxels form a `size` x `size` grid over the two long axes. `gel` is how far behind the face
    the rays start; they reach 2 `gel`, so the image sees the object from `gel` inside the pad
    to `gel` in front of it.
    """
    if size < 2:
        raise ValueError(f"tactile image size must be >= 2, got {size}")
    exclude = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, exclude_body)
    if exclude < 0:
        raise ValueError(f"unknown body {exclude_body!r} to exclude from the taxel rays")
    objects = np.flatnonzero(mj_model.geom_group == object_group)
    if objects.size == 0:
        raise ValueError(f"no geom in object group {object_group}")
    object_centre = nominal.geom_xpos[objects].mean(axis=0)

    pad_ids, origins, directions = [], [], []
    for name in pad_names:
        gid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, name)
        if gid < 0 or mj_model.geom_type[gid] != mujoco.mjtGeom.mjGEOM_BOX:
            raise ValueError(f"pad {name!r} must name a box geom")
        half = mj_model.geom_size[gid]
        thin = int(np.argmin(half))
        u_ax, v_ax = [a for a in range(3) if a != thin]
        to_object = nominal.geom_xmat[gid].reshape(3, 3).T @ (object_centre - nominal.geom_xpos[gid])
        normal = np.zeros(3)
        normal[thin] = np.sign(to_object[thin]) or 1.0
        # Taxel centres on a regular grid; row index runs from +v to -v so images read top-down.
        u = (np.arange(size) + 0.5) / size * 2 * half[u_ax] - half[u_ax]
        v = half[v_ax] - (np.arange(size) + 0.5) / size * 2 * half[v_ax]
        vv, uu = np.meshgrid(v, u, indexing="ij")
        local = np.zeros((size * size, 3))
        local[:, u_ax], local[:, v_ax] = uu.ravel(), vv.ravel()
        local += normal * (half[thin] - gel)
        pad_ids.append(gid)
        origins.append(local)
        directions.append(normal)

    pad_ids, origins, directions = np.array(pad_ids), np.stack(origins), np.stack(directions)
    reach = 2 * gel
    geomgroup = np.array([g == object_group for g in range(mujoco.mjNGROUP)], dtype=np.uint8)
    reference = np.empty((len(pad_ids), size * size))
    hit = np.zeros(1, dtype=np.int32)
    for p, gid in enumerate(pad_ids):
        xmat = nominal.geom_xmat[gid].reshape(3, 3)
        vec = xmat @ directions[p]
        for i, o in enumerate(origins[p]):
            pnt = nominal.geom_xpos[gid] + xmat @ o
            dist = mujoco.mj_ray(mj_model, nominal, pnt, vec, geomgroup, 1, exclude, hit)
            reference[p, i] = reach if dist < 0 or dist > reach else dist
    return TactileSensor(
        pad_geoms=pad_ids,
        origins=origins.astype(np.float32),
        direction=directions.astype(np.float32),
        reference=reference.reshape(len(pad_ids), size, size).astype(np.float32),
        object_group=object_group,
        exclude_body=exclude,
        reach=reach,
        deadband=deadband,
        scale=scale,
    )
