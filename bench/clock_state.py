"""Diagnosis, not a method: SAC-GMM whose SAC state is the episode clock alone.

The sensor-free agent sees the pose relative to the observed target, which tells nothing of the
target's observation error at reset (tests/test_noise_leak.py) and, after contact, a part of it
(`state_leak.py`). With the clock alone it sees neither: it can only learn one schedule of
changes to the skill for every episode, so what it reaches at 1 cm noise is what a noise-robust
skill does without any feedback, and the gap to the sensor-free agent is what proprioception
adds. Runs a sweep's cells (in-process, with `sweep.py`'s arguments) with the state replaced.

    python bench/clock_state.py configs/sweeps/table2.yaml --out /tmp/clock --only env=lever \\
        --only agent=sacgmm --only sensor=false --only noise=0.01 --only seed=0,1
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import sweep  # noqa: E402
from sacgmm_jax.refine import agents  # noqa: E402


def main() -> int:
    full_obs = agents.sac_obs

    def clock_obs(env, state, with_image, time_aware=False):
        if not time_aware:
            raise SystemExit("clock_state.py needs a time-aware run (time_aware: true), the clock is its state")
        obs = full_obs(env, state, with_image, time_aware)
        return {**obs, "state": obs["state"][-1:]}   # sac_obs puts the time left last

    agents.sac_obs = clock_obs   # trainer.observe looks it up when the program is traced
    return sweep.main(sys.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
