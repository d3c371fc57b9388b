"""Peg insertion with a tactile gripper (SAC-GMM's peg task) in MJX.

Scene (`assets/peg.xml`): a floating gripper on three slide joints (gravity compensated,
velocity actuators with force limits, so ctrl is the commanded Cartesian velocity and pushing
into the board jams instead of teleporting) holds a 50 mm square box peg between two gel pads.
The board, a mocap body moved to a random place and height each episode, has a square hole 2 `clearance`
wider than the peg, built from four boxes, with `rim_radius` capsule beads along the hole's
edges (a rounded rim: a peg edge landing on the inner half of a bead is pushed toward the
hole, one landing further out jams). Only explicit peg-board pairs collide (24 contact slots).
The board's top slopes down toward the hole by `board_slope` (a shallow funnel around the hole,
as part nests and countersunk fixture plates have): each box is tilted about the hole's edge, so
a peg pressed onto the board beyond the rim lies along the slope and tilts in its compliant
grasp toward whichever side of the hole it landed on, where on a flat board it rests level and
the pads feel the same wherever it is (BENCHMARKS.md, "The peg's tactile image"). The rim and
the hole's opening are those of the flat board; below the rim the hole widens with the tilt.

Grasp model. The peg hangs from the gripper on a 6-DoF spring-damper mount at the grasp point
(4000 N/m; 0.5 N m/rad about the horizontal axes, where a gel grasp lets a peg pivot, 8 N m/rad
about the vertical; overdamped). This stands for the compliance of the gel pads and the
grasp: loads on the peg displace and tilt it in the hand, and it springs back when unloaded (a
friction grasp creeps under MuJoCo's soft friction: BENCHMARKS.md, "The peg's grasp"). If the
load pushes the peg out of its nominal grasp by more than `lost_shift` or `lost_tilt` (where a
real grasp would let go), the episode fails ("lost"). The velocity actuators cap the push at
15 N, which deflects the mount ~4 mm, so a jam alone does not lose the peg.

Observations: "pose" the nominal peg-tip position (gripper position + fixed grasp offset, i.e.
proprioception; the true tip moves with the mount), "target" the hole centre at the rim crest
plus N(0, target_noise) per axis drawn at reset, "image" the (6, S, S) tactile image of
`envs.tactile` (pressed per pad, then gel shear u, v per pad). The peg starts above the
*observed* hole, as a robot placed by its perception would. `step` refreshes the image every `image_every` steps (0: never; the caller
uses `sensor_image` / `with_image`, as SAC-GMM needs one frame every N = 32 steps).

Success: the true peg tip at least `success_depth` below the rim crest, inside the hole.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import expert, tactile
from envs.base import ASSETS, EnvConfig, MjxEnv, State, is_unstable

_PEG_HALF_WIDTH = 0.025
_BOARD_HALF_WIDTH = 0.1
_BOARD_THICKNESS = 0.04
_PEG_GROUP = 3


def _check_vector(name: str, x: jax.Array) -> None:
    if jnp.shape(x) != (3,):
        raise ValueError(f"{name} must have shape (3,) per env (vmap for batches), got {jnp.shape(x)}")


@dataclasses.dataclass(frozen=True)
class PegConfig(EnvConfig):
    """Peg task settings (lengths in m, angles in rad)."""

    clearance: float = 0.003            # hole half width minus peg half width (paper: 3 mm a side)
    rim_radius: float = 0.003           # radius of the rounded rim beads (see bench/peg_calibration.py)
    board_slope: float = 0.15           # the board's top falls toward the hole at this angle (rad)
    success_depth: float = 0.02         # peg tip below the rim crest that counts as inserted
    board_range: float = 0.05           # board centre xy uniform in [-r, r]^2
    board_height_range: float = 0.02    # board (rim crest) height uniform in +-r about the model's
    start_range: float = 0.05           # start tip xy: observed hole + uniform [-r, r]^2
    start_height: tuple[float, float] = (0.06, 0.10)  # start tip height above the observed rim crest
    lost_shift: float = 0.008           # mount displacement that counts as losing the peg
    lost_tilt: float = 0.2              # mount rotation that counts as losing the peg
    image_every: int = 0                # step refreshes the image every k steps; 0 = never (under
                                        # vmap the refresh runs every step, as lax.cond becomes select)
    tactile_deadband: float = 5e-5      # depth change below this reads 0 (m)
    tactile_scale: float = 2e-3         # depth change that reads 1 (m), above the deadband
    tactile_shear_scale: float = 5e-3   # in-plane gel displacement that reads 0 or 1 (m); 0.5 is none
    expert_hover: float = 0.03          # expert aligns this high above the target
    expert_depth: float = 0.03          # expert aims this far below the rim crest
    expert_align_tol: float = 0.002     # expert descends once this close in xy
    expert_gain: float = 5.0            # expert proportional gain (1/s)

    def validate(self) -> None:
        super().validate()
        positive = ("clearance", "rim_radius", "success_depth", "lost_shift", "lost_tilt", "tactile_scale",
                "tactile_shear_scale")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.success_depth < _BOARD_THICKNESS:
            raise ValueError(f"success_depth must be in (0, {_BOARD_THICKNESS}), got {self.success_depth}")
        if self.board_range < 0 or self.start_range < 0 or self.board_height_range < 0:
            raise ValueError(f"board_range, board_height_range and start_range must be >= 0, got "
                             f"{self.board_range}, {self.board_height_range}, {self.start_range}")
        lo, hi = self.start_height
        if not 0 < lo <= hi:
            raise ValueError(f"start_height must be (lo, hi) with 0 < lo <= hi, got {self.start_height}")
        if not 0 <= self.board_slope <= 0.3:   # steeper, the funnel guides the peg in without the sensor
            raise ValueError(f"board_slope must be in [0, 0.3] rad, got {self.board_slope}")
        if self.image_every < 0:
            raise ValueError(f"image_every must be >= 0, got {self.image_every}")
        if self.tactile_deadband < 0:
            raise ValueError(f"tactile_deadband must be >= 0, got {self.tactile_deadband}")


class PegEnv(MjxEnv):
    """`reset(key) -> State`, `step(state, action (3,)) -> State`, pure; vmap for batches."""

    config_class = PegConfig
    xml_name = "peg.xml"
    behaviour_version = 3   # 3: the board's top slopes toward the hole (2026-12-25)
    image_channels = 6   # pressed per pad, then shear (u, v) per pad (envs.tactile)

    def __init__(self, config: PegConfig | None = None, **overrides):
        super().__init__(config, **overrides)
        m = self.mj_model
        # Static ids and offsets, also used by C-MuJoCo rollouts of the same task.
        self.peg_body = m.body("peg").id
        peg_geom = m.geom("peg")
        # Peg tip in the gripper / peg-body frame (the mount's rest pose is the identity).
        self.tip_offset = np.array([0.0, 0.0, peg_geom.pos[2] - peg_geom.size[2]], np.float32)
        self.crest_z = float(m.body("board").pos[2])
        self.mount_qpos = np.array([m.joint(n).qposadr[0] for n in ("mx", "my", "mz", "rx", "ry", "rz")])
        nominal = mujoco.MjData(m)
        mujoco.mj_forward(m, nominal)
        self.sensor = tactile.make_tactile(
            m, nominal, ("pad_p", "pad_n"), _PEG_GROUP, "gripper", self.config.image_size, object_body="peg",
            deadband=self.config.tactile_deadband, scale=self.config.tactile_scale,
            shear_scale=self.config.tactile_shear_scale,
        )

    def _load_model(self) -> mujoco.MjModel:
        """The XML with the hole and rim rebuilt from the config's clearance, rim radius and board slope."""
        spec = mujoco.MjSpec.from_file(str(ASSETS / self.xml_name))
        h = _PEG_HALF_WIDTH + self.config.clearance
        r = self.config.rim_radius
        w, t = _BOARD_HALF_WIDTH, _BOARD_THICKNESS
        if not h + 2 * r < w:
            raise ValueError(
                f"hole half width {h} + 2 rim_radius {r} must stay inside the board half width {w}"
            )
        half, wall_hz = (w - h) / 2, (t - r) / 2
        for sign, axis in ((1, "x"), (-1, "x"), (1, "y"), (-1, "y")):
            tag = ("p" if sign > 0 else "n") + axis
            wall, rim = spec.geom(f"wall_{tag}"), spec.geom(f"rim_{tag}")
            off = sign * (h + r)
            # Each box turns about its top edge at the hole (kept at (sign h, -r) in the plane
            # across that edge), so that its top rises away from the hole by board_slope.
            turn = -sign * self.config.board_slope
            u, z = -sign * half, wall_hz      # that edge in the box's frame (across, up)
            cu = sign * h - (u * np.cos(turn) + z * np.sin(turn))
            cz = -r - (-u * np.sin(turn) + z * np.cos(turn))
            if axis == "x":   # about y
                wall.pos, wall.size = [cu, 0, cz], [half, w, wall_hz]
                wall.quat = [np.cos(turn / 2), 0, np.sin(turn / 2), 0]
                rim.fromto = [off, -h, -r, off, h, -r]
            else:             # about x, whose turn of (y, z) has the opposite sign
                wall.pos, wall.size = [0, cu, cz], [h, half, wall_hz]
                wall.quat = [np.cos(turn / 2), -np.sin(turn / 2), 0, 0]
                rim.fromto = [-h, off, -r, h, off, -r]
            rim.size = [r, 0, 0]
        return spec.compile()

    def _tip_true(self, data: mjx.Data) -> jax.Array:
        """True peg-tip position (3,), which moves with the mount."""
        return data.xpos[self.peg_body] + jnp.matmul(data.xmat[self.peg_body], self.tip_offset, precision=jax.lax.Precision.HIGHEST)

    def _pose(self, data: mjx.Data) -> jax.Array:
        return data.qpos[:3] + self.tip_offset

    def sensor_image(self, state: State) -> jax.Array:
        """Tactile image (2, S, S) for the state's data; zeros with `sensor=False`."""
        if not self.config.sensor:
            return jnp.zeros(self.sensor.shape, jnp.float32)
        return self.sensor.image(self.mjx_model, state.data)

    def with_image(self, state: State) -> State:
        """The state with obs["image"] recomputed."""
        return state.replace(obs={**state.obs, "image": self.sensor_image(state)})

    def reset(self, key: jax.Array, target_noise: jax.Array | None = None) -> State:
        """A fresh episode: the board at a random place and height, the hole observed with noise,
        and the peg started relative to the *observed* hole, as a robot placed by its perception
        would be, so the start pose says nothing about the observation error."""
        cfg = self.config
        sigma = cfg.target_noise if target_noise is None else target_noise
        key, k_board, k_start, k_height, k_noise = jax.random.split(key, 5)
        lo = jnp.array([-cfg.board_range, -cfg.board_range, self.crest_z - cfg.board_height_range])
        hi = jnp.array([cfg.board_range, cfg.board_range, self.crest_z + cfg.board_height_range])
        target = jax.random.uniform(k_board, (3,), minval=lo, maxval=hi)
        observed = target + sigma * jax.random.normal(k_noise, (3,))
        tip_xy = observed[:2] + jax.random.uniform(k_start, (2,), minval=-cfg.start_range, maxval=cfg.start_range)
        tip_z = observed[2] + jax.random.uniform(k_height, (), minval=cfg.start_height[0], maxval=cfg.start_height[1])
        gripper = jnp.concatenate([tip_xy, tip_z[None]]) - self.tip_offset
        data = self.make_data()
        data = data.replace(
            qpos=data.qpos.at[:3].set(gripper),
            mocap_pos=data.mocap_pos.at[0].set(target),
        )
        data = mjx.forward(self.mjx_model, data)
        state = State(
            data=data,
            obs={"pose": self._pose(data), "target": observed, "image": jnp.zeros(self.sensor.shape, jnp.float32)},
            reward=jnp.float32(0.0),
            terminated=jnp.array(False),
            truncated=jnp.array(False),
            metrics=self._metrics(data, target, jnp.array(False), jnp.array(False)),
            info={"target_true": target, "step": jnp.int32(0)},
            key=key,
        )
        return self.with_image(state)

    def _metrics(self, data, target, success, lost) -> dict[str, jax.Array]:
        distance = jnp.linalg.norm(self._tip_true(data) - target)
        return {
            "success": success.astype(jnp.float32),
            "lost": lost.astype(jnp.float32),
            "distance": jnp.where(jnp.isfinite(distance), distance, 0.0).astype(jnp.float32),
        }

    def outcome(self, tip: jax.Array, mount: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(success, lost) bools from the true tip (3,), mount qpos (6,) and true target (3,)."""
        cfg = self.config
        inside = jnp.all(jnp.abs(tip[:2] - target[:2]) < _PEG_HALF_WIDTH + cfg.clearance)
        success = inside & (tip[2] <= target[2] - cfg.success_depth)
        lost = (jnp.linalg.norm(mount[:3]) > cfg.lost_shift) | (jnp.linalg.norm(mount[3:]) > cfg.lost_tilt)
        return success, lost

    def reward(self, tip: jax.Array, target: jax.Array, success: jax.Array) -> jax.Array:
        """success_reward on success; "dense" also subtracts the tip's distance to the true hole."""
        reward = self.config.success_reward * success
        if self.config.reward == "dense":
            reward = reward - jnp.linalg.norm(tip - target)
        return jnp.asarray(reward, jnp.float32)

    def step(self, state: State, action: jax.Array) -> State:
        _check_vector("action", action)
        cfg = self.config
        # A non-finite action ends the episode as a failure, whichever physics runs: Warp's
        # actuator clamp turns a NaN control into a finite force, so it would not blow up there.
        bad_action = ~jnp.all(jnp.isfinite(action))
        action = jnp.clip(jnp.nan_to_num(action), -cfg.max_speed, cfg.max_speed)
        data = self.physics(state.data, action)
        target = state.info["target_true"]
        unstable = is_unstable(data) | bad_action
        tip = self._tip_true(data)
        success, lost = self.outcome(tip, data.qpos[self.mount_qpos], target)
        success, lost = success & ~unstable, lost & ~unstable
        terminated = success | lost | unstable
        reward = jnp.where(unstable, 0.0, self.reward(tip, target, success))
        step = state.info["step"] + 1
        pose = jnp.where(unstable, state.obs["pose"], self._pose(data))
        state = state.replace(
            data=data,
            obs={**state.obs, "pose": pose},
            reward=reward,
            terminated=terminated,
            truncated=(step >= cfg.episode_steps) & ~terminated,
            metrics=self._metrics(data, target, success, lost),
            info={**state.info, "step": step},
        )
        if cfg.image_every > 0:
            state = jax.lax.cond(step % cfg.image_every == 0, self.with_image, lambda s: s, state)
        return state

    def c_episode(self, data: mujoco.MjData, target: np.ndarray, policy) -> tuple[bool, int]:
        """One episode in C MuJoCo (cheap on CPU) from `data` (e.g. `mjx.get_data` of a reset).

        `policy(pose (3,)) -> velocity (3,)` sees the nominal tip pose, like obs["pose"]; the
        success and loss rules are `outcome`'s. Returns (success, control steps used).
        """
        m, cfg = self.mj_model, self.config
        for t in range(cfg.episode_steps):
            data.ctrl[:] = np.clip(np.asarray(policy(data.qpos[:3] + self.tip_offset)), -cfg.max_speed, cfg.max_speed)
            for _ in range(cfg.n_substeps):
                mujoco.mj_step(m, data)
            if not np.all(np.isfinite(data.qpos)):
                return False, t + 1
            tip = data.xpos[self.peg_body] + data.xmat[self.peg_body].reshape(3, 3) @ self.tip_offset
            success, lost = self.outcome(tip, data.qpos[self.mount_qpos], target)
            if success or lost:
                return bool(success), t + 1
        return False, cfg.episode_steps

    def expert_action(self, state: State, target: jax.Array) -> jax.Array:
        """Scripted insertion (3,) aimed at `target` (the hole centre at the rim crest)."""
        _check_vector("target", target)
        cfg = self.config
        return expert.align_then_descend(
            state.obs["pose"], target, hover=cfg.expert_hover, depth=cfg.expert_depth,
            align_tol=cfg.expert_align_tol, gain=cfg.expert_gain, max_speed=cfg.max_speed,
        )
