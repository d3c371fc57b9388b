"""Control-time latency of a deployable refined skill: one jitted `policy.step` for one robot.

    python bench/policy_latency.py                          # lever SAC-GMM at the default sizes
    python bench/policy_latency.py --run runs/lever --json bench/results/policy_latency_cpu.json

Times two kinds of step (batch 1, the robot's loop): a GMR-only step (window counter != 0: the
window's mixture read out at the pose) and a decision step (counter 0: SAC's encoder and actor
on the observation, the change of the mixture, its conditioning, then GMR), each as wall time
per call from the host's numpy pose, target and image to the velocity back on the host, the
median and 99th percentile over `--calls` calls after `--warmup`. Two ways of jitting:
`arg`, the Policy passed as an argument (`jax.jit(step)`; its leaves are flattened every call),
and `closed`, the Policy closed over (`jax.jit(partial(step, policy))`; its parameters are
constants of the compiled program). A `dispatch` row is a jitted function of the same inputs
that does nothing: the floor of a call; a `velocity` row is `policy.velocity` alone (the
window's GMR readout, no window state in or out: what a GMR step costs without its lax.cond).

Without --run the policy has random parameters at the run config's sizes (the env's and agent's
config layers, `experiment.config.resolve`, with any `--set KEY=VALUE`) and a synthetic stable
skill: latency depends on the sizes only. The load average is recorded, since other jobs on the
machine move these numbers.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import envs  # noqa: E402
from sacgmm_jax.experiment import config as config_lib, deploy  # noqa: E402
from sacgmm_jax.refine import agents, policy as policy_lib  # noqa: E402
from sacgmm_jax.rl import sac  # noqa: E402
from point_env import linear_skill  # noqa: E402


def synthetic_policy(cfg) -> policy_lib.Policy:
    """A Policy of random SAC parameters at `cfg`'s sizes, with normalisation statistics."""
    skill = linear_skill(k=cfg.skill.n_components)   # a stable K-component skill, no fit
    spec = agents.make_spec(cfg.agent, cfg.window, cfg.delta, cfg.residual_scale, skill.gmm.n_components, skill.dim)
    env_cls = envs.REGISTRY[cfg.env]
    state_dim = skill.dim + int(cfg.time_aware)
    obs_spec = {"state": jax.ShapeDtypeStruct((state_dim,), jnp.float32)}
    if cfg.sensor:
        obs_spec["image"] = jax.ShapeDtypeStruct((env_cls.image_channels, cfg.image_size, cfg.image_size), jnp.float32)
    agent = sac.init(jax.random.key(0), cfg.sac, obs_spec, max(spec.action_dim, 1)) if spec.learns else None
    if agent is not None:
        agent = sac.observe(agent, jax.random.normal(jax.random.key(1), (64, state_dim)))
    return policy_lib.make(skill, agent, agent=cfg.agent, window=cfg.window,
                           max_speed=env_cls.config_class().max_speed, time_aware=cfg.time_aware,
                           episode_steps=cfg.episode_steps, delta=cfg.delta, residual_scale=cfg.residual_scale)


def cpu_model() -> str:
    """The processor's model name (Linux), else what platform reports."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def time_calls(call, calls: int, warmup: int) -> np.ndarray:
    """Wall time (us) of each of `calls` calls of `call()` after `warmup` untimed ones."""
    for _ in range(warmup):
        call()
    out = np.empty(calls)
    for i in range(calls):
        t = time.perf_counter_ns()
        call()
        out[i] = (time.perf_counter_ns() - t) / 1e3
    return out


def bench(policy: policy_lib.Policy, calls: int, warmup: int) -> list[dict]:
    rng = np.random.default_rng(0)
    pose = rng.normal(scale=0.05, size=policy.dim).astype(np.float32)
    target = rng.normal(scale=0.05, size=policy.dim).astype(np.float32)
    image = None if policy.image_shape is None else rng.uniform(size=policy.image_shape).astype(np.float32)
    ws0 = policy_lib.initial_state(policy)
    states = {"gmr": ws0.replace(counter=jnp.ones((), jnp.int32)), "decision": ws0}
    if policy.window == 1:   # resgmm, sac decide every step
        states = {"decision": ws0}
    jitted = {"arg": jax.jit(policy_lib.step), "closed": jax.jit(functools.partial(policy_lib.step, policy))}
    rows = []
    dispatch = jax.jit(lambda p, t, im: p - t)
    dt = time_calls(lambda: np.asarray(dispatch(pose, target, image)), calls, warmup)
    rows.append({"step": "dispatch", "jit": "-", "median_us": float(np.median(dt)),
                 "p99_us": float(np.percentile(dt, 99))})
    for kind, ws in states.items():
        for how, f in jitted.items():
            args = (policy, ws) if how == "arg" else (ws,)
            v, ws2 = f(*args, pose, target, image)
            if kind == "gmr":   # the step must not have decided
                assert int(ws2.counter) == 2 % policy.window
            dt = time_calls(lambda: np.asarray(f(*args, pose, target, image)[0]), calls, warmup)
            rows.append({"step": kind, "jit": how, "median_us": float(np.median(dt)),
                         "p99_us": float(np.percentile(dt, 99))})
    # the floor of a GMR step: the window's velocity alone, no window state in or out
    readout = jax.jit(functools.partial(policy_lib.velocity, policy))
    dt = time_calls(lambda: np.asarray(readout(ws0.cond, ws0.action, pose, target)), calls, warmup)
    rows.append({"step": "velocity", "jit": "closed", "median_us": float(np.median(dt)),
                 "p99_us": float(np.percentile(dt, 99))})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", help="a trained run's directory (default: random parameters at the config's sizes)")
    p.add_argument("--env", default="lever")
    p.add_argument("--agent", default="sacgmm")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config key of the synthetic policy")
    p.add_argument("--calls", type=int, default=2000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--json", help="write the results here")
    a = p.parse_args()
    if a.calls < 1000:
        p.error(f"--calls must be >= 1000 for a 99th percentile worth reading, got {a.calls}")
    if a.run:
        policy = deploy.load_policy(a.run)
        source = a.run
    else:
        cfg = config_lib.resolve({"env": a.env, "agent": a.agent, **dict(s.split("=", 1) for s in a.set)})
        policy = synthetic_policy(cfg)
        source = f"random parameters, {cfg.env} / {cfg.agent} config sizes"
    load_before = os.getloadavg()
    rows = bench(policy, a.calls, a.warmup)
    load_after = os.getloadavg()
    n_params = sum(int(np.size(x)) for x in jax.tree.leaves((policy.actor, policy.encoder)))
    meta = {"policy": source, "agent": policy.agent, "window": policy.window, "image_shape": policy.image_shape,
            "components": policy.skill.gmm.n_components, "action_dim": policy.action_dim, "sac_params": n_params,
            "calls": a.calls, "warmup": a.warmup, "device": str(jax.devices()[0]), "jax": jax.__version__,
            "cpu": cpu_model(), "cpu_count": os.cpu_count(),
            "loadavg_1m_before_after": [load_before[0], load_after[0]],
            "date": time.strftime("%Y-%m-%d")}
    print(f"{source}: {policy.agent}, N={policy.window}, image {policy.image_shape}, K={meta['components']}, "
          f"action {policy.action_dim}, {n_params} SAC parameters; {jax.devices()[0]}, "
          f"{os.cpu_count()} CPUs, load {load_before[0]:.1f} -> {load_after[0]:.1f}")
    print(f"{'step':<10}{'jit':<8}{'median us':>11}{'p99 us':>10}")
    for r in rows:
        print(f"{r['step']:<10}{r['jit']:<8}{r['median_us']:>11.1f}{r['p99_us']:>10.1f}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({**meta, "rows": rows}, indent=2))
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
