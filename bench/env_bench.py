"""Env throughput: MJX env steps/s at several batch sizes against C MuJoCo on the same model.

    python bench/env_bench.py --env peg                 # batches 1, 64 (CPU)
    python bench/env_bench.py --env peg --large         # adds 1024, 4096 (GPU only)
    python bench/env_bench.py --env peg --json out.json
    python bench/env_bench.py --env peg --batch 64,1024,4096,16384 --physics jax,warp   # GPU

Timed call: jit(vmap(scan(step, 32))) with the env's expert aimed at the observed target, so the
batch reaches the board and the contacts are real. Physics steps/s = env steps/s x substeps.
Baselines on the same compiled MjModel: a single-thread `mj_step` loop and
`mujoco.rollout.rollout` on 1, 2 and all of the host's threads (32 trajectories a thread, at
least 64). The sensor frame is
jit(vmap(env.sensor_image)), reported per image. Times are medians over >= 3 calls and >= 1 s.
`--physics jax,warp` times MJX's JAX and Warp implementations in one process (Warp: warp-lang
installed, its contact buffer sized for the largest batch), each row naming its own.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import jax
import mujoco
import numpy as np
from mujoco import mjx
from mujoco import rollout

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import envs  # noqa: E402

WINDOW = 32            # control steps per timed call (the SAC-GMM window)
CPU_MAX_BATCH = 384    # XLA:CPU deadlocks at >= 512 envs with chained mjx steps


def timed(fn, *args, min_time: float = 1.0, min_calls: int = 3) -> tuple[float, float]:
    """(compile+first call s, median call s) of a jitted fn."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times, start = [], time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times)


def bench_mjx(env, batch: int) -> dict:
    """One row: env / physics steps/s of the expert's window and the sensor frame time at `batch`."""
    keys = jax.random.split(jax.random.key(0), batch)
    states = jax.jit(jax.vmap(env.reset))(keys)

    def window(s):
        def body(s, _):
            return env.step(s, env.expert_action(s, s.obs["target"])), None
        return jax.lax.scan(body, s, None, length=WINDOW)[0]

    run = jax.jit(jax.vmap(window))
    compile_s, call_s = timed(run, states)
    image = jax.jit(jax.vmap(env.sensor_image))
    img_compile_s, img_call_s = timed(image, states)
    env_sps = batch * WINDOW / call_s
    return {
        "physics": env.config.physics,
        "batch": batch,
        "compile_s": round(compile_s, 2),
        "env_steps_per_s": round(env_sps, 1),
        "physics_steps_per_s": round(env_sps * env.config.n_substeps, 1),
        "sensor_ms_per_image": round(img_call_s / batch * 1e3, 4),
        "sensor_ms_per_batch": round(img_call_s * 1e3, 3),
        "sensor_compile_s": round(img_compile_s, 2),
    }


def _c_start(env) -> tuple[mujoco.MjData, np.ndarray]:
    """A reset state in C MuJoCo and a control that descends (so contacts occur)."""
    state = jax.jit(env.reset)(jax.random.key(0))
    d = mjx.get_data(env.mj_model, state.data)
    ctrl = np.zeros(env.mj_model.nu)
    ctrl[2] = -0.5 * env.config.max_speed
    return d, ctrl


def bench_c(env, n_steps: int = 20000, traj_per_thread: int = 32, traj_steps: int = 200) -> dict:
    m = env.mj_model
    d, ctrl = _c_start(env)
    d.ctrl[:] = ctrl
    t0 = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(m, d)
    loop_sps = n_steps / (time.perf_counter() - t0)

    d, ctrl = _c_start(env)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    out = {"mj_step_loop_1thread": round(loop_sps, 1)}
    # 1 and 2 threads, and every core of the host: the peer a user of that host would pick
    for threads in sorted({1, 2, os.cpu_count() or 1}):
        n_traj = max(64, traj_per_thread * threads)
        init = np.tile(state, (n_traj, 1))
        control = np.tile(ctrl, (n_traj, traj_steps, 1))
        datas = [mujoco.MjData(m) for _ in range(threads)]
        rollout.rollout(m, datas, init, control)  # warm-up (thread pool, allocation)
        t0 = time.perf_counter()
        rollout.rollout(m, datas, init, control)
        sps = n_traj * traj_steps / (time.perf_counter() - t0)
        out[f"rollout_{n_traj}x{traj_steps}_{threads}thread"] = round(sps, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="peg", help=f"one of {envs.names()}")
    parser.add_argument("--batch", default="1,64", help="comma-separated batch sizes")
    parser.add_argument("--large", action="store_true", help="also 1024 and 4096 (GPU)")
    parser.add_argument("--physics", default="jax", help="comma-separated MJX implementations: jax, warp")
    parser.add_argument("--json", default=None, help="output (default bench/results/env_bench_<env>_<backend>.json)")
    args = parser.parse_args()

    env = envs.make(args.env)
    backend = jax.default_backend()
    batches = [int(b) for b in args.batch.split(",")] + ([1024, 4096] if args.large else [])
    physics = args.physics.split(",")
    if backend == "cpu":
        skipped = [b for b in batches if b > CPU_MAX_BATCH]
        if skipped:
            print(f"skipping batches {skipped} on CPU (XLA:CPU deadlocks at >= 512 envs)")
        batches = [b for b in batches if b <= CPU_MAX_BATCH]

    d = mjx.make_data(env.mjx_model)
    result = {
        "env": args.env,
        "backend": backend,
        "device": str(jax.devices()[0]),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "substeps": env.config.n_substeps,
        "contact_slots": int(d._impl.ncon),
        "nefc": int(d._impl.nefc),
        "window": WINDOW,
        "c_mujoco": bench_c(env),
        "mjx": [],
    }
    print(json.dumps({k: v for k, v in result.items() if k != "mjx"}, indent=1))
    path = Path(args.json) if args.json else Path(__file__).parent / "results" / f"env_bench_{args.env}_{backend}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    for impl in physics:
        impl_env = env if impl == "jax" else envs.make(args.env, physics=impl, warp_worlds=max(batches))
        for b in batches:
            row = bench_mjx(impl_env, b)
            result["mjx"].append(row)
            print(json.dumps(row))
            result["load_avg_1min_end"] = round(os.getloadavg()[0], 2)
            # after every row, so a run cut by a time limit keeps the rows it finished
            path.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
