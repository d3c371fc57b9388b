"""Lever sliding: grasp a lever handle and slide it along its track to the end stop.

Scene `assets/lever.xml`: the handle (a capsule post 50 mm above its base) rides a slide joint
(range 0..60 mm, joint friction and damping so it neither drifts nor follows a light brush).
Reaching `success_slide` is the end stop that "turns the light on" (`decorate_scene` colours the
light geom in renders). The sensor is a static depth camera looking straight down on the lever.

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
from mujoco import mjx

from envs import camera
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

    def validate(self) -> None:
        super().validate()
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
    the static `depth_cam` above the lever."""

    config_class: ClassVar[type[LeverConfig]] = LeverConfig
    behaviour_version: ClassVar[int] = 3   # 3: success needs the accurate grasp (2026-12-24)
    xml_name: ClassVar[str] = "lever.xml"
    image_channels: ClassVar[int] = 1
    camera_name: ClassVar[str] = "depth_cam"
    pad_geoms: ClassVar[tuple[str, str]] = ("pad_l", "pad_r")
    object_base: ClassVar[str] = "lever_base"
    object_joint: ClassVar[str] = "lever"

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

    def render_sensor(self, model: mjx.Model, data: mjx.Data) -> jax.Array:
        return camera.depth_image(self.camera, model, data)

    def decorate_scene(self, mj_model: mujoco.MjModel, mj_data: mujoco.MjData) -> None:
        if mj_data.qpos[self.progress_adr] >= self.success_threshold:
            mj_model.geom("light").rgba = LIGHT_ON
