"""SAC-GMM learns: on the point env the base GMM heads for the *observed* target, the sensor image
shows where the true one is, and refining the GMM every window must raise the success rate.

The point env has no physics, so a few thousand decisions train in about a minute on 2 cores;
the MJX tasks need the GPU for that (RESULTS.md).
"""

import pytest

from point_env import PointEnv, linear_skill
from sacgmm_jax import adapt
from sacgmm_jax import run as run_lib
from sacgmm_jax import trainer


def _cfg(delta: adapt.DeltaConfig) -> trainer.TrainConfig:
    base = trainer.TrainConfig()
    return trainer.TrainConfig(
        env="point", agent="sacgmm", num_envs=64, interactions=4096, episode_steps=128, image_size=32,
        eval_every=4096, eval_episodes=10, final_eval_episodes=200, checkpoint_every=10**6,
        delta=delta, sac=base.sac, cache_dir="")


@pytest.mark.slow
@pytest.mark.parametrize("delta, margin", [
    (adapt.DeltaConfig(), 0.15),                                        # the paper's action space
    (adapt.DeltaConfig(stable=True, adapt_attractor=True), 0.25),      # stable mode, attractor shift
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
