"""Running a sweep: one compile per cell, the cell's runs vmapped and sharded over devices.

The host loop is run.py's `train_loop`, driving a batch of runs: the same keys from each run's
seed, the same chunks, evaluations and records, so a run inside a sweep writes what `train.py`
would write for it alone (to float tolerance). The run axis is sharded over all devices with a `Mesh` and a
`NamedSharding` (padded to a multiple of the device count); a cell too big for device memory
runs in groups that fit (memory.py).

Under out_dir:
  spec.yaml                          the spec as run
  cells/<cell>/<run>/                config.yaml, metrics.jsonl, summary.json, as train.py writes
  cells/<cell>/summary.json          the cell's runs and their final success rates
  table.md, curves.png               tables.py (curves_episodes.png for the `curve` layout)
  timing.json                        each call's wall time and its cells' build and run times, summed
  cells/<cell>/partial/              a group stopped mid-run (SIGTERM): its state and records so far
A run is done once its summary.json exists; running the spec again into the same out_dir skips
done runs, so an interrupted sweep resumes where it stopped. A group that SIGTERM stops while it
trains keeps its state after the chunk it is in and goes on from there (the same records as an
uncut run); a group stopped otherwise restarts.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import jax
import numpy as np
import yaml
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import envs

from sacgmm_jax.experiment import config as config_lib
from sacgmm_jax.experiment import checkpoint, cli, compile_workers as compile_workers_lib
from sacgmm_jax.experiment import distributed, memory, run as run_lib, rundir, sweep_spec, tables
from sacgmm_jax.refine import settings as settings_lib, trainer


# What a sweep writes into its output directory (rundir.claim protects them).
OUTPUTS = ("spec.yaml", "cells", "table.md", "curves.png", "curves_episodes.png", "timing.json")


class Terminated(BaseException):
    """SIGTERM reached the sweep (a job's time limit, `timeout`)."""


_stop = {"training": False, "asked": False}   # set by stop_at_next_chunk, read by the group training now


def stop_at_next_chunk() -> bool:
    """For a SIGTERM handler: True if a group is training, which then stops after its chunk, keeps
    its state in cells/<cell>/partial/ and raises Terminated (in its last chunk or final
    evaluations it finishes and writes its runs first); False if none is (or it was asked
    already): the caller stops at once."""
    if not _stop["training"] or _stop["asked"]:
        return False
    _stop["asked"] = True
    return True


def _run_dir(out: Path, cell: sweep_spec.Cell, r: sweep_spec.Run) -> Path:
    return out / "cells" / cell.name / r.name


def _saved_config(d: Path, cfg_type) -> dict:
    """A finished run's config.yaml as a dict, keys added to the config since then at their defaults."""
    saved = config_lib.read_yaml(d / "config.yaml")
    try:
        return config_lib.to_dict(config_lib.apply_overrides(cfg_type(), config_lib.flatten_mapping(saved)))
    except ValueError as e:
        raise ValueError(f"{d} holds a finished run whose config no longer loads: {e}") from None


def _same_model(d: Path, env: str) -> bool:
    """The finished run in `d` ran on env's current MJCF (runs from before digests were stored pass)."""
    summary = json.loads((d / "summary.json").read_text())
    return "model" not in summary or summary["model"] == envs.model_digest(env)


def _is_done(out: Path, cell: sweep_spec.Cell, r: sweep_spec.Run) -> bool:
    d = _run_dir(out, cell, r)
    if not (d / "summary.json").exists():
        return False
    diff = run_lib.config_differences(_saved_config(d, type(r.cfg)), r.cfg)
    if diff:
        raise ValueError(f"{d} holds a finished run with a different config ({'; '.join(diff[:4])}): the spec "
                         "changed since it ran; give another --out, or --overwrite to delete the sweep's outputs")
    if not _same_model(d, r.cfg.env):
        raise ValueError(f"{d} holds a finished run made on another version of the {r.cfg.env!r} scene "
                         f"(envs/assets/ changed since it ran): use a new output directory (or delete that run)")
    return True


def _what_it_computes(cfg: dict) -> str:
    """A config as a key for runs that compute the same thing (`run.what_it_computes`)."""
    return yaml.safe_dump(run_lib.what_it_computes(config_lib.flatten_mapping(cfg)))


def _reuse(sources: list[str | Path], pending: list[tuple[sweep_spec.Cell, list[sweep_spec.Run]]], out: Path,
           cfg_type) -> list[tuple[sweep_spec.Cell, list[sweep_spec.Run]]]:
    """Copy into `out` the finished runs of other sweeps' output directories whose config equals a
    pending run's (the paper's tables share runs: Table I's are Table II's noise-on, sensor-on
    runs); returns what is still pending."""
    found: dict[str, Path] = {}
    for src in map(Path, sources):
        if not (src / "cells").is_dir():
            raise ValueError(f"--reuse {str(src)!r}: not a sweep output directory (no cells/ in it)")
        for summary in sorted((src / "cells").glob("*/*/summary.json")):
            cfg = _saved_config(summary.parent, cfg_type)
            if _same_model(summary.parent, cfg["env"]):
                found.setdefault(_what_it_computes(cfg), summary.parent)
    still, n = [], 0
    for cell, runs in pending:
        left = []
        for r in runs:
            src = found.get(_what_it_computes(config_lib.to_dict(r.cfg)))
            if src is None:
                left.append(r)
                continue
            n += 1
            if distributed.is_main():
                d = _run_dir(out, cell, r)
                shutil.copytree(src, d, dirs_exist_ok=True)
                summary = json.loads((d / "summary.json").read_text())
                summary.update(values=r.values, reused_from=str(src))
                with distributed.atomic_write(d / "summary.json", "w") as f:
                    f.write(json.dumps(summary, indent=2))
        still.append((cell, left))
        if len(left) < len(runs) and distributed.is_main():
            _write_cell_summary(out, cell)
    if n:
        print(f"reused {n} finished run(s) with the same config from {', '.join(map(str, sources))}")
    return still


def _budget(cfg: trainer.TrainConfig) -> int:
    """Decisions a run takes: interactions rounded up to whole chunks (1 for the gmm agent)."""
    if cfg.agent == "gmm":
        return 1
    return math.ceil(cfg.interactions / cfg.decisions_per_chunk) * cfg.decisions_per_chunk


def _signature(args) -> tuple:
    """What an ahead-compiled executable is specific to: the tree, and each leaf's shape, dtype and
    weak type (a Python scalar by its type: it is traced, so its value does not matter)."""
    leaves, tree = jax.tree.flatten(args)
    return tree, tuple((type(x),) if isinstance(x, (bool, int, float)) else
                       (tuple(x.shape), x.dtype, bool(getattr(x, "weak_type", False))) for x in leaves)


class _Ahead:
    """A jitted function plus executables compiled ahead of time for given argument shapes; a call
    matching none of them compiles as jit does."""

    def __init__(self, fn):
        self.fn, self.compiled = fn, {}

    def compile(self, *args):
        """Compile for `args` (arrays or ShapeDtypeStructs, with their shardings); returns the
        output's ShapeDtypeStructs."""
        traced = self.fn.trace(*args)
        self.compiled[_signature(args)] = traced.lower().compile()
        tree = jax.tree.structure(traced.out_info, is_leaf=lambda x: hasattr(x, "shape") and hasattr(x, "sharding"))
        return jax.tree.unflatten(tree, [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=a.weak_type)
                                         for a in traced.jaxpr.out_avals])

    def __call__(self, *args):
        c = self.compiled.get(_signature(args))
        return self.fn(*args) if c is None else c(*args)


class _Batched:
    """A cell's program, vmapped over runs with the run axis sharded over `mesh`."""

    def __init__(self, program: trainer.Program, mesh: Mesh):
        self.program = program
        self.build_s = 0.0  # set by run_sweep: preparing and compiling the cell, ahead of its run
        self.sharding = NamedSharding(mesh, PartitionSpec("runs"))
        out = dict(out_shardings=self.sharding)

        def start(seed, settings):
            k_init, k_demo, k_eval, k_final = jax.random.split(jax.random.key(seed), 4)  # as run.run's
            ts = program.init(k_init, settings)
            if program.add_demos is not None:
                ts = program.add_demos(ts, k_demo)
            return ts, {"eval": k_eval, "final": k_final}

        def one(agent, key, first, base, settings):
            return program.evaluate(agent, run_lib.episode_keys(key, first, program.cfg.eval_batch), base, settings)

        self.start = _Ahead(jax.jit(jax.vmap(start), **out))
        # learn is one flag for all runs (unbatched), so the chunk's cond stays a branch.
        self.chunk = _Ahead(jax.jit(jax.vmap(program.chunk, in_axes=(0, None)), donate_argnums=0, **out))
        self.fold = _Ahead(jax.jit(jax.vmap(jax.random.fold_in, in_axes=(0, None)), **out))
        self.keep_best = _Ahead(jax.jit(jax.vmap(program.keep_best), **out))
        cfg = program.cfg
        # every evaluation (final, base-GMM, periodic) in calls of eval_batch: one compiled program
        self._evaluate = _Ahead(jax.jit(jax.vmap(one, in_axes=(0, 0, None, None, 0)), **out))

    def compile_ahead(self, size: int) -> None:
        """Compile every program a group of `size` runs calls (start, chunk, evaluations, key
        folding) for those shapes, so that the sweep can do it while the previous cell runs."""
        def sharded(tree):
            return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding,
                                                               weak_type=x.weak_type), tree)

        # A group's settings differ in values only: the cell's own, stacked, give their shapes and
        # the dtypes `put` gives.
        settings = settings_lib.stack([settings_lib.RunSettings.from_config(self.program.cfg)] * size)
        settings = sharded(jax.eval_shape(lambda t: t, settings))
        ts, keys = sharded(self.start.compile(jax.ShapeDtypeStruct((size,), np.int32, sharding=self.sharding),
                                              settings))
        if self.program.spec.learns:
            out_ts = sharded(self.chunk.compile(ts, True)[0])
            if _signature(out_ts) != _signature(ts):  # a chunk's output is the next chunk's input
                self.chunk.compile(out_ts, True)
            self.fold.compile(keys["eval"], 0)
            self.keep_best.compile(ts.best_policy, ts.best_success, ts.best_decisions, ts.agent, ts.decisions,
                                   ts.best_success)
        self._evaluate.compile(ts.agent, keys["eval"], 0, True, ts.settings)

    def put(self, tree):
        """Host arrays with a leading run axis, as global arrays sharded over the mesh."""
        return distributed.to_global(tree, jax.tree.map(lambda _: self.sharding, tree))

    def evaluate(self, agent, key, episodes: int, settings, base: bool = False) -> list[dict]:
        """run._evaluate for every run: the same episode keys, in calls of eval_batch episodes."""
        succ, ret = run_lib.in_calls(lambda first: distributed.fetch(self._evaluate(agent, key, first, base, settings)),
                                     episodes, self.program.cfg.eval_batch)
        return [run_lib.eval_record(s, r) for s, r in zip(succ, ret)]


def build_cell(cfg: trainer.TrainConfig, n_runs: int, prepare: Callable, mesh: Mesh, per_device: int,
               compile_ahead: bool = True, what: str = "") -> tuple[_Batched, dict, int]:
    """A cell's program for `n_runs` runs: (its _Batched, memory.run_bytes, the group size), its
    programs compiled for that group size unless not compile_ahead."""
    batched = _Batched(prepare(cfg), mesh)
    need = memory.run_bytes(batched.program)
    size = memory.group_size(n_runs, need["total"], per_device, jax.device_count())
    if compile_ahead:
        try:
            batched.compile_ahead(size)
        except Exception as e:  # e.g. an AOT API this jax lacks: jit still compiles at first call
            print(f"{what}: compiling ahead failed ({type(e).__name__}: {e}); its programs compile at their "
                  "first call", file=sys.stderr)
    return batched, need, size


class _Group:
    """The runs of one group as the host loop (run.train_loop) drives them; padding runs are
    computed but never reported."""

    def __init__(self, batched: _Batched, n: int, keys: dict):
        self.batched, self.n, self.keys = batched, n, keys

    def chunk(self, ts, learn: bool):
        ts, metrics = self.batched.chunk(ts, learn)
        return ts, distributed.fetch(metrics)

    def counts(self, ts) -> dict[str, np.ndarray]:
        return distributed.fetch({k: getattr(ts, k) for k in run_lib.COUNTS})

    def eval_key(self, decisions: int):
        return self.batched.fold(self.keys["eval"], decisions)

    def evaluate(self, ts, key, episodes: int, base: bool = False) -> list[dict]:
        return self.batched.evaluate(ts.agent, key, episodes, ts.settings, base=base)

    def keep_best(self, ts, records: list[dict]):
        success = self.batched.put(np.array([r["success"] for r in records], np.float32))  # padded runs too
        return ts.replace(**self.batched.keep_best(ts.best_policy, ts.best_success, ts.best_decisions, ts.agent,
                                                   ts.decisions, success))


def _partial_dir(out: Path, cell: sweep_spec.Cell) -> Path:
    return out / "cells" / cell.name / "partial"


def _keep_partial(d: Path, ts, runs: list[sweep_spec.Run], size: int, decisions: int, part: dict) -> None:
    """Write a stopped group's state (orbax, as train.py's checkpoints) and, last, meta.json, the
    marker: its runs, group size, decisions, records so far, base evaluation, divergences, run time."""
    shutil.rmtree(d, ignore_errors=True)
    checkpoint.save(checkpoint.manager(d / "state", max_to_keep=1), decisions, ts)
    with distributed.atomic_write(d / "meta.json", "w") as f:
        f.write(json.dumps({"runs": [r.name for r in runs], "size": size, "decisions": decisions, **part}))


def _resume_partial(d: Path, template, runs: list[sweep_spec.Run], size: int):
    """(state on the template's devices, meta) of the group kept in `d`, if it holds these runs at
    this group size and reads back; else None (a partial state of other runs is left for its own)."""
    try:
        meta = json.loads((d / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    if meta.get("runs") != [r.name for r in runs] or meta.get("size") != size:
        return None
    try:
        _, state = checkpoint.restore_latest(checkpoint.manager(d / "state", max_to_keep=1), template)
    except Exception as e:   # none there (a TypeError on unpacking None), unreadable, or orbax's own error
        print(f"{d}: the kept state does not read back ({type(e).__name__}: {e}); the group starts again",
              file=sys.stderr)
        return None
    # the template's dtypes and shardings, so that the chunk's ahead-compiled program takes it
    state = jax.tree.map(lambda x, t: jax.device_put(jax.numpy.asarray(x, t.dtype), t.sharding)
                         if not distributed.is_key(t) else jax.device_put(x, t.sharding), state, template)
    return state, meta


def _run_group(batched: _Batched, cell: sweep_spec.Cell, runs: list[sweep_spec.Run], size: int, out: Path,
               tick: Callable[..., None], stop: Callable[[], bool], timed: dict | None = None) -> bool:
    """Train `runs` (padded to `size` with copies of the last) as one vmapped batch and write their
    outputs; False if `stop()` ended it early (nothing written but, where a SIGTERM asked for it
    (stop_at_next_chunk), the group's state in cells/<cell>/partial/, which the next call resumes;
    timed then gets "kept_at": decisions; one that resumes, "continued_from"; one that finishes,
    "groups_done" + 1). A SIGTERM in its last chunk or final evaluations: the runs are written,
    then Terminated."""
    program, cfg = batched.program, cell.cfg
    t_start = time.perf_counter()
    padded = runs + [runs[-1]] * (size - len(runs))
    settings = batched.put(settings_lib.stack([settings_lib.RunSettings.from_config(r.cfg) for r in padded]))
    seeds = batched.put(np.array([r.cfg.seed for r in padded], np.int32))
    ts, keys = batched.start(seeds, settings)
    # From here on the settings are read from ts.settings: the chunks donate ts, and jit may hand
    # the input arrays back as ts.settings, so `settings` itself can be gone.
    del settings
    group = _Group(batched, len(runs), keys)
    partial = _partial_dir(out, cell)
    kept = _resume_partial(partial, ts, runs, size) if program.spec.learns and jax.process_count() == 1 else None
    if kept is not None:
        ts, meta = kept
        records, base, diverged, run_s = meta["records"], meta["base"], meta["diverged"], meta["run_s"]
        tick(meta["decisions"] * len(runs), chunk=False)
        if timed is not None:
            timed["continued_from"] = meta["decisions"]
    else:
        records, diverged, run_s = [[] for _ in runs], None, 0.0
        base = group.evaluate(ts, keys["final"], cfg.final_eval_episodes, base=True)
        for i in range(len(runs)):
            records[i].append({"kind": "baseline", "decisions": 0, "env_steps": 0, **base[i]})

    def after_chunk(_, before: int, now: int) -> bool:
        tick((now - before) * len(runs))
        return stop() or (_stop["asked"] and now < cfg.interactions)   # after the last chunk: finish the group

    _stop["training"] = True   # to the end of the final evaluations: a SIGTERM there lets them finish
    try:
        ts, diverged, stopped = run_lib.train_loop(group, ts, cfg, program.spec.learns,
                                                   lambda i, record: records[i].append(record), after_chunk,
                                                   diverged=diverged)
        if not stopped:
            return _finish_group(batched, cell, runs, out, ts, keys, group, records, base, diverged, run_s,
                                 t_start, kept, partial, tick, timed)
    finally:
        _stop["training"] = False
    if stopped:
        if _stop["asked"]:
            if distributed.is_main() and jax.process_count() == 1:
                decisions = int(distributed.fetch(ts.decisions)[0])
                _keep_partial(partial, ts, runs, size, decisions,
                              {"records": records, "base": base, "diverged": diverged,
                               "run_s": run_s + time.perf_counter() - t_start})
                if timed is not None:
                    timed["kept_at"] = decisions
                size_b = sum(x.nbytes for x in jax.tree.leaves(ts) if hasattr(x, "nbytes"))
                print(f"\ncell {cell.name}: stopped at decision {decisions} of {cfg.interactions}; its state "
                      f"({memory.fmt(size_b)}) is kept in {partial}/ for the next call", file=sys.stderr, flush=True)
            raise Terminated("SIGTERM")
        return False


def _finish_group(batched, cell, runs, out, ts, keys, group, records, base, diverged, run_s, t_start, kept,
                  partial, tick, timed) -> bool:
    """_run_group's end: the final evaluations (last and best-evaluated policy) and the runs' outputs."""
    program, cfg = batched.program, cell.cfg
    decisions = int(distributed.fetch(ts.decisions)[0])
    final = group.evaluate(ts, keys["final"], cfg.final_eval_episodes, base=not program.spec.learns)
    selected = [None] * len(runs)
    if program.spec.learns:
        best_decisions, best_success = distributed.fetch((ts.best_decisions, ts.best_success))
        best = None   # every run's best-evaluated policy in one evaluation, where one is not its last
        if any(int(b) != decisions for b in best_decisions[:len(runs)]):
            best = group.evaluate(ts.replace(agent=trainer.best_agent(ts)), keys["final"], cfg.final_eval_episodes)
        selected = [run_lib.selected_record(lambda i=i: best[i], final[i], decisions, int(best_decisions[i]),
                                            float(best_success[i])) for i in range(len(runs))]
    env_steps = distributed.fetch(ts.env_steps)
    wall_s = run_s + time.perf_counter() - t_start
    if distributed.is_main():
        for i, r in enumerate(runs):
            _write_run(_run_dir(out, cell, r), r, records[i], final[i], base[i], decisions,
                       int(env_steps[i]), wall_s, batched.build_s, diverged[i], runs[0].name, len(runs),
                       selected[i])
        if kept is not None:
            shutil.rmtree(partial, ignore_errors=True)
    if timed is not None:
        timed["groups_done"] = timed.get("groups_done", 0) + 1
    if _stop["asked"]:   # a SIGTERM in the last chunk or the final evaluations: the runs are written
        raise Terminated("SIGTERM")
    if not program.spec.learns:
        tick(len(runs))
    return True


def _write_run(d: Path, r: sweep_spec.Run, records: list[dict], final: dict, base: dict, decisions: int,
               env_steps: int, wall_s: float, build_s: float, diverged: str | None, group: str,
               group_runs: int, selected: dict | None = None) -> None:
    cfg = r.cfg
    d.mkdir(parents=True, exist_ok=True)
    if diverged is None:
        records = records + [{"kind": "final", "decisions": decisions, "env_steps": env_steps, **final}]
        if selected is not None:
            records.append({"kind": "selected", "decisions": decisions, "env_steps": env_steps, **selected})
    (d / "config.yaml").write_text(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False))
    (d / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in records))
    summary = {
        "env": cfg.env, "agent": cfg.agent, "seed": cfg.seed, "noise": cfg.noise, "sensor": cfg.sensor,
        "interactions": decisions, "env_steps": env_steps,
        **(run_lib.final_summary(final, base, selected) if diverged is None else
           {"final": None, "base_gmm": {k: base[k] for k in run_lib.SUMMARY_KEYS}, "paired": None}),
        "diverged": diverged, "values": r.values, "model": envs.model_digest(cfg.env),
        # wall_s: the group's run; build_s: its cell's env, skill and compiles, done while the
        # previous cell ran (with compile_ahead) or, for the first cell, before
        "wall_s": wall_s, "build_s": build_s, "group": group, "group_runs": group_runs,
        "device": str(jax.devices()[0]), "device_kind": jax.devices()[0].device_kind, "devices": jax.device_count(),
        "processes": jax.process_count(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    # summary.json is the run's done marker: written last, atomically.
    with distributed.atomic_write(d / "summary.json", "w") as f:
        f.write(json.dumps(summary, indent=2))


def _write_cell_summary(out: Path, cell: sweep_spec.Cell) -> None:
    rows = []
    for r in cell.runs:
        p = _run_dir(out, cell, r) / "summary.json"
        if p.exists():
            s = json.loads(p.read_text())
            rows.append({"run": r.name, "values": r.values, "success": (s["final"] or {}).get("success"),
                         "diverged": s["diverged"]})
    done = [x["success"] for x in rows if x["success"] is not None]
    summary = {"cell": cell.name, "runs": rows, "done": len(rows), "of": len(cell.runs),
               "mean_success": float(np.mean(done)) if done else None,
               "std_success": float(np.std(done, ddof=1)) if len(done) > 1 else None}
    d = out / "cells" / cell.name
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").write_text(json.dumps(summary, indent=2))


def run_sweep(spec: sweep_spec.SweepSpec, out_dir: str | Path, *, prepare: Callable | None = None,
              progress: bool = True, memory_limit: str | None = None,
              stop_after_chunks: int | None = None, only: dict[str, list] | None = None,
              compile_ahead: bool = True, reuse: list[str | Path] = (), overwrite: bool = False,
              build_ahead: int = 1, compile_workers: int = 0) -> dict:
    """Run every cell of `spec` not yet done in out_dir, then write the table and plots.

    out_dir is locked for the sweep's life (rundir.claim: a second sweep on it stops with an error
    naming the first); its finished runs are kept and skipped, unless overwrite, which deletes
    the sweep's outputs (OUTPUTS, nothing else) first.

    prepare(cfg) -> trainer.Program builds a cell's program (default run.prepare: env, demos,
    skill). only (axis -> values, see sweep_spec.select) runs just the matching runs, to split a
    sweep over several calls or machines; the table still shows every finished run.
    stop_after_chunks interrupts the sweep after that many chunks, a GMM-only group counting as
    one (to test resuming). compile_ahead: compile each cell's programs for its group size while
    the cell before it runs (False: each program compiles at its first call, as jit does).
    build_ahead: how many cells are built (and compiled) at once, in threads, ahead of the one
    running (the same records either way); builds at once share Python's lock, and on an H200
    each took 2-3.6 times its time alone (BENCHMARKS.md, "Sweeps"), so 1 is the default.
    reuse: other sweeps' output directories whose finished runs with the same config are copied
    in instead of run again (counted as skipped). compile_workers: processes that compile the
    cells after the first into the persistent compilation cache (compile_workers.py; the same
    records either way); they need that cache on and `prepare` importable (a module-level function).
    Returns {"cells": n, "runs": n, "skipped": runs already done, "wall_s": s, "stopped": bool}.
    """
    if not (isinstance(build_ahead, int) and build_ahead >= 1):
        raise ValueError(f"build_ahead must be an integer >= 1, got {build_ahead!r}")
    out = Path(out_dir)
    lock = rundir.claim(out, OUTPUTS, "overwrite" if overwrite else "resume", what="sweep") \
        if distributed.is_main() else None
    try:
        return _run_sweep(spec, out, prepare or run_lib.prepare, progress, memory_limit, stop_after_chunks,
                          only, compile_ahead, reuse, build_ahead, compile_workers)
    finally:
        if lock is not None:
            lock.release()


def _write_timing(out: Path, wall_s: float, cells: dict[str, dict], cut: str | None = None) -> None:
    """Add this sweep call's wall time and its cells' build and run times to out/timing.json,
    which sums the calls that made the sweep (a sweep split over calls or machines):
    {"device", "wall_s" (sum over calls), "cells": {cell: {"build_s", "run_s"}}, "calls": [...]}.
    run_s: the cell's group walls (its runs and evaluations); build_s: its env, skill and compiles,
    done while the cell before it ran except for a call's first cell. cells[c]["runs"]: the runs
    it ran. A call only runs runs that are not finished on disk, so an earlier call's entry for a
    cell that shares a run with this call's (or names no runs) timed runs since deleted: it is
    marked "superseded" and left out of the sums, and so is the wall of a call left with none;
    unless the entry kept its state at decision d (its "kept_at") and this call's went on from
    there ("continued_from" d): then it is the first part of the same runs, marked "continued",
    and summed (and so are the entries it continued).
    cut: why the call ended before its last cell (its wall then counts up to that moment, the
    cell it cut included)."""
    path = out / "timing.json"
    old = json.loads(path.read_text()) if path.is_file() else {"calls": []}
    device = f"{jax.device_count()} x {jax.devices()[0].device_kind}"
    for c in old["calls"]:
        for name, t in c["cells"].items():
            if name in cells and ("runs" not in t or set(t["runs"]) & set(cells[name].get("runs", ()))):
                going_on = cells[name].get("continued_from")
                if going_on is not None and (t.get("continued") or t.get("kept_at") == going_on):
                    t["continued"] = True   # the part of the runs that this call went on with
                else:
                    t["superseded"] = True
    calls = old["calls"] + [{"device": device, "wall_s": wall_s, "cells": cells,
                             "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                             **({"cut": cut} if cut else {})}]
    merged, live = {}, []
    for c in calls:
        kept = {n: t for n, t in c["cells"].items() if not t.get("superseded")}
        if kept:
            live.append(c)
        for name, t in kept.items():
            m = merged.setdefault(name, {"build_s": 0.0, "run_s": 0.0})
            m["build_s"] += t["build_s"]
            m["run_s"] += t["run_s"]
    timing = {**old, "device": ", ".join(sorted({c["device"] for c in live})),   # other keys (a note) kept
              "wall_s": sum(c["wall_s"] for c in live), "cells": merged, "calls": calls}
    with distributed.atomic_write(path, "w") as f:
        f.write(json.dumps(timing, indent=2))


def _cell_time(batched: _Batched, t_run: float, runs: list[sweep_spec.Run], marks: dict) -> dict:
    """A cell's entry in this call's timing.json: its build and run time, the runs it ran, and
    where it kept or resumed a group's state (_run_group's marks)."""
    return {"build_s": batched.build_s, "run_s": time.perf_counter() - t_run, "runs": sorted(r.name for r in runs),
            **{k: marks[k] for k in ("kept_at", "continued_from") if k in marks}}


def _run_sweep(spec, out: Path, prepare, progress, memory_limit, stop_after_chunks, only, compile_ahead,
               reuse, build_ahead, compile_workers) -> dict:
    t_call = time.perf_counter()
    cells = sweep_spec.expand(spec)
    selected = sweep_spec.select(spec, cells, only or {})
    chosen = {id(r) for r in selected}   # the same Run objects as in cells; no deep config compares
    pending = [(c, [r for r in c.runs if id(r) in chosen and not _is_done(out, c, r)]) for c in cells]
    if distributed.is_main():   # after the finished runs are checked, so a refused spec leaves the old one
        (out / "spec.yaml").write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False))
    if reuse:
        pending = _reuse(reuse, pending, out, type(cells[0].cfg))
    n_runs = len(selected)
    n_pending = sum(len(p) for _, p in pending)
    mesh = Mesh(np.array(jax.devices()), ("runs",))
    per_device, source = memory.device_budget(memory_limit)
    if n_pending < n_runs:
        print(f"sweep {spec.name}: resuming, {n_runs - n_pending} of {n_runs} runs already done in {out}")
    if progress and distributed.is_main():
        print(f"sweep {spec.name}: {cli.compile_cache_line()}", file=sys.stderr, flush=True)

    bar = None
    if progress and distributed.is_main():
        from tqdm import tqdm

        total = sum(_budget(r.cfg) for r in selected)
        done = total - sum(_budget(r.cfg) for _, p in pending for r in p)
        bar = tqdm(total=total, initial=done, unit="dec", dynamic_ncols=True, desc=spec.name)
    chunks = {"n": 0}

    def tick(n: int, chunk: bool = True) -> None:
        chunks["n"] += chunk
        if bar is not None:
            bar.update(n)

    def stop() -> bool:
        return stop_after_chunks is not None and chunks["n"] >= stop_after_chunks

    t0, stopped = time.perf_counter(), False
    _stop.update(training=False, asked=False)
    todo = [(c, r) for c, r in pending if r]
    # Other processes compile the cells after the first into the persistent cache (compile_workers.py);
    # a cell's build here waits for its worker, then loads its programs from the cache.
    workers = compile_workers_lib.start(compile_workers, [(c.name, c.cfg, len(r)) for c, r in todo[1:]],
                                        prepare, per_device)

    def build(cell: sweep_spec.Cell, runs: list[sweep_spec.Run]):
        t_build = time.perf_counter()
        workers.wait_for(cell.name)
        batched, need, size = build_cell(cell.cfg, len(runs), prepare, mesh, per_device, compile_ahead,
                                         f"sweep {spec.name}: cell {cell.name}")
        batched.build_s = time.perf_counter() - t_build
        return batched, need, size

    timed: dict[str, dict] = {}   # cell -> its build and run time in this call (timing.json)
    # build_ahead cells ahead: their programs are built and compiled (host work) while the
    # current cell runs, a cell's build starting as the cell build_ahead before it starts to run.
    ahead = ThreadPoolExecutor(max_workers=build_ahead)
    try:
        built = [ahead.submit(build, *todo[k]) for k in range(min(build_ahead, len(todo)))]
        for k, (cell, runs) in enumerate(todo):
            if bar is not None:
                bar.set_postfix_str(cell.name)
            batched, need, size = built[k].result()
            built[k] = None   # the cell's program lives as long as it runs, not to the sweep's end
            if k + build_ahead < len(todo):
                built.append(ahead.submit(build, *todo[k + build_ahead]))
            groups = [runs[i:i + size] for i in range(0, len(runs), size)]
            if len(groups) > 1:
                print(f"sweep {spec.name}: cell {cell.name}: {len(runs)} runs x {memory.fmt(need['total'])} "
                      f"(buffer {memory.fmt(need['buffer'])}) exceed {memory.fmt(per_device)} x {jax.device_count()} "
                      f"device(s) ({source}); running {len(groups)} groups of {size}")
            t_run, marks = time.perf_counter(), {}
            try:
                for group in groups:
                    if not _run_group(batched, cell, group, size, out, tick, stop, marks):
                        stopped = True
                        break
            except Terminated:
                if "kept_at" in marks or "groups_done" in marks:   # this call's part of the cell
                    timed[cell.name] = _cell_time(batched, t_run, runs, marks)
                    if distributed.is_main():
                        _write_cell_summary(out, cell)
                raise
            if distributed.is_main():
                _write_cell_summary(out, cell)
                if not stopped:
                    shutil.rmtree(_partial_dir(out, cell), ignore_errors=True)   # one of other runs, if any
            if stopped:
                break
            timed[cell.name] = _cell_time(batched, t_run, runs, marks)
    except BaseException as e:   # a SIGTERM (sweep.py), Ctrl-C or an error: the cells it finished keep their times
        ahead.shutdown(wait=False, cancel_futures=True)   # a build compiling now is not waited for
        workers.close()
        if timed and distributed.is_main():
            _write_timing(out, time.perf_counter() - t_call, timed, cut=f"{type(e).__name__}: {e}".rstrip(": "))
        raise
    ahead.shutdown()
    workers.close()
    if bar is not None:
        bar.close()
    if not stopped and distributed.is_main():
        tables.write(spec, cells, out)
    if timed and distributed.is_main():   # the cells this call finished, if it stopped early too
        _write_timing(out, time.perf_counter() - t_call, timed)
    return {"cells": len(cells), "runs": n_runs, "skipped": n_runs - n_pending,
            "wall_s": time.perf_counter() - t0, "stopped": stopped}
