"""How the peg pivots in its grasp when it jams on the rim at a set lateral error (C MuJoCo).

A P controller (gain 5/s, speed capped at the env's max_speed) aims the peg tip 30 mm below the
rim crest at a set offset in x from the hole's centre, from 30 mm above it, for 4 s; the row is
the mount's rotation about y (the pads' normal) at the end, in mrad, and where the tip stopped.
`--pivot` sets the mount's horizontal rotational stiffness (N m/rad; default: the scene's).

    python bench/peg_jam.py                         # the scene as it is
    python bench/peg_jam.py --pivot 1,8 --json bench/results/peg_jam_cpu.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import envs  # noqa: E402

OFFSETS_MM = (6, 8, 10, 12, 14, 16, 18, 20, 22, 25, 30)


def jam(env, model: mujoco.MjModel, offset: float, gain: float = 5.0, seconds: float = 4.0) -> dict:
    """Push the peg onto the rim `offset` m off in x; the mount's pose and the tip's at the end."""
    data = mujoco.MjData(model)
    board = np.array([0.0, 0.0, env.crest_z])
    data.mocap_pos[0] = board
    goal = board + np.array([offset, 0.0, -0.03])
    data.qpos[:3] = board + np.array([offset, 0.0, 0.03]) - env.tip_offset
    mujoco.mj_forward(model, data)
    max_speed = env.config.max_speed
    for _ in range(round(seconds / env.config.ctrl_dt)):
        pose = data.qpos[:3] + env.tip_offset
        data.ctrl[:] = np.clip(gain * (goal - pose), -max_speed, max_speed)
        for _ in range(env.config.n_substeps):
            mujoco.mj_step(model, data)
    mount = data.qpos[env.mount_qpos]
    tip = data.qpos[:3] + env.tip_offset - board
    return {"offset_mm": round(1000 * offset, 1), "pivot_y_mrad": round(1000 * float(mount[4]), 2),
            "pivot_x_mrad": round(1000 * float(mount[3]), 2), "tip_mm": [round(1000 * float(v), 1) for v in tip]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pivot", default=None, help="comma-separated pivot stiffnesses (N m/rad); default: the scene's")
    parser.add_argument("--offsets", default=",".join(map(str, OFFSETS_MM)), help="comma-separated x offsets (mm)")
    parser.add_argument("--json", default=None, help="write the rows here")
    args = parser.parse_args()

    env = envs.make("peg", target_noise=0.0)
    joints = [env.mj_model.joint(n).id for n in ("rx", "ry")]
    scene = float(env.mj_model.jnt_stiffness[joints[0]])
    stiffnesses = [float(s) for s in args.pivot.split(",")] if args.pivot else [scene]
    offsets = [float(s) / 1000 for s in args.offsets.split(",")]
    result = {"scene_pivot": scene, "rows": []}
    for k in stiffnesses:
        model = env.mj_model.__copy__()
        model.jnt_stiffness[joints] = k
        rows = [jam(env, model, e) for e in offsets]
        result["rows"].append({"pivot_stiffness": k, "jams": rows})
        print(f"pivot {k:g} N m/rad: " + ", ".join(f"{r['offset_mm']:g} mm {r['pivot_y_mrad']:+.1f}" for r in rows))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
