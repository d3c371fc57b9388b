"""Shared machinery of the lever and door tasks: a floating gripper grasps a handle and moves it.

Both scenes have a gripper on three slide joints (TCP at `qpos[0:3]`, velocity actuators so the
action is a Cartesian velocity) with two pad fingers, and an articulated object placed at random
every episode. The task's progress is one joint of that object.

Placement: the object's base goes to a random x, y and height every episode, its handle is
observed with noise, and the gripper starts at `start_offset` (+ `start_jitter`) from the
*observed* handle, as a robot placed by its perception would, so its start says nothing about
the observation error. MJX overwrites a mocap body's pose after its kinematic tree pass, so bodies *below* a
mocap body stay at their model positions (C MuJoCo moves them). The object's root is therefore a
plain world body whose `body_pos` is swapped into the `mjx.Model` that steps each env
(`placed_model`); under `vmap` that model is batched in `body_pos` only. The geoms welded to
that root are posed once more after the reset's forward pass (`envs.base.pose_geoms`), which
the Warp implementation needs.

Grasp reflex: the fingers are not part of the action. A beam-break sensor (one `mjx.ray` from one
pad's centre to the other's that sees only the handle's geom group) closes both fingers once the
handle is between the pads, and they stay closed for the rest of the episode. It reads physical
state only, never the true target.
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
from envs.base import EnvConfig, MjxEnv, State, is_unstable, pose_geoms, world_welded_geoms

GRASP_GROUP = (0, 0, 0, 1, 0, 0)  # the beam sees geom group 3 only: the handle
SCENE_GROUPS = (1, 1, 1, 1, 0, 0)


@dataclasses.dataclass(frozen=True)
class HandleTaskConfig(EnvConfig):
    """Placement, gripper start and sensor settings common to the handle tasks (metres)."""

    object_x_range: tuple[float, float] = (-0.05, 0.05)   # object base x, uniform per episode
    object_y_range: tuple[float, float] = (0.10, 0.20)    # object base y, uniform per episode
    object_z_range: tuple[float, float] = (-0.02, 0.02)   # object base height about the model's, uniform
    start_offset: tuple[float, float, float] = (0.03, -0.23, 0.065)  # gripper start - observed handle
    start_jitter: tuple[float, float, float] = (0.05, 0.05, 0.03)    # uniform +- per axis on that
    grip_close: float = 0.025           # finger position target after the beam breaks (full close)
    image_every: int = 0                # step re-renders the image every k steps; 0: never (use `with_image`)
    camera_near: float = 0.2            # depth (m) mapped to 0 in a depth image
    camera_far: float = 0.8             # depth (m) mapped to 1; also the depth of a miss
    camera_fovy: float = 0.0            # the sensor camera's vertical field of view (deg); 0: the MJCF's
    approach_height: float = 0.06       # expert: hover this far above the target before descending
    expert_gain: float = 5.0            # expert: P gain (1/s) from position error to velocity

    def validate(self) -> None:
        super().validate()
        for name in ("object_x_range", "object_y_range", "object_z_range"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
        for name in ("start_offset", "start_jitter"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"{name} must have 3 entries, got {getattr(self, name)}")
        if min(self.start_jitter) < 0:
            raise ValueError(f"start_jitter must be >= 0 per axis, got {self.start_jitter}")
        if not 0 <= self.camera_near < self.camera_far:
            raise ValueError(f"need 0 <= camera_near < camera_far, got {self.camera_near}, {self.camera_far}")
        if not 0 <= self.camera_fovy < 180:
            raise ValueError(f"camera_fovy must lie in [0, 180) degrees (0: the model's), got {self.camera_fovy}")


class HandleTaskEnv(MjxEnv):
    """Base of `LeverEnv` and `DoorEnv`. Subclasses name their model parts and define progress.

    State.info: "target_true" (3,) handle grasp point at reset, "target_obs" (3,) observed target,
    "object_pos" (3,) the object base's placement, "grasped" () bool (the latched grasp reflex),
    "step" () int32.
    """

    config_class: ClassVar[type[HandleTaskConfig]] = HandleTaskConfig
    behaviour_version: ClassVar[int] = 2   # 2: the placement in x, y, z and the state of 2026-12-18
    camera_name: ClassVar[str] = ""
    pad_geoms: ClassVar[tuple[str, str]] = ("", "")
    handle_site: ClassVar[str] = "handle"
    object_base: ClassVar[str] = ""    # the object's root body, a child of the world
    object_joint: ClassVar[str] = ""   # progress joint

    def __init__(self, config: HandleTaskConfig | None = None, **overrides):
        super().__init__(config, **overrides)
        m = self.mj_model
        self._pads = tuple(self._id(mujoco.mjtObj.mjOBJ_GEOM, n) for n in self.pad_geoms)
        self._handle = self._id(mujoco.mjtObj.mjOBJ_SITE, self.handle_site)
        self._base = self._id(mujoco.mjtObj.mjOBJ_BODY, self.object_base)
        if m.body_parentid[self._base] != 0 or m.body_mocapid[self._base] >= 0:
            raise ValueError(f"{self.object_base!r} must be a non-mocap child of the world body")
        self._base_geoms = world_welded_geoms(m, self._base)
        joint = self._id(mujoco.mjtObj.mjOBJ_JOINT, self.object_joint)
        self.progress_adr = int(m.jnt_qposadr[joint])
        nominal = mujoco.MjData(m)
        mujoco.mj_forward(m, nominal)
        # The handle in the (unrotated) base's frame with the task joint at rest: the true target.
        self._handle_from_base = np.asarray(nominal.site_xpos[self._handle] - nominal.xpos[self._base], np.float32)
        self.camera = camera.make_camera(
            m, self.camera_name, self.config.image_size, self.config.image_size,
            geomgroup=SCENE_GROUPS, near=self.config.camera_near, far=self.config.camera_far,
            fovy=self.config.camera_fovy or None,
        )

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(self.mj_model, kind, name)
        if i < 0:
            raise ValueError(f"{self.xml_name} has no {kind.name} named {name!r}")
        return i

    # -- task hooks -------------------------------------------------------------------------
    @property
    def success_threshold(self) -> float:
        """Progress (joint position) at and beyond which the episode succeeds."""
        raise NotImplementedError

    def reached(self, data: mjx.Data) -> jax.Array:
        """() bool: the progress joint at or past `success_threshold`."""
        return self.progress(data) >= self.success_threshold

    def outcome(self, data: mjx.Data, grasped: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(success, ends) () bool of a stable step: by default `reached` both succeeds and ends
        the episode."""
        reached = self.reached(data)
        return reached, reached

    def expert_pull(self, pos: jax.Array, target: jax.Array) -> jax.Array:
        """Expert's goal position (3,) once the handle is grasped, from TCP pos (3,) and target (3,)."""
        raise NotImplementedError

    def render_sensor(self, model: mjx.Model, data: mjx.Data) -> jax.Array:
        """(C, H, W) float32 camera image of `data`."""
        raise NotImplementedError

    # -- env API ----------------------------------------------------------------------------
    def reset(self, key: jax.Array, target_noise: jax.Array | None = None) -> State:
        """A fresh episode: the object at a random place and height, its handle observed with
        noise, and the gripper started relative to the *observed* handle, as a robot placed by its
        perception would be, so the start pose says nothing about the observation error."""
        cfg = self.config
        sigma = cfg.target_noise if target_noise is None else target_noise
        k_obj, k_grip, k_noise, k_env = jax.random.split(key, 4)
        lo, hi = np.array([cfg.object_x_range, cfg.object_y_range, cfg.object_z_range]).T
        place = jax.random.uniform(k_obj, (3,), minval=lo, maxval=hi)   # x, y absolute; z about the model's
        object_pos = jnp.asarray(self.mj_model.body_pos[self._base]).at[0:2].set(place[0:2]).at[2].add(place[2])
        target_true = object_pos + self._handle_from_base
        target_obs = target_true + sigma * jax.random.normal(k_noise, (3,))
        jitter = jnp.asarray(cfg.start_jitter)
        grip = target_obs + jnp.asarray(cfg.start_offset) + jax.random.uniform(k_grip, (3,), minval=-jitter, maxval=jitter)
        model = self.placed_model(object_pos)
        data = self.make_data(model)
        data = mjx.forward(model, data.replace(qpos=data.qpos.at[0:3].set(grip)))
        data = self.pose_base_geoms(data)
        info = {
            "target_true": target_true,
            "target_obs": target_obs,
            "object_pos": object_pos,
            "grasped": jnp.array(False),
            "step": jnp.array(0, jnp.int32),
        }
        state = State(
            data=data,
            obs={},
            reward=jnp.zeros((), jnp.float32),  # not weakly typed, as step's: one compile of step
            terminated=jnp.array(False),
            truncated=jnp.array(False),
            metrics=self._metrics(data, info["grasped"], jnp.array(False)),
            info=info,
            key=k_env,
        )
        return state.replace(obs=self._obs(data, info, self.sensor_image(state)))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step: `action` (3,) Cartesian TCP velocity (m/s), clipped to `max_speed`."""
        if action.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {action.shape}")
        cfg = self.config
        action = jnp.clip(jnp.nan_to_num(action), -cfg.max_speed, cfg.max_speed)
        model = self.placed_model(state.info["object_pos"])
        grasped = state.info["grasped"] | self.beam_broken(state.data)
        fingers = jnp.where(grasped, cfg.grip_close, 0.0)
        data = self.physics(state.data, jnp.concatenate([action, jnp.stack([fingers, fingers])]), model)
        unstable = is_unstable(data)
        success, ends = self.outcome(data, grasped)
        success = success & ~unstable
        info = {**state.info, "grasped": grasped, "step": state.info["step"] + 1}
        terminated = ends | unstable
        truncated = (info["step"] >= cfg.episode_steps) & ~terminated
        state = state.replace(
            data=data,
            obs=self._obs(data, info, state.obs["image"]),
            reward=jnp.where(unstable, 0.0, self._reward(data, info, success)),
            terminated=terminated,
            truncated=truncated,
            metrics=self._metrics(data, grasped, success),
            info=info,
        )
        if cfg.image_every > 0:
            # under vmap this cond becomes a select that renders every step; batched callers
            # that want the saving keep image_every=0 and call `with_image` every N steps
            state = jax.lax.cond(info["step"] % cfg.image_every == 0, self.with_image, lambda s: s, state)
        return state

    def placed_model(self, object_pos: jax.Array) -> mjx.Model:
        """The mjx.Model with the object's base at `object_pos` (3,)."""
        return self.mjx_model.replace(body_pos=self.mjx_model.body_pos.at[self._base].set(object_pos))

    def pose_base_geoms(self, data: mjx.Data) -> mjx.Data:
        """`data` with the geoms welded to the object's base posed from the base's pose in `data`
        (`envs.base.pose_geoms`; call after a forward or kinematics pass of a placed model)."""
        return pose_geoms(data, self.mj_model, self._base_geoms)

    def c_model(self, object_pos: np.ndarray) -> mujoco.MjModel:
        """A fresh C MjModel of this task with the object's base at `object_pos` (3,)."""
        m = self._load_model()
        m.opt.timestep = self.config.sim_dt
        m.body_pos[self._base] = np.asarray(object_pos)
        return m

    def with_image(self, state: State) -> State:
        """`state` with `obs["image"]` rendered from its current physics."""
        return state.replace(obs={**state.obs, "image": self.sensor_image(state)})

    def sensor_image(self, state: State) -> jax.Array:
        """(C, H, W) float32 in [0, 1] rendered from `state.data`; zeros with `sensor=False`."""
        size = self.config.image_size
        if not self.config.sensor:
            return jnp.zeros((self.image_channels, size, size), jnp.float32)
        model = self.placed_model(state.info["object_pos"])
        return jnp.clip(jnp.nan_to_num(self.render_sensor(model, state.data), nan=1.0), 0.0, 1.0)

    def beam_broken(self, data: mjx.Data) -> jax.Array:
        """() bool: the handle cuts the line between the two pad centres."""
        a, b = data.geom_xpos[self._pads[0]], data.geom_xpos[self._pads[1]]
        dist, geom = mjx.ray(self.mjx_model, data, a, b - a, geomgroup=GRASP_GROUP)
        return (geom >= 0) & (dist < 1.0)

    def progress(self, data: mjx.Data) -> jax.Array:
        """() the task joint's position (slide metres or hinge radians)."""
        return data.qpos[self.progress_adr]

    def expert_action(self, state: State, target: jax.Array) -> jax.Array:
        """Scripted teleoperator (3,): hover above `target`, descend onto it, then pull.

        Stateless: the phase follows from the TCP position and the latched grasp flag.
        """
        cfg = self.config
        pos = state.data.qpos[0:3]
        above = target + jnp.array([0.0, 0.0, cfg.approach_height])
        aligned = jnp.linalg.norm((target - pos)[0:2]) < 0.004
        approach = jnp.where(aligned, target, above)
        # the beam may break at the handle's tip: keep descending to the target before pulling
        pull = state.info["grasped"] & (pos[2] < target[2] + 0.005)
        goal = jnp.where(pull, self.expert_pull(pos, target), approach)
        velocity = cfg.expert_gain * (goal - pos)
        # scale the whole vector (not per axis) so the path keeps its direction
        return velocity * jnp.minimum(1.0, cfg.max_speed / jnp.maximum(jnp.max(jnp.abs(velocity)), 1e-9))

    # -- helpers ----------------------------------------------------------------------------
    def _obs(self, data: mjx.Data, info: dict, image: jax.Array) -> dict[str, jax.Array]:
        return {"pose": jnp.nan_to_num(data.qpos[0:3]), "target": info["target_obs"], "image": image}

    def _handle_dist(self, data: mjx.Data) -> jax.Array:
        return jnp.linalg.norm(data.site_xpos[self._handle] - data.qpos[0:3])

    def _reward(self, data: mjx.Data, info: dict, success: jax.Array) -> jax.Array:
        sparse = self.config.success_reward * success
        if self.config.reward == "sparse":
            return sparse.astype(jnp.float32)
        # dense (may use the true state: reward is not observation): reach, grasp, then progress
        reach = 1.0 - jnp.tanh(10.0 * self._handle_dist(data))
        frac = jnp.clip(self.progress(data) / self.success_threshold, 0.0, 1.0)
        dense = 0.25 * reach + 0.25 * info["grasped"] + 0.5 * frac + sparse
        return jnp.nan_to_num(dense).astype(jnp.float32)

    def _metrics(self, data: mjx.Data, grasped: jax.Array, success: jax.Array) -> dict[str, jax.Array]:
        return {
            "success": success.astype(jnp.float32),
            "grasped": grasped.astype(jnp.float32),
            "progress": jnp.nan_to_num(self.progress(data)).astype(jnp.float32),
            "handle_dist": jnp.nan_to_num(self._handle_dist(data)).astype(jnp.float32),
        }

    def decorate_scene(self, mj_model: mujoco.MjModel, mj_data: mujoco.MjData) -> None:
        """Per-frame render-only recolouring for `envs.render.rollout_frames` (default: none)."""
