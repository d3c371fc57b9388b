"""Pictures of the lever and door envs: sensor PNGs at reset and an expert rollout GIF and MP4 per env.

Run headless with an OpenGL backend for the GIFs: `MUJOCO_GL=osmesa python bench/leverdoor_pictures.py`
(`--no-gif` skips them). Writes into `--out` (default /tmp/pics).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import render


def expert_rollout(env, key: jax.Array, steps: int):
    """One expert episode with the true target; returns the stacked states (T+1 leading axis)."""
    reset, step, expert = jax.jit(env.reset), jax.jit(env.step), jax.jit(env.expert_action)
    state = reset(key)
    states = [state]
    for _ in range(steps):
        state = step(state, expert(state, state.info["target_true"]))
        states.append(state)
        if bool(state.done):
            break
    return jax.tree.map(lambda *x: jnp.stack(x), *states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="/tmp/pics")
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--no-gif", action="store_true")
    args = parser.parse_args()
    out = Path(args.out)
    for name in ("lever", "door"):
        env = envs.make(name, image_every=1)
        keys = jax.random.split(jax.random.key(0), 3)
        images = np.asarray(jax.jit(jax.vmap(env.reset))(keys).obs["image"])
        for path in render.save_pngs(images, out, f"{name}_reset"):
            print("wrote", path)
        traj = expert_rollout(env, keys[0], args.steps)
        mid = len(traj.reward) // 2
        for tag, t in (("grasp", int(np.argmax(traj.info["grasped"]))), ("mid", mid), ("end", -1)):
            print("wrote", render.save_png(traj.obs["image"][t], out / f"{name}_{tag}.png"))
        print(f"{name}: success={bool(traj.metrics['success'].max())} after {len(traj.reward) - 1} steps")
        if not args.no_gif:
            model = env.c_model(np.asarray(traj.info["object_pos"][0]))
            frames = render.rollout_frames(model, traj.data.qpos, decorate=env.decorate_scene)
            print("wrote", render.save_gif(frames[::2], out / f"{name}_expert.gif", fps=15))
            try:
                print("wrote", render.save_mp4(frames, out / f"{name}_expert.mp4", fps=30))
            except RuntimeError as err:  # no ffmpeg: the GIF is there
                print("no MP4:", err)
            print("wrote", render.save_png(np.moveaxis(frames[-1], -1, 0) / 255.0, out / f"{name}_end_scene.png", 1))


if __name__ == "__main__":
    main()
