"""A trained run as a deployable `refine.policy.Policy`: its config.yaml and a checkpoint.

    policy = deploy.load_policy("runs/lever")          # the newest checkpoint
    policy = deploy.load_policy("runs/lever", 2048)    # the checkpoint of decision 2048
    policy = deploy.load_policy("runs/lever", "selected")  # the best-evaluated policy (summary.json's "selected")

The run's program is rebuilt from its config and the skill it trained on (`skill.npz`, written
by run.py; a run without one refits it from its demos, deterministically), the
checkpointed training state is read into a template of the program's `init` (traced, not run),
and the agent's actor, encoder and standardisation are kept. The env is needed here for the
shapes only; the returned Policy holds none of it. A run of agent gmm has no checkpoint: its
policy is the fitted skill. Every way a directory can fail to be a loadable run is a ValueError
with a one-line message. As on --resume, a newest checkpoint that does not read back is set
aside as `<step>.damaged` (checkpoint.restore_latest) and the one before it loaded.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np

from sacgmm_jax.experiment import caches, checkpoint, config as config_lib, distributed, run as run_lib
from sacgmm_jax.refine import policy as policy_lib, trainer


@dataclasses.dataclass(frozen=True)
class Loaded:
    """A loaded run: the policy, and what it came from (the program holds the env)."""

    policy: policy_lib.Policy
    cfg: trainer.TrainConfig
    program: trainer.Program
    agent: object          # the checkpoint's sac.SacState (None for agent gmm)
    step: int | None       # the checkpoint's decision count (None for agent gmm)
    run_dir: Path


def read_config(run_dir: str | Path) -> trainer.TrainConfig:
    """The TrainConfig of the run in `run_dir` (its config.yaml; keys added to TrainConfig
    since the run at their defaults)."""
    d = Path(run_dir)
    if not d.exists():
        raise ValueError(f"{d}: no such run directory")
    if not d.is_dir():
        raise ValueError(f"{d} is not a directory (give the --out directory of a train.py run)")
    path = d / "config.yaml"
    if not path.is_file():
        raise ValueError(f"{d} holds no run: it has no config.yaml (give the --out directory of a train.py run)")
    saved = config_lib.read_yaml(path)
    if not isinstance(saved, dict):
        raise ValueError(f"{path} does not hold a run's config (a mapping of config keys)")
    try:
        return config_lib.apply_overrides(trainer.TrainConfig(), config_lib.flatten_mapping(saved))
    except ValueError as e:
        raise ValueError(f"{path} does not load as a config of this code: {' '.join(str(e).split())}") from None


def template(program: trainer.Program):
    """A training state shaped like `program.init`'s, of zeros (PRNG keys: fixed keys), made
    from the traced shapes so that nothing of the program is compiled."""
    abstract = jax.eval_shape(program.init, jax.random.key(0))
    key = jax.random.key(0)

    def leaf(x):
        if distributed.is_key(x):
            return jax.random.split(key, x.shape) if x.shape else key
        return np.zeros(x.shape, x.dtype)

    return jax.tree.map(leaf, abstract)


def _restore_step(directory: Path, step: int, tmpl):
    """The checkpoint of decision `step` shaped like `tmpl`, or a one-line ValueError."""
    try:
        return checkpoint.restore_step(checkpoint.manager(directory), step, tmpl, trainer.without_kept_policy(tmpl))
    except Exception as e:  # orbax raises ValueError, OSError, JSON and tensorstore errors
        why = " ".join(str(e).split())[:200] or type(e).__name__
        raise ValueError(f"checkpoint {directory / str(step)} does not read back as this run's training state: "
                         f"{why}") from None


def load(run_dir: str | Path, which: str | int = "latest", report=None) -> Loaded:
    """Load the run in `run_dir` at checkpoint `which`: "latest", a decision count that has a
    checkpoint, or "selected" (the newest checkpoint's best-evaluated policy, trainer.keep_best;
    `step` is then the decision it was kept at). report(line), if given, is told what the
    program build reports."""
    d = Path(run_dir)
    cfg = read_config(d)
    ckpt_dir = d / "checkpoints"
    steps = checkpoint.steps_on_disk(ckpt_dir)
    if cfg.agent != "gmm":
        if not steps:
            raise ValueError(f"{d} holds a run without a checkpoint (no {ckpt_dir.name}/<step>; a run writes its "
                             f"first at decision {cfg.checkpoint_every}, and the last at its end)")
        if which not in ("latest", "selected"):
            try:
                step = int(which)
            except (TypeError, ValueError):
                step = None
            if step is None or step not in steps:
                raise ValueError(f"which must be 'latest', 'selected' or one of the checkpoints of {d}: {steps}; "
                                 f"got {which!r}")
    skill_path = d / "skill.npz"   # the skill the run trained on (older runs: refitted from their demos)
    skill = caches.load_skill(skill_path) if skill_path.is_file() else None
    program = run_lib.prepare(cfg, report=report, skill=skill)
    if cfg.agent == "gmm":   # only evaluated: no agent, no checkpoint
        return Loaded(policy_lib.from_program(program, None), cfg, program, None, None, d)
    tmpl = template(program)
    if which in ("latest", "selected"):
        restored = checkpoint.restore_latest(checkpoint.manager(ckpt_dir), tmpl, report=report,
                                             older=trainer.without_kept_policy(tmpl))
        if restored is None:  # the step directories vanished between the two reads
            raise ValueError(f"{d} holds a run without a readable checkpoint in {ckpt_dir}")
        step, ts = restored
    else:
        step, ts = int(which), _restore_step(ckpt_dir, int(which), tmpl)
    if which == "selected":
        if float(ts.best_success) < 0:
            raise ValueError(f"{d}: its newest checkpoint (decision {step}) holds no selected policy (it comes before "
                             f"the run's first evaluation, every {cfg.eval_every} decisions, or was written before runs "
                             "kept one); load 'latest'")
        step, ts = int(ts.best_decisions), ts.replace(agent=trainer.best_agent(ts))
    agent = jax.tree.map(jax.numpy.asarray, ts.agent)
    return Loaded(policy_lib.from_program(program, agent), cfg, program, agent, int(step), d)


def load_policy(run_dir: str | Path, which: str | int = "latest") -> policy_lib.Policy:
    """The deployable Policy of the run in `run_dir` at checkpoint `which` ("latest", a decision
    count, or "selected": `load`). ValueError (one line) for a directory without a run or a
    checkpoint."""
    return load(run_dir, which).policy

