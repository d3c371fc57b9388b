"""Does the sensor image reveal the target's observation error? A supervised probe, any env.

This rolls out the base skill (zero SAC action, noise 1 cm) and records, at every decision
boundary, the SAC observation (state vector and image, as the trainer builds it) and the error
the policy would have to undo, true minus observed target. A small regressor (the SAC patch
encoder + an MLP head) is trained on it with the image and without, and the held-out RMSE per
axis is reported (held out by episode). On the peg the tactile image is blank until the peg
touches the board, so the figures there are split into contact decisions (an image other than
the nominal-grasp frame) and free-space ones; `lateral_ratio` is the x-y RMSE with the image
over that without it, at contact decisions (peg) or at every decision after the first (lever,
door: their cameras always see the scene). On the peg a third regressor gets the grasp mount's
6-D pose (privileged, diagnosis only): the tactile image is a function of that pose, so it bounds
what any rendering of the grasp could tell, and the gap to it is what the image's encoding loses.
`by_offset` splits the contact residuals by the size of the true lateral error, and
`sensor_range_ratio` is the ratio an ideal sensor would reach that reads the lateral error
exactly while its size is under T mm and adds nothing beyond (the state-only regressor's
prediction there): how far the jam's physics must carry the error for a given ratio.

    python bench/tactile_probe.py --env peg --episodes 1024 --steps 3000 --json out.json
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import envs  # noqa: E402
import train  # noqa: E402
from sacgmm_jax.refine import agents, skill_fit as skill_lib  # noqa: E402
from sacgmm_jax.rl import autoencoder as ae  # noqa: E402
from sacgmm_jax.experiment import caches, run  # noqa: E402
from sacgmm_jax.refine import trainer  # noqa: E402
from sensor_probe import fit_regressor  # noqa: E402


class Probe(nn.Module):
    image: bool = True

    @nn.compact
    def __call__(self, image, state):
        x = state
        if self.image:
            x = jnp.concatenate([ae.Encoder(latent_dim=50)(image), x], -1)
        for _ in range(2):
            x = nn.relu(nn.Dense(256)(x))
        return nn.Dense(3)(x)


def collect(program, episodes: int, decisions: int, batch: int = 128) -> dict:
    env, spec, skill = program.env, program.spec, program.skill
    base = skill_lib.condition(skill.gmm)
    step = jax.jit(jax.vmap(lambda s: agents.decision(env, spec, skill, base, s, jnp.zeros(1))[0]))
    obs_of = jax.jit(jax.vmap(lambda s: agents.sac_obs(env, s, True)))
    reset = jax.jit(jax.vmap(env.reset))
    out = {"image": [], "state": [], "error": [], "live": [], "decision": [], "mount": []}
    mount = getattr(env, "mount_qpos", None)   # the peg's grasp mount: what any image of the grasp can show
    for i in range(episodes // batch):
        s = reset(jax.random.split(jax.random.key(1000 + i), batch))
        done = np.zeros(batch, bool)
        for t in range(decisions):
            obs = obs_of(s)
            out["image"].append(np.asarray(obs["image"], np.float16))
            out["state"].append(np.asarray(obs["state"]))
            out["error"].append(np.asarray(s.info["target_true"] - s.obs["target"]))
            out["live"].append(~done)
            out["decision"].append(np.full(batch, t))
            if mount is not None:
                out["mount"].append(np.asarray(s.data.qpos[:, mount]))
            s = step(s)
            done |= np.asarray(s.done)
    return {k: np.concatenate(v) for k, v in out.items() if v}


def fit(data, idx_fit, idx_test, use_image: bool, steps: int, sd, extra=None) -> np.ndarray:
    net = Probe(image=use_image)
    img = data["image"]
    st = data["state"] if extra is None else np.concatenate([data["state"], extra], 1)
    st = st / st[idx_fit].std(0)
    y = data["error"] / sd
    params = fit_regressor(net, img, st, y, idx_fit, steps)
    apply = jax.jit(net.apply)
    pred = np.concatenate([np.asarray(apply(params, img[c].astype(np.float32), st[c]))
                           for c in np.array_split(idx_test, max(1, len(idx_test) // 512))])
    return pred * sd


OFFSET_BINS_MM = (0, 8, 12, 16, 20, 25, 1000)
SENSOR_RANGES_MM = (15, 18, 20, 22, 25, 31)


def by_offset(err: np.ndarray, truth: np.ndarray) -> list[dict]:
    """Lateral RMSE (mm, per axis) of residuals `err` (n, 2) in bins of |truth| (n, 2), in m."""
    size = 1000 * np.linalg.norm(truth, axis=-1)
    rows = []
    for lo, hi in zip(OFFSET_BINS_MM[:-1], OFFSET_BINS_MM[1:]):
        sel = (size >= lo) & (size < hi)
        if sel.any():
            rows.append({"offset_mm": [lo, hi], "n": int(sel.sum()),
                         "rmse_mm_xy": round(float(1000 * np.sqrt((err[sel] ** 2).mean())), 2)})
    return rows


def sensor_range_ratio(state_err: np.ndarray, truth: np.ndarray, state_rmse_mm: float) -> dict:
    """Ratio to the state-only RMSE of an ideal sensor that reads the lateral error exactly while
    |error| < T and adds nothing beyond (the state-only residual there); per T in mm."""
    size = 1000 * np.linalg.norm(truth, axis=-1)
    out = {}
    for t in SENSOR_RANGES_MM:
        err = np.where((size < t)[:, None], 0.0, state_err)
        out[str(t)] = round(float(1000 * np.sqrt((err ** 2).mean())) / state_rmse_mm, 3)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="peg", choices=["peg", "lever", "door"])
    p.add_argument("--episodes", type=int, default=1024)
    p.add_argument("--decisions", type=int, default=10)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--json", default=None)
    p.add_argument("--save", default=None, help="also write the collected samples (npz)")
    p.add_argument("--env-set", action="append", default=[], metavar="KEY=VALUE",
                   help="an env config field (e.g. tactile_shear_scale=1e-3), to compare sensor variants")
    args = p.parse_args()
    cfg, _ = train.parse(["--env", args.env, "--agent", "gmm"])
    extra = {}
    for item in args.env_set:
        key, _, value = item.partition("=")
        extra[key] = yaml.safe_load(value)
    t0 = time.perf_counter()
    env = envs.make(cfg.env, **{**cfg.env_overrides(), **extra})
    demos = run.load_demos(env, cfg)
    skill = caches.fit_skill_cached(jax.random.key(cfg.skill.demo_seed), demos, cfg.skill, cfg.cache_dir)
    program = trainer.build(cfg, env, skill)
    data = collect(program, args.episodes, args.decisions)
    if args.save:
        np.savez_compressed(args.save, **data)
    env = program.env
    if hasattr(env, "sensor"):   # tactile: contact = an image other than the nominal-grasp frame
        blank = env.sensor.blank.reshape(-1)
        contact = np.abs(data["image"].reshape(len(data["image"]), -1).astype(np.float32) - blank).max(-1) > 0.05
    else:
        contact = data["decision"] > 0
    live = data["live"]
    n = len(live)
    ep_id = (np.arange(n) // (128 * args.decisions)) * 128 + np.arange(n) % 128
    test_ep = ep_id % 5 == 0  # 20% of episodes held out
    idx_fit = np.flatnonzero(live & ~test_ep)
    sd = data["error"][idx_fit].std(0)
    result = {"env": args.env, "env_set": extra, "episodes": args.episodes, "decisions": args.decisions, "steps": args.steps, "noise_std_mm": (1000 * sd).round(2).tolist(),
              "live_decisions": int(live.sum()), "contact_fraction_of_live": round(float(contact[live].mean()), 3)}
    per_decision = [round(float(contact[live & (data["decision"] == t)].mean()), 3) for t in range(args.decisions)]
    result["contact_fraction_by_decision"] = per_decision
    variants = [("image+state", True, None), ("state only", False, None)]
    if "mount" in data:  # an upper bound: the mount's 6-D pose, of which the tactile image is a function
        variants.append(("mount pose+state", False, data["mount"]))
    idx_test = np.flatnonzero(live & test_ep)
    c = contact[idx_test]
    truth = data["error"][idx_test][c][:, :2]
    for name, use_image, extra_input in variants:
        pred = fit(data, idx_fit, idx_test, use_image, args.steps, sd, extra_input)
        err = pred - data["error"][idx_test]
        result[name] = {
            "rmse_mm_contact": (1000 * np.sqrt((err[c] ** 2).mean(0))).round(2).tolist(),
            "rmse_mm_free": (1000 * np.sqrt((err[~c] ** 2).mean(0))).round(2).tolist(),
        }
        result[name]["rmse_mm_xy_contact"] = round(float(1000 * np.sqrt((err[c][:, :2] ** 2).mean())), 2)
        result[name]["by_offset_contact"] = by_offset(err[c][:, :2], truth)
        if name == "state only":
            result["sensor_range_ratio"] = sensor_range_ratio(err[c][:, :2], truth, result[name]["rmse_mm_xy_contact"])
        print(name, result[name], flush=True)
    result["lateral_ratio"] = round(result["image+state"]["rmse_mm_xy_contact"]
                                    / result["state only"]["rmse_mm_xy_contact"], 3)
    if "mount pose+state" in result:
        result["lateral_ratio_mount_pose"] = round(result["mount pose+state"]["rmse_mm_xy_contact"]
                                                   / result["state only"]["rmse_mm_xy_contact"], 3)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    result["device"] = jax.devices()[0].device_kind
    print(json.dumps(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
