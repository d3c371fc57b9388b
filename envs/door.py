"""Door opening: grasp the handle of a spring-loaded hinged door and push it open along its arc.

Scene `assets/door.xml`: a door panel on a hinge (range 0..1.5 rad) with a closing spring
(`stiffness`, `springref` 0) and damping, so a released door swings shut. The door opens away from
the robot (+y), so the demonstrated path runs one way from the start through the handle to the open
door; a pulled door would reverse the approach, which a first-order DS xdot = f(x) cannot represent.
The handle is a short vertical capsule post (a knob) on a standoff. The gripper starts level with
it, its fingers close across the approach, so the post enters the open mouth horizontally (no
descent for a GMM to cut short), and the beam breaks only once the post rests on the stop at the
back of the mouth, so the grasp, and hence the TCP-to-door relation, is the same in demos and in
rollouts. The sensor is an eye-in-hand RGB camera (`wrist_cam`) rendered by ray casting with the
geoms' colours and Lambert shading.

Tolerances: the mouth is only a little wider than the post and the post is short, so the grasp
needs the TCP within about 5 mm of the handle in x and 4 mm in z (`assets/door.xml`); the
1 cm observed-target noise then usually misses it. A missed grasp still pokes a push door open
(a pad's front or the stop pushes the handle), so success is the door open *and* the handle
grasped (`step`).
"""
from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np

from envs import camera
from envs.base import State
from envs.handle_task import HandleTaskConfig, HandleTaskEnv


@dataclasses.dataclass(frozen=True)
class DoorConfig(HandleTaskConfig):
    """Door task settings (metres, radians, N m)."""

    object_x_range: tuple[float, float] = (-0.10, 0.0)
    object_y_range: tuple[float, float] = (0.15, 0.25)
    start_offset: tuple[float, float, float] = (-0.02, -0.19, -0.01)  # about level with the handle
    camera_near: float = 0.0
    camera_far: float = 0.6
    success_angle: float = 0.6       # hinge angle (rad) that counts as open
    door_stiffness: float = 0.25     # closing spring (N m / rad) towards angle 0
    door_damping: float = 0.13       # hinge damping (N m s / rad)
    arc_lead: float = 0.35           # expert: aim this far (rad) ahead along the door's arc
    approach_height: float = 0.0     # unused: the door's expert enters the handle horizontally (expert_action)
    grip_close: float = 0.01         # finger travel to fully closed (the mouth is 2 cm wide)
    seat_depth: float = 0.01         # expert: aim this far (m) beyond the handle so the post seats on the stop
    lateral_gain: float = 10.0       # expert: x and z gain over expert_gain, so it lines up long before the pads

    def validate(self) -> None:
        super().validate()
        if not 0 < self.success_angle < 1.5:
            raise ValueError(f"success_angle must be in (0, 1.5) rad, got {self.success_angle}")
        if self.door_stiffness < 0 or self.door_damping < 0:
            raise ValueError(
                f"door_stiffness and door_damping must be >= 0, got {self.door_stiffness}, {self.door_damping}"
            )
        if self.seat_depth < 0:
            raise ValueError(f"seat_depth must be >= 0, got {self.seat_depth}")
        if self.lateral_gain < 1:
            raise ValueError(f"lateral_gain must be >= 1, got {self.lateral_gain}")


class DoorEnv(HandleTaskEnv):
    """Obs "image" is (3, H, W) RGB from the gripper's `wrist_cam`."""

    config_class: ClassVar[type[DoorConfig]] = DoorConfig
    xml_name: ClassVar[str] = "door.xml"
    image_channels: ClassVar[int] = 3
    camera_name: ClassVar[str] = "wrist_cam"
    pad_geoms: ClassVar[tuple[str, str]] = ("pad_l", "pad_r")
    object_base: ClassVar[str] = "door_base"
    object_joint: ClassVar[str] = "hinge"

    def _load_model(self) -> mujoco.MjModel:
        m = super()._load_model()
        hinge = m.joint("hinge")
        m.jnt_stiffness[hinge.id] = self.config.door_stiffness
        m.dof_damping[hinge.dofadr] = self.config.door_damping
        return m

    @property
    def success_threshold(self) -> float:
        return self.config.success_angle

    @property
    def hinge_from_handle(self) -> np.ndarray:
        """(2,) xy of the hinge axis relative to the closed door's handle grasp point (door geometry)."""
        m = self.mj_model  # both positions are in the door body's frame, which is not rotated
        return (m.jnt_pos[m.joint("hinge").id] - m.site_pos[m.site("handle").id])[0:2]

    def outcome(self, data: mjx.Data, grasped: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Only a door opened by its grasped handle succeeds (and ends the episode).

        A push door also swings open when a pad's front or the stop merely pokes the handle (a
        near miss of the mouth): that would make the task blind to the aim, so it does not count.
        """
        success = self.reached(data) & grasped
        return success, success

    def expert_action(self, state: State, target: jax.Array) -> jax.Array:
        """Straight in: line up in x and z faster than closing in along y, then follow the arc.

        The mouth is only a little wider than the post, so a diagonal approach would put a pad's
        front on the post. The beam breaks only once the post rests on the stop, which a P
        controller aimed at the post itself would reach only asymptotically: aim through it.
        """
        cfg = self.config
        pos = state.data.qpos[0:3]
        seat = target + jnp.array([0.0, cfg.seat_depth, 0.0])
        pull = state.info["grasped"]
        goal = jnp.where(pull, self.expert_pull(pos, target), seat)
        gain = cfg.expert_gain * jnp.where(pull, jnp.ones(3), jnp.array([cfg.lateral_gain, 1.0, cfg.lateral_gain]))
        velocity = gain * (goal - pos)
        return velocity * jnp.minimum(1.0, cfg.max_speed / jnp.maximum(jnp.max(jnp.abs(velocity)), 1e-9))

    def expert_pull(self, pos: jax.Array, target: jax.Array) -> jax.Array:
        # follow the arc the handle would take around the hinge estimated from the target
        offset = jnp.asarray(self.hinge_from_handle)
        hinge = target[0:2] - jnp.array([0.0, self.config.seat_depth]) + offset
        radius = jnp.linalg.norm(offset)
        rel = pos[0:2] - hinge
        angle = jnp.arctan2(rel[1], rel[0])
        opened = angle - jnp.arctan2(-offset[1], -offset[0])  # the hinge axis is +z
        lead = jnp.where(opened < self.config.success_angle + 0.1, self.config.arc_lead, 0.0)
        goal = hinge + radius * jnp.array([jnp.cos(angle + lead), jnp.sin(angle + lead)])
        return jnp.concatenate([goal, target[2:3]])

    def render_sensor(self, model: mjx.Model, data: mjx.Data) -> jax.Array:
        return camera.rgb_image(self.camera, model, data)
