"""Orbax checkpoints of a whole training state (agent, optimisers, buffer, envs, keys, step).

The state is stored as a flat dict of its array leaves. Typed PRNG keys are stored as their
raw key data and re-wrapped on restore; zero-size leaves (mjx.Data has some) are not stored,
since orbax refuses them, and come back from the template.
"""
from __future__ import annotations

import contextlib
import io
import logging
import sys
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


def steps_on_disk(directory: str | Path) -> list[int]:
    """The steps of the checkpoints in `directory`, oldest first (a read of the directory, no orbax:
    nothing is created)."""
    d = Path(directory)
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit()) if d.is_dir() else []


def save(mngr: ocp.CheckpointManager, step: int, state) -> None:
    """Write `state` as checkpoint `step` and wait until it is on disk."""
    mngr.save(step, args=ocp.args.StandardSave(_flat(state)))
    mngr.wait_until_finished()


def _quiet_restore(mngr: ocp.CheckpointManager, step: int, abstract: dict) -> dict:
    """mngr.restore with orbax's own logging of a failed read held back (the caller reports it)."""
    absl = logging.getLogger("absl")
    level = absl.level
    absl.setLevel(logging.CRITICAL)
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            return mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    finally:
        absl.setLevel(level)


def _quiet_closed_loop() -> None:
    """Drop the "Event loop is closed" RuntimeError that orbax's background loop leaves to the
    garbage collector after a failed read (printed as a traceback long after the error was
    handled); every other unraisable exception goes to the hook as before."""
    hook = sys.unraisablehook
    if getattr(hook, "_drops_closed_loop", False):
        return

    def filtered(unraisable):
        if isinstance(unraisable.exc_value, RuntimeError) and "Event loop is closed" in str(unraisable.exc_value):
            return
        hook(unraisable)

    filtered._drops_closed_loop = True
    sys.unraisablehook = filtered


def restore_step(mngr: ocp.CheckpointManager, step: int, template, older=None):
    """The state of checkpoint `step`, shaped like `template`; raises what orbax raises if it
    does not read back (a damaged file, another structure). `older`: the template of an earlier
    layout of the same state, whose leaves are the template's first ones (fields appended since,
    as TrainState's best_*): a checkpoint of that layout reads back too, the appended leaves taken
    from `template`."""
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), _flat(template))
    try:
        return _unflat(_quiet_restore(mngr, step, abstract), template)
    except Exception as e:
        keys = set() if older is None else \
            {f"{i:05d}" for i, x in enumerate(jax.tree.leaves(older)) if np.size(x) > 0}   # as _flat names them
        if not keys or not keys < set(abstract) or max(keys) > min(set(abstract) - keys):   # no older layout
            raise
        try:
            return _unflat(_quiet_restore(mngr, step, {k: v for k, v in abstract.items() if k in keys}), template)
        except Exception:
            raise e from None   # not the older layout either: the whole state's problem (a damaged file)


def restore_latest(mngr: ocp.CheckpointManager, template, report=None, older=None):
    """(step, state) of the newest checkpoint that reads back, shaped like `template` (or an
    `older` layout of it: `restore_step`); None if there is none. A newer one that does not read
    (a truncated file, or another structure) is
    renamed `<step>.damaged` (orbax then ignores it; nothing is deleted), `report(message)`
    (default: print to stderr) is told, and the one before it is tried. Raises ValueError naming
    every checkpoint and its problem when none reads."""
    report = report or (lambda m: print(m, file=sys.stderr))
    steps = sorted(mngr.all_steps(), reverse=True)
    if not steps:
        return None
    directory = Path(mngr.directory)
    problems = []
    _quiet_closed_loop()
    for i, step in enumerate(steps):
        try:
            return step, restore_step(mngr, step, template, older)
        except Exception as e:  # orbax raises ValueError, OSError, JSON and tensorstore errors
            why = " ".join(str(e).split())[:200] or type(e).__name__
            problems.append(f"{directory / str(step)}: {why}")
            if i + 1 < len(steps):
                report(f"checkpoint {step} in {directory} does not read back ({why}); kept as "
                       f"{step}.damaged, resuming from checkpoint {steps[i + 1]}")
                (directory / str(step)).rename(directory / f"{step}.damaged")
                mngr.reload()
    raise ValueError(f"no checkpoint in {directory} reads back as this training state (damaged files, or saved "
                     f"by another config or version of the code): " + "; ".join(problems))
