"""Button press: push a small spring-loaded button in a panel, seen by a wrist depth camera.

A task of its own, written only against the env API documented in `envs/base.py` (and the
ray-cast camera of `envs/camera.py`); train it with

    python train.py --env examples.button.env:make --steps 512 --num-envs 16

Scene `button.xml` (in this folder): a pusher on three slide joints (TCP = the bottom of its
3 mm ball tip at `qpos[0:3]`; velocity servos, so the action is a Cartesian velocity) and a panel
with a 10 mm square cap standing 5 mm proud of it on a sprung slide joint. Success: the cap
pressed `press_depth` (3 mm) deep. The ball presses the cap only within about 7.5 mm of its
centre per axis (cap half-width 5 mm + tip radius 3 mm, less the ball's curvature at the edge);
further out it lands on the panel beside the cap, which stops it before the cap moves. So an
N(0, 1 cm) error of the observed target in x or y misses the button about half the time on each
axis, and one in z that puts the target too high stops the press short.

Placement and start: every episode the panel goes to a random x, y and height (`panel_*_range`);
the target (the cap's top centre) is observed with per-axis noise, and the pusher starts at
`start_offset` (+- `start_jitter`) from the *observed* target, as a robot placed by its
perception would, so nothing but the image tells the error. The sensor is `wrist_cam`, 5 cm
above the TCP looking straight down: its depth image shows the panel and cap where they truly
are relative to the pusher.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import camera
from envs.base import EnvConfig, MjxEnv, State, is_unstable, pose_geoms, world_welded_geoms

CAMERA_GROUPS = (1, 0, 1, 0, 0, 0)   # the table and the panel; not the pusher itself


@dataclasses.dataclass(frozen=True)
class ButtonConfig(EnvConfig):
    """Button task settings (metres)."""

    episode_steps: int = 96             # 3 SAC-GMM windows of 32; the expert presses in ~30 steps
    panel_x_range: tuple[float, float] = (-0.05, 0.05)   # panel x, uniform per episode
    panel_y_range: tuple[float, float] = (-0.05, 0.05)   # panel y, uniform per episode
    panel_z_range: tuple[float, float] = (-0.02, 0.02)   # panel height about the model's, uniform
    start_offset: tuple[float, float, float] = (0.0, 0.0, 0.07)        # TCP start - observed target
    start_jitter: tuple[float, float, float] = (0.015, 0.015, 0.01)    # uniform +- per axis on that
    press_depth: float = 0.003          # cap travel (m) that counts as pressed (full travel 5 mm)
    camera_near: float = 0.02           # depth (m) mapped to 0 in the image
    camera_far: float = 0.25            # depth (m) mapped to 1; also the depth of a miss
    camera_fovy: float = 0.0            # the wrist camera's vertical field of view (deg); 0: the MJCF's
    expert_depth: float = 0.02          # expert: aim this far below the cap's top (it presses through)
    expert_gain: float = 4.0            # expert: P gain (1/s) from position error to velocity, z
    lateral_gain: float = 10.0          # expert: x, y gain, so it is centred long before it touches

    def validate(self) -> None:
        super().validate()
        for name in ("panel_x_range", "panel_y_range", "panel_z_range"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
        for name in ("start_offset", "start_jitter"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"{name} must have 3 entries, got {getattr(self, name)}")
        if min(self.start_jitter) < 0:
            raise ValueError(f"start_jitter must be >= 0 per axis, got {self.start_jitter}")
        if not 0 < self.press_depth < 0.005:
            raise ValueError(f"press_depth must lie in (0, 0.005) m (the cap's travel), got {self.press_depth}")
        if not 0 <= self.camera_near < self.camera_far:
            raise ValueError(f"need 0 <= camera_near < camera_far, got {self.camera_near}, {self.camera_far}")
        if not 0 <= self.camera_fovy < 180:
            raise ValueError(f"camera_fovy must lie in [0, 180) degrees (0: the model's), got {self.camera_fovy}")
        if self.expert_gain <= 0 or self.lateral_gain <= 0:
            raise ValueError(f"expert_gain and lateral_gain must be > 0, got {self.expert_gain}, {self.lateral_gain}")


class ButtonEnv(MjxEnv):
    """Obs: "pose" (3,) TCP, "target" (3,) observed cap top, "image" (1, H, W) wrist depth.

    State.data is the mjx.Data; State.info: "target_true" (3,) the cap's top centre at rest,
    "target_obs" (3,) the observed one, "panel_pos" (3,) the panel's placement, "step" () int32.
    Metrics: "success", "pressed" (the cap's travel, m), "miss" (the TCP's lateral distance from
    the true cap centre, m).
    """

    config_class: ClassVar[type[ButtonConfig]] = ButtonConfig
    xml_name: ClassVar[str] = "button.xml"
    assets: ClassVar[Path] = Path(__file__).resolve().parent
    image_channels: ClassVar[int] = 1
    action_size: ClassVar[int] = 3

    def __init__(self, config: ButtonConfig | None = None, **overrides):
        super().__init__(config, **overrides)
        m = self.mj_model
        self._panel = m.body("panel").id
        self._panel_geoms = world_welded_geoms(m, self._panel)   # posed at reset, for Warp
        self._button_adr = int(m.jnt_qposadr[m.joint("button").id])
        nominal = mujoco.MjData(m)
        mujoco.mj_forward(m, nominal)
        # the cap's top centre in the panel's frame, the button at rest: the true target
        self._target_from_panel = np.asarray(nominal.site("target").xpos - nominal.xpos[self._panel], np.float32)
        self.camera = camera.make_camera(
            m, "wrist_cam", self.config.image_size, self.config.image_size, geomgroup=CAMERA_GROUPS,
            near=self.config.camera_near, far=self.config.camera_far, fovy=self.config.camera_fovy or None,
        )

    # -- env API ----------------------------------------------------------------------------
    def reset(self, key: jax.Array, target_noise: jax.Array | None = None) -> State:
        """A fresh episode: the panel at a random x, y and height, the cap observed with noise of
        std `target_noise` (default the config's) per axis, the pusher started from the observed cap."""
        cfg = self.config
        sigma = cfg.target_noise if target_noise is None else target_noise
        k_place, k_start, k_noise, k_env = jax.random.split(key, 4)
        lo, hi = np.array([cfg.panel_x_range, cfg.panel_y_range, cfg.panel_z_range]).T
        place = jax.random.uniform(k_place, (3,), minval=lo, maxval=hi)   # x, y absolute; z about the model's
        panel_pos = jnp.asarray(self.mj_model.body_pos[self._panel]).at[0:2].set(place[0:2]).at[2].add(place[2])
        target_true = panel_pos + self._target_from_panel
        target_obs = target_true + sigma * jax.random.normal(k_noise, (3,))
        jitter = jnp.asarray(cfg.start_jitter)
        start = target_obs + jnp.asarray(cfg.start_offset) + jax.random.uniform(
            k_start, (3,), minval=-jitter, maxval=jitter)
        model = self.placed_model(panel_pos)
        data = self.make_data(model)
        data = mjx.forward(model, data.replace(qpos=data.qpos.at[0:3].set(start)))
        data = pose_geoms(data, self.mj_model, self._panel_geoms)
        info = {"target_true": target_true, "target_obs": target_obs, "panel_pos": panel_pos,
                "step": jnp.array(0, jnp.int32)}
        state = State(
            data=data,
            obs={},
            reward=jnp.zeros((), jnp.float32),   # float32, as step's: one compile of step
            terminated=jnp.array(False),
            truncated=jnp.array(False),
            metrics=self._metrics(data, info, jnp.array(False)),
            info=info,
            key=k_env,
        )
        return state.replace(obs=self._obs(data, info, self.sensor_image(state)))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step: `action` (3,) Cartesian TCP velocity (m/s), clipped to `max_speed`.

        obs["image"] is carried over, not re-rendered (a render per step would cost more than the
        physics); callers render with `sensor_image` when they look."""
        if action.shape != (3,):
            raise ValueError(f"action must have shape (3,), got {action.shape}")
        cfg = self.config
        action = jnp.clip(jnp.nan_to_num(action), -cfg.max_speed, cfg.max_speed)
        data = self.physics(state.data, action, self.placed_model(state.info["panel_pos"]))
        unstable = is_unstable(data)
        success = (self.pressed(data) >= cfg.press_depth) & ~unstable
        info = {**state.info, "step": state.info["step"] + 1}
        terminated = success | unstable
        truncated = (info["step"] >= cfg.episode_steps) & ~terminated
        return state.replace(
            data=data,
            obs=self._obs(data, info, state.obs["image"]),
            reward=jnp.where(unstable, 0.0, self._reward(data, info, success)),
            terminated=terminated,
            truncated=truncated,
            metrics=self._metrics(data, info, success),
            info=info,
        )

    def sensor_image(self, state: State) -> jax.Array:
        """(1, H, W) float32 in [0, 1]: wrist depth (depth - near) / (far - near); zeros with `sensor=False`."""
        size = self.config.image_size
        if not self.config.sensor:
            return jnp.zeros((1, size, size), jnp.float32)
        image = camera.depth_image(self.camera, self.placed_model(state.info["panel_pos"]), state.data)
        return jnp.clip(jnp.nan_to_num(image, nan=1.0), 0.0, 1.0)

    def expert_action(self, state: State, target: jax.Array) -> jax.Array:
        """Scripted demonstrator (3,): a P controller towards `expert_depth` below `target` (3,),
        stiffer across than down, so the tip is centred before it reaches the cap."""
        cfg = self.config
        pos = state.data.qpos[0:3]
        goal = target - jnp.array([0.0, 0.0, cfg.expert_depth])
        gain = jnp.array([cfg.lateral_gain, cfg.lateral_gain, cfg.expert_gain])
        velocity = gain * (goal - pos)
        # scale the whole vector (not per axis) so the path keeps its direction
        return velocity * jnp.minimum(1.0, cfg.max_speed / jnp.maximum(jnp.max(jnp.abs(velocity)), 1e-9))

    # -- helpers ----------------------------------------------------------------------------
    def placed_model(self, panel_pos: jax.Array) -> mjx.Model:
        """The mjx.Model with the panel at `panel_pos` (3,).

        MJX would leave bodies below a mocap body at their model positions, so the panel is a plain
        world body whose `body_pos` is swapped in; under vmap the model is batched in that only."""
        return self.mjx_model.replace(body_pos=self.mjx_model.body_pos.at[self._panel].set(panel_pos))

    def pressed(self, data: mjx.Data) -> jax.Array:
        """() the cap's travel (m), positive when pressed."""
        return -data.qpos[self._button_adr]

    def _obs(self, data: mjx.Data, info: dict, image: jax.Array) -> dict[str, jax.Array]:
        return {"pose": jnp.nan_to_num(data.qpos[0:3]), "target": info["target_obs"], "image": image}

    def _miss(self, data: mjx.Data, info: dict) -> jax.Array:
        return jnp.linalg.norm(data.qpos[0:2] - info["target_true"][0:2])

    def _reward(self, data: mjx.Data, info: dict, success: jax.Array) -> jax.Array:
        sparse = self.config.success_reward * success
        if self.config.reward == "sparse":
            return sparse.astype(jnp.float32)
        # dense (may use the true state: reward is not observation): reach the cap, then press it
        reach = 1.0 - jnp.tanh(20.0 * jnp.linalg.norm(data.qpos[0:3] - info["target_true"]))
        press = jnp.clip(self.pressed(data) / self.config.press_depth, 0.0, 1.0)
        return jnp.nan_to_num(0.5 * reach + 0.5 * press + sparse).astype(jnp.float32)

    def _metrics(self, data: mjx.Data, info: dict, success: jax.Array) -> dict[str, jax.Array]:
        return {
            "success": success.astype(jnp.float32),
            "pressed": jnp.nan_to_num(self.pressed(data)).astype(jnp.float32),
            "miss": jnp.nan_to_num(self._miss(data, info)).astype(jnp.float32),
        }


def make(config: ButtonConfig | None = None, **overrides) -> ButtonEnv:
    """The button env: `make(target_noise=0.0, sensor=False, ...)`, any `ButtonConfig` field."""
    return ButtonEnv(config, **overrides)


# `envs.model_digest` reads the scene off the factory, so a sweep never takes a run made on an
# edited button.xml for done
make.xml_name = ButtonEnv.xml_name
make.assets = ButtonEnv.assets
