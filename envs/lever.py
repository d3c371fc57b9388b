"""Lever sliding: grasp a lever handle and slide it along its track to the end stop.

Scene `assets/lever.xml`: the handle (a capsule post 50 mm above its base) rides a slide joint
(range 0..60 mm, joint friction and damping so it neither drifts nor follows a light brush).
Reaching `success_slide` is the end stop that "turns the light on" (`decorate_scene` colours the
light geom in renders). The sensor is a depth camera looking straight down on the lever, fixed in
the world (`camera_mount` "world", the default), or carried by the robot's base ("robot"): the
episode places the robot relative to the *observed* handle, as it places the gripper's start, so
that camera moves with the observation and sees the lever off its usual place in the view by the
observation error itself (BENCHMARKS.md, "The lever's depth camera").

Success is the paper's "grasps the lever accurately and slides it to the end": the episode ends
when the slide reaches `success_slide`, and succeeds only if the grasp reflex has closed and the
handle's grip point then lies within `grip_tolerance` of the TCP across the track (y) and in
height (z). The 40 mm pads and the end stop forgive a sloppy grasp physically (a pad pushing the
post, a grip at the post's tip, a pull past the end), so without this check a schedule of
changes that knows nothing of the target error (lower, wider, further) tolerates the noise
instead of correcting it (BENCHMARKS.md, "The lever needs no information to beat its GMM").
Ending the episode at the end stop keeps a gripper that slides along the clamped post from
being scored once it happens to pass the grip point.
"""
from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import camera
from envs.base import CAMERA_MOUNTS, State
from envs.handle_task import HandleTaskConfig, HandleTaskEnv

LIGHT_ON = (1.0, 0.9, 0.2, 1.0)


@dataclasses.dataclass(frozen=True)
class LeverConfig(HandleTaskConfig):
    """Lever task settings (metres, newtons)."""

    success_slide: float = 0.05      # slide position that counts as "at the end stop"
    lever_friction: float = 2.0      # slide joint frictionloss (N): an ungrasped lever stays put
    lever_damping: float = 5.0       # slide joint damping (N s/m)
    slide_overshoot: float = 0.025   # expert: aim this far past the end stop (the grasp has some play)
    # |grip point - TCP| (y, z) allowed at the end stop: y the post's radius (the pads' centre line
    # through the post), z the upper half of the post; the base skill with the true target stays
    # within 0.5 / 8.4 mm (BENCHMARKS.md, "The lever's accurate grasp")
    grip_tolerance: tuple[float, float] = (0.008, 0.015)
    camera_mount: str = "world"      # "world": the MJCF's camera as placed; "robot": on the robot's base

    def validate(self) -> None:
        super().validate()
        if self.camera_mount not in CAMERA_MOUNTS:
            raise ValueError(f"unknown camera_mount {self.camera_mount!r}; valid: {list(CAMERA_MOUNTS)}")
        if self.success_slide <= 0:
            raise ValueError(f"success_slide must be > 0, got {self.success_slide}")
        if self.lever_friction < 0 or self.lever_damping < 0:
            raise ValueError(
                f"lever_friction and lever_damping must be >= 0, got {self.lever_friction}, {self.lever_damping}"
            )
        if len(self.grip_tolerance) != 2 or min(self.grip_tolerance) <= 0:
            raise ValueError(f"grip_tolerance must be (y, z) with both > 0, got {self.grip_tolerance}")


class LeverEnv(HandleTaskEnv):
    """Obs "image" is (1, H, W) depth, (depth - camera_near) / (camera_far - camera_near), from
    `depth_cam` above the lever: as the MJCF places it, or with `camera_mount` "robot" moved by
    the observed handle's offset from the middle of the placement range."""

    config_class: ClassVar[type[LeverConfig]] = LeverConfig
    behaviour_version: ClassVar[int] = 3   # 3: success needs the accurate grasp (2026-12-24)
    xml_name: ClassVar[str] = "lever.xml"
    image_channels: ClassVar[int] = 1
    camera_name: ClassVar[str] = "depth_cam"
    pad_geoms: ClassVar[tuple[str, str]] = ("pad_l", "pad_r")
    object_base: ClassVar[str] = "lever_base"
    object_joint: ClassVar[str] = "lever"

    def __init__(self, config: LeverConfig | None = None, **overrides):
        super().__init__(config, **overrides)
        cfg = self.config
        middle = np.mean([cfg.object_x_range, cfg.object_y_range, cfg.object_z_range], axis=1)
        base = np.asarray(self.mj_model.body_pos[self._base], np.float32)
        # the handle at the middle of the placement range, where the MJCF's camera looks
        self._camera_handle = np.array([middle[0], middle[1], base[2] + middle[2]], np.float32) + self._handle_from_base

    def _load_model(self) -> mujoco.MjModel:
        m = super()._load_model()
        joint = m.joint("lever")
        travel = float(joint.range[1])
        if not self.config.success_slide < travel:
            raise ValueError(f"success_slide must be < the slide's travel {travel} m, got {self.config.success_slide}")
        m.dof_frictionloss[joint.dofadr] = self.config.lever_friction
        m.dof_damping[joint.dofadr] = self.config.lever_damping
        return m

    @property
    def success_threshold(self) -> float:
        return self.config.success_slide

    def outcome(self, data: mjx.Data, grasped: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The end stop ends the episode, and succeeds only when reached with an accurate grasp
        (`grip_error` within `grip_tolerance`)."""
        reached = self.reached(data)
        accurate = jnp.all(jnp.abs(self.grip_error(data)) <= jnp.asarray(self.config.grip_tolerance))
        return reached & grasped & accurate, reached

    def grip_error(self, data: mjx.Data) -> jax.Array:
        """(2,) the handle's grip point minus the TCP, across the track (y) and in height (z), m."""
        return (data.site_xpos[self._handle] - data.qpos[0:3])[1:3]

    def expert_pull(self, pos: jax.Array, target: jax.Array) -> jax.Array:
        travel = float(self.mj_model.joint("lever").range[1])
        return target + jnp.array([travel + self.config.slide_overshoot, 0.0, 0.0])

    def sensor_image(self, state: State) -> jax.Array:
        if self.config.camera_mount == "robot":
            shift = state.info["target_obs"] - self._camera_handle
            data = state.data.replace(cam_xpos=state.data.cam_xpos.at[self.camera.cam_id].add(shift))
            state = state.replace(data=data)
        return super().sensor_image(state)

    def render_sensor(self, model: mjx.Model, data: mjx.Data) -> jax.Array:
        return camera.depth_image(self.camera, model, data)

    def decorate_scene(self, mj_model: mujoco.MjModel, mj_data: mujoco.MjData) -> None:
        if mj_data.qpos[self.progress_adr] >= self.success_threshold:
            mj_model.geom("light").rgba = LIGHT_ON
