"""How the peg pivots in its grasp when it jams on the rim at a set lateral error (C MuJoCo).

A P controller (gain 5/s, speed capped at the env's max_speed) aims the peg tip 30 mm below the
rim crest at a set offset in x from the hole's centre, from 30 mm above it, for 4 s; the row is
the mount's rotation about y (the pads' normal) at the end, in mrad, and where the tip stopped.
`--pivot` sets the mount's horizontal rotational stiffness (N m/rad; default: the scene's),
`--rim-friction` the rim beads' friction (0: frictionless, one constraint row per contact), and
`--offset-y` a fixed y offset beside each x offset (both axes off: the peg rests on two beads).

    python bench/peg_jam.py                         # the scene as it is
    python bench/peg_jam.py --pivot 1,8 --json bench/results/peg_jam_cpu.json
    python bench/peg_jam.py --pivot 2 --rim-friction 0 --offset-y 10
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


def jam(env, model: mujoco.MjModel, offset: float, gain: float = 5.0, seconds: float = 4.0,
        offset_y: float = 0.0) -> dict:
    """Push the peg onto the rim `offset` m off in x (and `offset_y` in y); the mount's pose and
    the tip's at the end."""
    data = mujoco.MjData(model)
    board = np.array([0.0, 0.0, env.crest_z])
    data.mocap_pos[0] = board
    goal = board + np.array([offset, offset_y, -0.03])
    data.qpos[:3] = board + np.array([offset, offset_y, 0.03]) - env.tip_offset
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
    parser.add_argument("--rim-friction", type=float, default=None, help="the rim beads' friction; default: the scene's")
    parser.add_argument("--offset-y", type=float, default=0.0, help="y offset (mm) beside every x offset")
    parser.add_argument("--json", default=None, help="write the rows here")
    args = parser.parse_args()

    env = envs.make("peg", target_noise=0.0)
    joints = [env.mj_model.joint(n).id for n in ("rx", "ry")]
    scene = float(env.mj_model.jnt_stiffness[joints[0]])
    stiffnesses = [float(s) for s in args.pivot.split(",")] if args.pivot else [scene]
    offsets = [float(s) / 1000 for s in args.offsets.split(",")]
    m = env.mj_model
    rims = [i for i in range(m.npair) if "rim" in m.geom(m.pair_geom1[i]).name + m.geom(m.pair_geom2[i]).name]
    result = {"scene_pivot": scene, "rim_friction": args.rim_friction, "offset_y_mm": args.offset_y, "rows": []}
    for k in stiffnesses:
        model = m.__copy__()
        model.jnt_stiffness[joints] = k
        if args.rim_friction is not None:
            model.pair_friction[rims, :2] = args.rim_friction
            if args.rim_friction == 0:
                model.pair_dim[rims] = 1
        rows = [jam(env, model, e, offset_y=args.offset_y / 1000) for e in offsets]
        result["rows"].append({"pivot_stiffness": k, "jams": rows})
        print(f"pivot {k:g} N m/rad: " + ", ".join(f"{r['offset_mm']:g} mm {r['pivot_y_mrad']:+.1f}" for r in rows))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
