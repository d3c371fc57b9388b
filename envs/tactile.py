"""Tactile images of a held object, GelSight / DIGIT style: pressure and shear per gel pad.

What a gel pad measures, and why. A pad that holds an object always shows its imprint, so gel
sensors are used with a *reference frame* taken at grasp time and the change against it as the
signal. A loaded object moves in the grasp (see the compliant mount in `envs/peg.py`), and the
gel follows it: normal to the pad it is pressed harder or relieved, in the pad's plane it is
dragged along (the shear field that marker-tracking gel sensors measure). Per pad, three
channels, each from physical state only:

- *pressed*: a grid of short `mjx.ray` casts (taxels) from `gel` behind the contact face,
  inwards, seeing only the object's geom group; the hit distance is the object's depth in the
  gel, and the channel is the positive part of its change, clip((ref - depth - deadband) /
  scale, 0, 1), so a shift toward one pad presses that pad and relieves the other, and a tilt of
  the object toward the pad shows as a gradient. Free space reads exactly 0.
- *shear u, v*: where the object touched the gel at grasp time, the in-plane displacement of
  that material point of the object, from the object's pose in the pad's frame against the
  reference pose (the gel sticks to the object), as 0.5 + displacement / (2 shear_scale),
  clipped to [0, 1]. A translation is a uniform field, a pivot about the pad's normal a
  rotational one. Free space reads exactly 0.5.

Why shear: a peg resting on a hole's rim with a lateral error e is pushed up by a force whose
moment arm about the grasp changes with e; the peg pivots in the pads by an angle that follows e
(tens of mrad, `bench/tactile_probe.py`), while the upward push is the same for every jam. A
pivot about the pad normal barely changes the imprint's depth, but it drags the gel around: the
shear field shows both the size and the side of the error, where the depth alone showed only the
side. The reference depths are computed once from the nominal configuration with C `mj_ray`,
which agrees with `mjx.ray` to ~1e-7 m.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

HIGHEST = jax.lax.Precision.HIGHEST  # full float32, not TF32 (the GPU default): a blank image stays blank


@dataclasses.dataclass(frozen=True)
class TactileSensor:
    """Static description of the taxel rays; `image` is the pure per-state function.

    pad_geoms:   (P,) pad geom ids; the image has 3 P channels: P pressed, then (u, v) per pad.
    origins:     (P, H*W, 3) ray origins in each pad's geom frame.
    direction:   (P, 3) inward ray direction in each pad's geom frame.
    axes:        (P, 2, 3) the pad's in-plane (u, v) unit axes in its geom frame (the image's columns, rows).
    reference:   (P, H, W) nominal depth (m) of the object in the gel.
    contact:     (P, H*W, 3) the object's surface point under each taxel at grasp time, in the
                 object body's frame (NaN where the taxel saw no object: no shear there).
    object_group / exclude_body: which geoms the rays see / which body they ignore.
    object_body: the held object's body, whose pose in the pad frame gives the shear.
    """

    pad_geoms: np.ndarray
    origins: np.ndarray
    direction: np.ndarray
    axes: np.ndarray
    reference: np.ndarray
    contact: np.ndarray
    object_group: int
    exclude_body: int
    object_body: int
    reach: float
    deadband: float
    scale: float
    shear_scale: float

    @property
    def shape(self) -> tuple[int, int, int]:
        p, h, w = self.reference.shape
        return (3 * p, h, w)

    @property
    def blank(self) -> np.ndarray:
        """The image of the object in its nominal grasp: 0 pressed, 0.5 shear."""
        p = self.reference.shape[0]
        return np.concatenate([np.zeros(self.reference.shape), np.full((2 * p,) + self.reference.shape[1:], 0.5)]
                              ).astype(np.float32)

    def depth(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
        """Object depth in the gel per taxel (P, H, W), `reach` where nothing is hit."""
        geomgroup = tuple(int(g == self.object_group) for g in range(mujoco.mjNGROUP))
        xpos = d.geom_xpos[self.pad_geoms]      # (P, 3)
        xmat = d.geom_xmat[self.pad_geoms]      # (P, 3, 3)
        pnt = xpos[:, None, :] + jnp.einsum("pij,pnj->pni", xmat, self.origins, precision=HIGHEST)
        vec = jnp.broadcast_to(jnp.einsum("pij,pj->pi", xmat, self.direction, precision=HIGHEST)[:, None, :], pnt.shape)
        cast = jax.vmap(lambda p, v: mjx.ray(m, d, p, v, geomgroup, True, self.exclude_body)[0])
        with jax.default_matmul_precision("highest"):  # mjx.ray's own frame transforms
            dist = cast(pnt.reshape(-1, 3), vec.reshape(-1, 3)).reshape(self.reference.shape)
        return jnp.where((dist < 0) | (dist > self.reach), self.reach, dist)

    def shear(self, d: mjx.Data) -> jax.Array:
        """In-plane displacement (P, 2, H, W) in m of the object points the gel held at grasp time
        (0 where it held none), in each pad's (u, v) axes."""
        p, h, w = self.reference.shape
        pad_r, pad_t = d.geom_xmat[self.pad_geoms], d.geom_xpos[self.pad_geoms]          # (P, 3, 3), (P, 3)
        obj_r, obj_t = d.xmat[self.object_body], d.xpos[self.object_body]
        held = jnp.nan_to_num(self.contact)
        world = obj_t + jnp.einsum("ij,pnj->pni", obj_r, held, precision=HIGHEST)        # (P, N, 3)
        now = jnp.einsum("pji,pnj->pni", pad_r, world - pad_t[:, None, :], precision=HIGHEST)  # pad frame
        ref = self.origins + self.direction[:, None, :] * self.reference.reshape(p, h * w, 1)
        disp = jnp.einsum("pkj,pnj->pkn", self.axes, now - ref, precision=HIGHEST)       # (P, 2, N)
        disp = jnp.where(jnp.isnan(self.contact[:, None, :, 0]), 0.0, disp)
        return disp.reshape(p, 2, h, w)

    def image(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
        """(3 P, H, W) float32 in [0, 1]: P pressed channels, then shear u, v per pad; free space
        reads 0 pressed and 0.5 shear, and so does data that is not finite."""
        pressed = self.reference - self.depth(m, d)
        press = jnp.clip((pressed - self.deadband) / self.scale, 0.0, 1.0)
        press = jnp.where(jnp.isfinite(press), press, 0.0)
        shear = jnp.clip(0.5 + self.shear(d) / (2 * self.shear_scale), 0.0, 1.0)
        shear = jnp.where(jnp.isfinite(shear), shear, 0.5)
        p, h, w = self.reference.shape
        return jnp.concatenate([press, shear.reshape(2 * p, h, w)]).astype(jnp.float32)


def make_tactile(
    mj_model: mujoco.MjModel,
    nominal: mujoco.MjData,
    pad_names: tuple[str, ...],
    object_group: int,
    exclude_body: str,
    size: int,
    *,
    object_body: str,
    gel: float = 0.003,
    deadband: float = 5e-5,
    scale: float = 2e-3,
    shear_scale: float = 5e-3,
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
    body = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, object_body)
    if body < 0:
        raise ValueError(f"unknown object body {object_body!r} for the shear field")
    objects = np.flatnonzero(mj_model.geom_group == object_group)
    if objects.size == 0:
        raise ValueError(f"no geom in object group {object_group}")
    object_centre = nominal.geom_xpos[objects].mean(axis=0)

    pad_ids, origins, directions, axes = [], [], [], []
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
        axes.append(np.eye(3)[[u_ax, v_ax]])

    pad_ids, origins, directions, axes = np.array(pad_ids), np.stack(origins), np.stack(directions), np.stack(axes)
    reach = 2 * gel
    geomgroup = np.array([g == object_group for g in range(mujoco.mjNGROUP)], dtype=np.uint8)
    reference = np.empty((len(pad_ids), size * size))
    contact = np.full((len(pad_ids), size * size, 3), np.nan)
    obj_r, obj_t = nominal.xmat[body].reshape(3, 3), nominal.xpos[body]
    hit = np.zeros(1, dtype=np.int32)
    for p, gid in enumerate(pad_ids):
        xmat = nominal.geom_xmat[gid].reshape(3, 3)
        vec = xmat @ directions[p]
        for i, o in enumerate(origins[p]):
            pnt = nominal.geom_xpos[gid] + xmat @ o
            dist = mujoco.mj_ray(mj_model, nominal, pnt, vec, geomgroup, 1, exclude, hit)
            reference[p, i] = reach if dist < 0 or dist > reach else dist
            if 0 <= dist <= reach:
                contact[p, i] = obj_r.T @ (pnt + dist * vec - obj_t)
    return TactileSensor(
        pad_geoms=pad_ids,
        origins=origins.astype(np.float32),
        direction=directions.astype(np.float32),
        axes=axes.astype(np.float32),
        reference=reference.reshape(len(pad_ids), size, size).astype(np.float32),
        contact=contact.astype(np.float32),
        object_group=object_group,
        exclude_body=exclude,
        object_body=body,
        reach=reach,
        deadband=deadband,
        scale=scale,
        shear_scale=shear_scale,
    )
