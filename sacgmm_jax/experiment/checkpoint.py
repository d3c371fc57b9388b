"""Orbax checkpoints of a whole training state (agent, optimisers, buffer, envs, keys, step).

The state is stored as a flat dict of its array leaves. Typed PRNG keys are stored as their
raw key data and re-wrapped on restore; zero-size leaves (mjx.Data has some) are not stored,
since orbax refuses them, and come back from the template.
"""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from sacgmm_jax.experiment import distributed


def _flat(tree) -> dict:
    """Host copies of the leaves: a state sharded over devices (run.py), or over several
    processes' devices, is saved whole, and this orbax / jax pair fails on sharded device arrays
    (no mesh context)."""
    leaves = jax.tree.leaves(tree)
    return {f"{i:05d}": distributed.fetch(jax.random.key_data(x) if distributed.is_key(x) else x)
            for i, x in enumerate(leaves) if np.size(x) > 0}


def _unflat(flat: dict, template):
    leaves, treedef = jax.tree.flatten(template)
    out = []
    for i, t in enumerate(leaves):
        x = flat.get(f"{i:05d}")
        if x is None:
            out.append(t)
        elif distributed.is_key(t):
            out.append(jax.random.wrap_key_data(x, impl=jax.random.key_impl(t)))
        else:
            out.append(x)
    return jax.tree.unflatten(treedef, out)


def manager(directory: str | Path, max_to_keep: int = 2) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        Path(directory).absolute(), options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
    )


def save(mngr: ocp.CheckpointManager, step: int, state) -> None:
    """Write `state` as checkpoint `step` and wait until it is on disk."""
    mngr.save(step, args=ocp.args.StandardSave(_flat(state)))
    mngr.wait_until_finished()


def restore_latest(mngr: ocp.CheckpointManager, template):
    """(step, state) of the newest checkpoint, shaped like `template`; None if there is none."""
    step = mngr.latest_step()
    if step is None:
        return None
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), _flat(template))
    try:
        restored = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    except ValueError as e:  # orbax names only leaf indices; say what it means
        raise ValueError(f"checkpoint {step} in {mngr.directory} does not match this training state "
                         f"(another config, or saved by an older version of the code): {str(e)[:200]}") from None
    return step, _unflat(restored, template)
