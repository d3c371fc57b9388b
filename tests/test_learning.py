"""SAC-GMM learns: on the point env the base GMM heads for the *observed* target, the sensor image
shows where the true one is, and refining the GMM every window must raise the success rate.

The point env has no physics, so a few thousand decisions train in about a minute on 2 cores;
the MJX tasks need the GPU for that (BENCHMARKS.md). Also here: a single run's env batch
sharded over 4 (fake CPU) devices, and over 2 processes of 2 devices each (multi-host), gives the
metrics of the same run on one device.
"""
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import multiprocess
from point_env import PointEnv, linear_skill
from sacgmm_jax.refine import adapt
from sacgmm_jax.experiment import run as run_lib
from sacgmm_jax.refine import trainer


def _cfg(delta: adapt.DeltaConfig) -> trainer.TrainConfig:
    base = trainer.TrainConfig()
    return trainer.TrainConfig(
        env="point", agent="sacgmm", num_envs=64, interactions=3072, episode_steps=128, image_size=32,
        eval_every=3072, eval_episodes=10, final_eval_episodes=200, checkpoint_every=10**6,
        delta=delta, sac=base.sac, time_aware=False, cache_dir="")


@pytest.mark.slow
@pytest.mark.parametrize("delta, margin", [
    # Measured (CPU, 3072 decisions): base 37.5%, paper action 80%, stable mode 95%.
    (adapt.DeltaConfig(), 0.25),                                        # the paper's action space
    (adapt.DeltaConfig(stable=True, adapt_attractor=True), 0.35),      # stable mode, attractor shift
], ids=["paper", "stable"])
def test_sacgmm_beats_the_base_gmm_on_the_point_env(delta, margin, tmp_path):
    cfg = _cfg(delta)
    env = PointEnv(**cfg.env_overrides())
    program = trainer.build(cfg, env, linear_skill())
    summary = run_lib.run(cfg, tmp_path, program=program, progress=False)
    base, final = summary["base_gmm"]["success"], summary["final"]["success"]
    # 1 cm noise against a 1 cm success radius: the GMM alone succeeds ~ 40 % of the time.
    assert 0.2 < base < 0.6, base
    assert final >= base + margin, (base, final)


ROOT = Path(__file__).resolve().parents[1]


def sharded_point_run(out: str, devices: int | None) -> dict:
    """Entry point for the 4-device subprocess: a short SAC-GMM point-env run."""
    cfg = dataclasses.replace(_cfg(adapt.DeltaConfig()), num_envs=8, interactions=64, warmup=16,
                              updates_per_iteration=2, chunk_iterations=2, eval_every=32, eval_episodes=4,
                              final_eval_episodes=8, buffer_capacity=256,
                              sac=dataclasses.replace(trainer.TrainConfig().sac, batch_size=16, hidden=(32, 32)))
    program = trainer.build(cfg, PointEnv(**cfg.env_overrides()), linear_skill())
    return run_lib.run(cfg, out, program=program, progress=False, devices=devices)


def test_env_batch_sharded_over_devices_and_processes_equals_one_device(tmp_path):
    code = ("import sys, json; sys.path.insert(0, 'tests'); import jax; assert jax.device_count() == 4; "
            "import test_learning as t; "
            f"print(json.dumps([t.sharded_point_run({str(tmp_path / 'one')!r}, 1)['env_devices'], "
            f"t.sharded_point_run({str(tmp_path / 'four')!r}, None)['env_devices']]))")
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads(done.stdout.strip().splitlines()[-1]) == [1, 4]
    # Two processes ("hosts") of 2 devices each: the env batch over all 4, process 0 writing.
    multiprocess.run(f"import test_learning as t; s = t.sharded_point_run({str(tmp_path / 'hosts')!r}, None); "
                     "assert s['env_devices'] == 4 and s['processes'] == 2",
                     processes=2, devices_per_process=2, timeout=600)

    def records(name):
        return [json.loads(line) for line in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]

    one = records("one")
    assert sum(r["kind"] == "train" for r in one) >= 3
    for name in ("four", "hosts"):
        other = records(name)
        assert len(one) == len(other), name
        for a, b in zip(one, other):
            assert a["kind"] == b["kind"] and a["decisions"] == b["decisions"]
            for k, v in a.items():
                if isinstance(v, float) and not k.endswith("_s") and k != "env_steps_per_s":
                    # the sharded program sums in another order: q_mean moved by 2.8e-4 (relative) after
                    # 8 chunks on 2026-12-18, a wrong sharding by whole percents
                    np.testing.assert_allclose(b[k], v, rtol=1e-3, atol=1e-5, err_msg=f"{name}: {k}")
    assert json.loads((tmp_path / "hosts" / "summary.json").read_text())["processes"] == 2


def test_env_devices_divides_the_batch():
    assert run_lib.env_devices(64, 1) == 1
    assert run_lib.env_devices(7) in (1, 7)  # on one device: 1
    with pytest.raises(ValueError, match="devices must be >= 1, got 0"):
        run_lib.env_devices(8, 0)
