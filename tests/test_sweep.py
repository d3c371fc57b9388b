"""Sweeps: vmapped runs equal separate runs, resume, tables, bad specs, sharding over 4 devices
(in one process, and in two).

The runs use the physics-free point env (point_env.py) so that the handful of programs this file
compiles take seconds each; the trainer's own tests cover the MJX envs.
"""
import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import envs
import multiprocess
import point_env
from point_env import linear_skill
from sacgmm_jax.experiment import memory, run as run_lib, sweep, sweep_spec
from sacgmm_jax.refine import trainer

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
BASE = {"env": "point", "num_envs": 2, "interactions": 8, "window": 4, "updates_per_iteration": 2, "warmup": 2,
        "buffer_capacity": 256, "chunk_iterations": 1, "eval_every": 4, "eval_episodes": 2,
        "final_eval_episodes": 4, "episode_steps": 16, "image_size": 16,
        "sensor": False, "cache_dir": "", "sac.batch_size": 8, "sac.latent_dim": 4, "sac.hidden": [16, 16]}
# Three cells (gmm, sacgmm, sac with expert demos), each 2 seeds x 2 settings of every vmapped kind
# (noise, SAC hparam, delta scale).
SPEC = {"name": "point", "table": "table1", "base": {**BASE, "demo_episodes": 2},
        "axes": {"agent": ["gmm", "sacgmm", "sac"], "seed": [0, 1],
                 "setting": [{"noise": 0.01, "sac.actor_lr": 3e-4, "delta.mean_scale": 0.01},
                             {"noise": 0.0, "sac.actor_lr": 1e-3, "delta.mean_scale": 0.02}]}}
TIMING = {"chunk_s", "env_steps_per_s"}


def point_prepare(calls=None):
    skill = linear_skill()

    def prepare(cfg):
        if calls is not None:
            calls.append(cfg)
        return trainer.build(cfg, point_env.PointEnv(**cfg.env_overrides()), skill)

    return prepare


def run_point_sweep(spec: dict, out: str, **kw) -> dict:
    """Entry point for the sharded subprocesses."""
    with point_env.registered():
        return sweep.run_sweep(sweep_spec.SweepSpec.from_dict(spec), out, prepare=point_prepare(), progress=False, **kw)


@pytest.fixture(scope="module")
def point():
    with point_env.registered():
        yield


@pytest.fixture(scope="module")
def swept(point, tmp_path_factory):
    """SPEC run with room for 2 runs at a time, interrupted in the sacgmm cell, then resumed."""
    out = tmp_path_factory.mktemp("sweep")
    spec = sweep_spec.SweepSpec.from_dict(SPEC)
    cells = sweep_spec.expand(spec)
    need = memory.run_bytes(point_prepare()(cells[1].cfg))["total"]
    limit = str(int(2.5 * need / memory.BUDGET_FRACTION))
    calls_first, calls_resume, log = [], [], io.StringIO()
    with contextlib.redirect_stdout(log):
        first = sweep.run_sweep(spec, out, prepare=point_prepare(calls_first), progress=False,
                                    memory_limit=limit, stop_after_chunks=2)
        gmm_mtimes = {p: p.stat().st_mtime_ns for p in (out / "cells" / cells[0].name).rglob("*.json*")}
        resumed = sweep.run_sweep(spec, out, prepare=point_prepare(calls_resume), progress=False,
                                      memory_limit=limit)
    return {"out": out, "cells": cells, "first": first, "resumed": resumed, "calls_first": calls_first,
            "calls_resume": calls_resume, "gmm_mtimes": gmm_mtimes, "log": log.getvalue()}


def records(path: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING}
            for line in (path / "metrics.jsonl").read_text().splitlines()]


def assert_same_records(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys(), (x, y)
        for k in x:
            if isinstance(x[k], float):
                np.testing.assert_allclose(x[k], y[k], rtol=1e-5, atol=1e-6, err_msg=f"{k} in {x}")
            else:
                assert x[k] == y[k], (k, x, y)


def test_spec_splits_vmapped_and_compiled_axes(point):
    cells = sweep_spec.expand(sweep_spec.SweepSpec.from_dict(SPEC))
    assert [c.name for c in cells] == ["agent-gmm", "agent-sacgmm", "agent-sac"]
    assert [r.name for r in cells[1].runs] == [
        "seed-0__noise-0.01__sac.actor_lr-0.0003__delta.mean_scale-0.01",
        "seed-0__noise-0.0__sac.actor_lr-0.001__delta.mean_scale-0.02",
        "seed-1__noise-0.01__sac.actor_lr-0.0003__delta.mean_scale-0.01",
        "seed-1__noise-0.0__sac.actor_lr-0.001__delta.mean_scale-0.02"]
    r = cells[1].runs[1].cfg
    assert (r.noise, r.sac.actor_lr, r.delta.mean_scale, r.seed) == (0.0, 1e-3, 0.02, 0)
    # env / agent YAML layers apply as in train.py (configs/agents/sacgmm.yaml), then base.
    assert r.delta.cov_scale == 0.1 and r.interactions == 8


def test_every_paper_spec_expands():
    for name, n_cells, n_runs in [("table1", 8, 40), ("table2", 14, 140), ("table3", 4, 20),
                                  ("door", 7, 35), ("lever_depth", 1, 5), ("lever_depth_label", 1, 5),
                                  ("tiny", 2, 8)]:
        cells = sweep_spec.expand(sweep_spec.SweepSpec.load(ROOT / "configs" / "sweeps" / f"{name}.yaml"))
        assert (len(cells), sum(len(c.runs) for c in cells)) == (n_cells, n_runs), name


def test_timing_sums_the_calls_that_finished_cells(swept):
    """timing.json: the interrupted call's finished cell (the GMM), then the resumed call's, each
    with its build and run time, and the sweep's wall time summed over the two calls."""
    t = json.loads((swept["out"] / "timing.json").read_text())
    names = [c.name for c in swept["cells"]]
    assert [sorted(c["cells"]) for c in t["calls"]] == [[names[0]], sorted(names[1:])]
    assert sorted(t["cells"]) == sorted(names)
    assert t["wall_s"] == pytest.approx(sum(c["wall_s"] for c in t["calls"]))
    assert all(c["run_s"] > 0 and c["build_s"] > 0 for c in t["cells"].values())
    assert t["calls"][1]["wall_s"] >= sum(t["calls"][1]["cells"][n]["run_s"] for n in names[1:])
    assert t["device"] == f"{jax.device_count()} x {jax.devices()[0].device_kind}"


def test_a_cut_call_keeps_the_times_of_the_cells_it_finished(point, tmp_path):
    """A call ended by a signal (sweep.py turns SIGTERM into an exception) or an error while it
    builds its second cell writes timing.json with its first cell, marked as cut, and re-raises;
    the next call runs only the cell it cut."""
    spec = sweep_spec.SweepSpec.from_dict({**SPEC, "axes": {**SPEC["axes"], "agent": ["gmm", "sacgmm"]}})
    prepare = point_prepare()

    def cut_at_sacgmm(cfg):
        if cfg.agent == "sacgmm":
            raise KeyboardInterrupt
        return prepare(cfg)

    with contextlib.redirect_stdout(io.StringIO()), pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, tmp_path, prepare=cut_at_sacgmm, progress=False)
    t = json.loads((tmp_path / "timing.json").read_text())
    assert [sorted(c["cells"]) for c in t["calls"]] == [["agent-gmm"]]
    assert t["calls"][0]["cut"] == "KeyboardInterrupt" and t["wall_s"] == t["calls"][0]["wall_s"] > 0
    calls = []
    with contextlib.redirect_stdout(io.StringIO()):
        sweep.run_sweep(spec, tmp_path, prepare=point_prepare(calls), progress=False)
    assert [c.agent for c in calls] == ["sacgmm"]
    t = json.loads((tmp_path / "timing.json").read_text())
    assert sorted(t["cells"]) == ["agent-gmm", "agent-sacgmm"] and "cut" not in t["calls"][1]


@pytest.mark.parametrize("at_chunk", [6, 4, "final"])
def test_a_sigterm_mid_group_keeps_its_state_and_the_next_call_goes_on(swept, tmp_path, monkeypatch, at_chunk):
    """sweep.py's SIGTERM handler, reached while a group trains (the second group's second chunk
    of 4): the group stops after that chunk, keeps its state and records in cells/<cell>/partial/
    and the call raises Terminated; the next call goes on from that decision (no baseline
    evaluation, no chunk again) and writes the records the uncut sweep wrote; timing.json sums
    both calls' parts of the cell. Reached in a group's last chunk (the first group's 4th) or in
    its final evaluations, the group finishes and writes its runs, then the call ends."""
    import importlib.util
    import signal

    spec_dict = {**SPEC, "axes": {**SPEC["axes"], "agent": ["sacgmm"]}}
    spec = sweep_spec.SweepSpec.from_dict(spec_dict)
    cell = sweep_spec.expand(spec)[0]
    need = memory.run_bytes(point_prepare()(cell.cfg))["total"]
    limit = str(int(2.5 * need / memory.BUDGET_FRACTION))   # groups of 2, as `swept`'s
    cli = importlib.util.spec_from_file_location("sweep_cli", ROOT / "sweep.py")
    sweep_cli = importlib.util.module_from_spec(cli)
    cli.loader.exec_module(sweep_cli)
    chunks, evaluations, sent = [], [], []
    chunk, evaluate = sweep._Group.chunk, sweep._Group.evaluate

    def chunk_then_sigterm(self, ts, learn):
        out = chunk(self, ts, learn)
        chunks.append(int(jax.device_get(out[0].decisions)[0]))
        if len(chunks) == at_chunk and not sent:   # in the first call only
            sent.append(os.kill(os.getpid(), signal.SIGTERM))
        return out

    def counted_evaluate(self, ts, key, episodes, base=False):
        evaluations.append(base)
        if at_chunk == "final" and episodes == cell.cfg.final_eval_episodes and not base and not sent:
            sent.append(os.kill(os.getpid(), signal.SIGTERM))   # the first group's final evaluation
        return evaluate(self, ts, key, episodes, base)

    monkeypatch.setattr(sweep._Group, "chunk", chunk_then_sigterm)
    monkeypatch.setattr(sweep._Group, "evaluate", counted_evaluate)
    before = signal.signal(signal.SIGTERM, sweep_cli._on_sigterm)
    try:
        with contextlib.redirect_stdout(io.StringIO()), pytest.raises(sweep.Terminated):
            sweep.run_sweep(spec, tmp_path, prepare=point_prepare(), progress=False, memory_limit=limit)
    finally:
        signal.signal(signal.SIGTERM, before)
    partial = tmp_path / "cells" / cell.name / "partial"
    done = sorted(p.parent.name for p in (tmp_path / "cells" / cell.name).glob("*/summary.json"))
    assert done == sorted(r.name for r in cell.runs[:2])   # the first group finished before the signal
    t = json.loads((tmp_path / "timing.json").read_text())
    assert t["calls"][0]["cut"] == "Terminated: SIGTERM" and cell.name in t["calls"][0]["cells"]
    if at_chunk in (4, "final"):
        assert not partial.exists() and "kept_at" not in t["calls"][0]["cells"][cell.name]
        chunks.clear(), evaluations.clear()
        with contextlib.redirect_stdout(io.StringIO()):
            sweep.run_sweep(spec, tmp_path, prepare=point_prepare(), progress=False, memory_limit=limit)
        assert chunks == [2, 4, 6, 8] and evaluations.count(True) == 1   # the second group, from the start
        for r in cell.runs:
            assert_same_records(records(tmp_path / "cells" / cell.name / r.name),
                                records(swept["out"] / "cells" / cell.name / r.name))
        return
    meta = json.loads((partial / "meta.json").read_text())
    assert meta["decisions"] == 4 and meta["runs"] == [r.name for r in cell.runs[2:]] and meta["size"] == 2
    assert t["calls"][0]["cells"][cell.name]["kept_at"] == 4
    chunks.clear(), evaluations.clear()
    with contextlib.redirect_stdout(io.StringIO()):
        sweep.run_sweep(spec, tmp_path, prepare=point_prepare(), progress=False, memory_limit=limit)
    assert chunks == [6, 8] and evaluations.count(True) == 0   # from decision 4 on; the base evaluation kept
    assert not partial.exists()
    for r in cell.runs:
        assert_same_records(records(tmp_path / "cells" / cell.name / r.name),
                            records(swept["out"] / "cells" / cell.name / r.name))
    t = json.loads((tmp_path / "timing.json").read_text())
    first, second = (c["cells"][cell.name] for c in t["calls"])
    assert first.get("continued") and second["continued_from"] == 4 and not first.get("superseded")
    assert t["cells"][cell.name]["run_s"] == pytest.approx(first["run_s"] + second["run_s"])
    assert t["wall_s"] == pytest.approx(t["calls"][0]["wall_s"] + t["calls"][1]["wall_s"])


def test_timing_drops_the_times_of_rerun_runs(tmp_path):
    """A later call that runs a run an earlier call timed (deleted since, so run again) replaces
    that cell's earlier times; runs of one cell split over calls add up; an entry that names no
    runs (an older timing.json) counts as covering the whole cell."""
    write = sweep._write_timing
    write(tmp_path, 10.0, {"a": {"build_s": 1.0, "run_s": 2.0, "runs": ["s0", "s1"]}})
    write(tmp_path, 20.0, {"b": {"build_s": 3.0, "run_s": 4.0, "runs": ["s0"]}})
    write(tmp_path, 30.0, {"b": {"build_s": 5.0, "run_s": 6.0, "runs": ["s1"]}})
    t = json.loads((tmp_path / "timing.json").read_text())
    assert t["cells"] == {"a": {"build_s": 1.0, "run_s": 2.0}, "b": {"build_s": 8.0, "run_s": 10.0}}
    assert t["wall_s"] == 60.0
    write(tmp_path, 40.0, {"a": {"build_s": 7.0, "run_s": 8.0, "runs": ["s1"]}})
    t = json.loads((tmp_path / "timing.json").read_text())
    assert t["cells"]["a"] == {"build_s": 7.0, "run_s": 8.0} and t["wall_s"] == 90.0
    assert t["calls"][0]["cells"]["a"]["superseded"] is True and len(t["calls"]) == 4
    legacy = {"calls": [{"device": "x", "wall_s": 5.0, "cells": {"c": {"build_s": 1.0, "run_s": 1.0}}}], "note": "n"}
    (tmp_path / "timing.json").write_text(json.dumps(legacy))
    write(tmp_path, 6.0, {"c": {"build_s": 2.0, "run_s": 3.0, "runs": ["s0"]}})
    t = json.loads((tmp_path / "timing.json").read_text())
    assert t["cells"] == {"c": {"build_s": 2.0, "run_s": 3.0}} and t["wall_s"] == 6.0 and t["note"] == "n"
    assert t["device"] == f"{jax.device_count()} x {jax.devices()[0].device_kind}"


@pytest.mark.parametrize("agent", ["sacgmm", "sac"])
def test_vmapped_sweep_equals_separate_runs(swept, tmp_path, agent):
    out = swept["out"]
    cell = next(c for c in swept["cells"] if c.cfg.agent == agent)
    prepare = point_prepare()
    for setting in SPEC["axes"]["setting"]:  # one program per setting; seeds share it, as alone
        runs = [r for r in cell.runs if r.values["noise"] == setting["noise"]]
        program = prepare(runs[0].cfg)
        for r in runs:
            alone = run_lib.run(r.cfg, tmp_path / r.name, progress=False, program=program)
            assert_same_records(records(out / "cells" / cell.name / r.name), records(tmp_path / r.name))
            swept_summary = json.loads((out / "cells" / cell.name / r.name / "summary.json").read_text())
            assert swept_summary["final"] == alone["final"]
            assert swept_summary["selected"] == alone["selected"]
            assert swept_summary["paired_selected"] == alone["paired_selected"]
    # The settings really differ between the runs of the cell.
    losses = {r.name: [x for x in records(out / "cells" / cell.name / r.name) if "critic_loss" in x][-1]["critic_loss"]
              for r in cell.runs[:2]}
    assert len(set(losses.values())) == 2


def test_memory_split_into_groups(swept):
    assert "running 2 groups of 2" in swept["log"] and "agent-sacgmm" in swept["log"]
    s = json.loads((swept["out"] / "cells" / "agent-sacgmm" / swept["cells"][1].runs[0].name / "summary.json").read_text())
    assert s["group_runs"] == 2


def test_interrupted_sweep_resumes_without_redoing_finished_cells(swept):
    assert swept["first"]["stopped"] and not swept["resumed"]["stopped"]
    assert swept["resumed"]["skipped"] == 4           # the gmm cell's runs
    # the sac cell was built (and compiled) ahead while the sacgmm cell ran, then not run
    assert [c.agent for c in swept["calls_first"]] == ["gmm", "sacgmm", "sac"]
    assert [c.agent for c in swept["calls_resume"]] == ["sacgmm", "sac"]
    gmm_dir = swept["out"] / "cells" / swept["cells"][0].name
    assert swept["gmm_mtimes"] == {p: p.stat().st_mtime_ns for p in gmm_dir.rglob("*.json*")}
    assert "resuming, 4 of 12 runs already done" in swept["log"]


@pytest.mark.parametrize("agent", ["gmm", "sacgmm"])
def test_cell_runs_on_its_ahead_compiled_programs(point, tmp_path, agent):
    """compile_ahead covers every program a group calls: running the group compiles nothing more.
    The periodic evaluations (2 episodes) run on the final ones' program (calls of 4)."""
    from jax.sharding import Mesh
    import jax

    spec = {**SPEC, "base": {**SPEC["base"], "final_eval_batch": 4}}
    cell = next(c for c in sweep_spec.expand(sweep_spec.SweepSpec.from_dict(spec)) if c.cfg.agent == agent)
    assert (cell.cfg.eval_episodes, cell.cfg.eval_batch) == (2, 4)
    batched = sweep._Batched(point_prepare()(cell.cfg), Mesh(np.array(jax.devices()), ("runs",)))
    runs = list(cell.runs[:3])
    batched.compile_ahead(4)
    assert sweep._run_group(batched, cell, runs, 4, tmp_path, lambda n: None, lambda: False)
    jitted = [batched.start, batched.chunk, batched.fold, batched._evaluate]
    assert [f.fn._cache_size() for f in jitted] == [0] * len(jitted) and len(batched._evaluate.compiled) == 1
    assert all(f.compiled for f in jitted if agent == "sacgmm" or f not in (batched.chunk, batched.fold))
    assert len(list(tmp_path.rglob("summary.json"))) == 3


def test_cells_built_at_once_give_the_same_runs(swept, tmp_path):
    """build_ahead=2 builds and compiles the gmm and sacgmm cells at once: every run's records are
    those of the sweep built one cell ahead."""
    spec = sweep_spec.SweepSpec.from_dict({**SPEC, "axes": {**SPEC["axes"], "agent": ["gmm", "sacgmm"]}})
    need = memory.run_bytes(point_prepare()(swept["cells"][1].cfg))["total"]
    calls = []
    with contextlib.redirect_stdout(io.StringIO()):
        sweep.run_sweep(spec, tmp_path, prepare=point_prepare(calls), progress=False,
                        memory_limit=str(int(2.5 * need / memory.BUDGET_FRACTION)), build_ahead=2)
    assert [c.agent for c in calls] == ["gmm", "sacgmm"]
    for cell in swept["cells"][:2]:
        for r in cell.runs:
            assert_same_records(records(tmp_path / "cells" / cell.name / r.name),
                                records(swept["out"] / "cells" / cell.name / r.name))
    with pytest.raises(ValueError, match="build_ahead must be an integer >= 1, got 0"):
        sweep.run_sweep(spec, tmp_path / "none", prepare=point_prepare(), progress=False, build_ahead=0)


def prepare_point(cfg):
    """point_prepare's programs from a module-level function, which compile workers can import."""
    return trainer.build(cfg, point_env.PointEnv(**cfg.env_overrides()), linear_skill())


WORKED_SWEEP = """
import json, sys
import jax
from sacgmm_jax.experiment import cli, sweep, sweep_spec
import point_env, test_sweep
hits = []
jax.monitoring.register_event_listener(lambda event, **kw: hits.append(event) if event.endswith("cache_hits") else None)
cli.use_compile_cache(sys.argv[1])
spec, out, limit = json.loads(sys.argv[2]), sys.argv[3], sys.argv[4]
with point_env.registered():
    sweep.run_sweep(sweep_spec.SweepSpec.from_dict(spec), out, prepare=test_sweep.prepare_point, progress=False,
                    memory_limit=limit, compile_workers=2)
print(len(hits))
"""


def test_compile_workers_fill_the_cache_the_sweep_loads_from(swept, tmp_path):
    """Of two workers asked for, one is given the cell after the first (sacgmm) and compiles it
    while the sweep builds the gmm cell; the sweep's build of it loads its programs from the
    cache, and the runs' records are those of the sweep that compiled them itself."""
    need = memory.run_bytes(point_prepare()(swept["cells"][1].cfg))["total"]
    env = {**os.environ, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_ENABLE_COMPILATION_CACHE": "true",
           "JAX_PLATFORMS": "cpu"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TESTS), str(ROOT), os.environ.get("PYTHONPATH")]))
    spec = {**SPEC, "axes": {**SPEC["axes"], "agent": ["gmm", "sacgmm"]}}
    # A relative cache directory, as sweep.py's default: its path is part of a GPU program's cache
    # key (XLA's autotuning cache in it), so the workers must be given it as the sweep has it.
    r = subprocess.run([sys.executable, "-c", WORKED_SWEEP, "cache", json.dumps(spec),
                        str(tmp_path / "out"), str(int(2.5 * need / memory.BUDGET_FRACTION))],
                       env=env, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "compile worker 0: cell agent-sacgmm compiled" in r.stderr and "compile worker 1" not in r.stderr, \
        r.stderr[-3000:]
    # the sacgmm cell's start, chunk, fold_in, keep_best and evaluation
    assert int(r.stdout.split()[-1]) >= 4, r.stdout
    for cell in swept["cells"][:2]:
        for run in cell.runs:
            assert_same_records(records(tmp_path / "out" / "cells" / cell.name / run.name),
                                records(swept["out"] / "cells" / cell.name / run.name))


def test_compile_workers_refuse_what_they_cannot_do(point, tmp_path):
    spec = sweep_spec.SweepSpec.from_dict({**SPEC, "axes": {**SPEC["axes"], "agent": ["gmm", "sacgmm"]}})
    with pytest.raises(ValueError, match="compile_workers must be an integer >= 0, got -1"):
        sweep.run_sweep(spec, tmp_path / "a", prepare=prepare_point, progress=False, compile_workers=-1)
    before = jax.config.jax_compilation_cache_dir, jax.config.jax_enable_compilation_cache
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        with pytest.raises(ValueError, match="fill the persistent compilation cache, which is off"):
            sweep.run_sweep(spec, tmp_path / "b", prepare=prepare_point, progress=False, compile_workers=1)
        # read, never used: the refusal comes before any compile
        jax.config.update("jax_compilation_cache_dir", str(tmp_path / "cache"))
        jax.config.update("jax_enable_compilation_cache", True)
        with pytest.raises(ValueError, match="need a prepare function they can import"):
            sweep.run_sweep(spec, tmp_path / "c", prepare=point_prepare(), progress=False, compile_workers=1)
    finally:
        jax.config.update("jax_compilation_cache_dir", before[0])
        jax.config.update("jax_enable_compilation_cache", before[1])


def test_reuse_copies_runs_with_the_same_config_from_another_sweep(swept, tmp_path):
    """Table I's runs are inside Table II's: a sweep given --reuse runs none of them again."""
    spec = {"name": "point_subset", "table": "table1",
            "base": {**BASE, "demo_episodes": 2, "noise": 0.01, "sac.actor_lr": 3e-4, "delta.mean_scale": 0.01},
            "axes": {"agent": ["gmm", "sacgmm"], "seed": [0, 1]}}
    calls = []
    result = sweep.run_sweep(sweep_spec.SweepSpec.from_dict(spec), tmp_path, prepare=point_prepare(calls),
                                 progress=False, reuse=[swept["out"]])
    assert calls == [] and result["skipped"] == 4
    source = {(r.values["agent"], r.values["seed"]): swept["out"] / "cells" / c.name / r.name
              for c in swept["cells"] for r in c.runs if r.cfg.noise == 0.01}
    for cell in sweep_spec.expand(sweep_spec.SweepSpec.from_dict(spec)):
        for r in cell.runs:
            d = tmp_path / "cells" / cell.name / r.name
            src = source[(r.values["agent"], r.values["seed"])]
            assert records(d) == records(src)
            summary = json.loads((d / "summary.json").read_text())
            assert summary["reused_from"] == str(src) and summary["values"] == r.values
    assert "(n=2)" in (tmp_path / "table.md").read_text()
    # the GMM does not read the sensor, so its sensor-off runs stand for its sensor-on ones; a
    # learner's do not
    spec = {**spec, "name": "point_sensor", "base": {**spec["base"], "sensor": True}}
    calls = []
    result = sweep.run_sweep(sweep_spec.SweepSpec.from_dict(spec), tmp_path / "sensor", prepare=point_prepare(calls),
                             progress=False, reuse=[swept["out"]], only={"agent": ["gmm"]})
    assert calls == [] and result["skipped"] == 2
    assert run_lib.what_it_computes({"agent": "sacgmm", "sensor": True}) != run_lib.what_it_computes(
        {"agent": "sacgmm", "sensor": False})
    with pytest.raises(ValueError, match="not a sweep output directory"):
        sweep.run_sweep(sweep_spec.SweepSpec.from_dict(spec), tmp_path / "other", prepare=point_prepare(),
                            progress=False, reuse=[tmp_path / "cells"])


def test_tiny_sweep_writes_its_table(swept):
    md = (swept["out"] / "table.md").read_text()
    assert "| Model | point |" in md and all(f"| {m} |" in md for m in ("GMM", "SAC", "SAC-GMM")) and "(n=4)" in md
    assert (swept["out"] / "curves.png").stat().st_size > 1000
    cell = json.loads((swept["out"] / "cells" / "agent-sacgmm" / "summary.json").read_text())
    assert cell["done"] == cell["of"] == 4


def test_changed_spec_in_same_out_dir_is_an_error(swept):
    spec = dict(SPEC, base={**BASE, "episode_steps": 20})
    with pytest.raises(ValueError, match="different config .*the spec changed"):
        sweep.run_sweep(sweep_spec.SweepSpec.from_dict(spec), swept["out"], prepare=point_prepare(), progress=False)


def test_run_made_on_an_edited_scene_is_not_taken_for_done(swept, tmp_path, monkeypatch):
    out = tmp_path / "copy"
    shutil.copytree(swept["out"], out)
    summary = json.loads(next((out / "cells").glob("*/*/summary.json")).read_text())
    assert "model" in summary                   # None here: the point env has no MJCF
    monkeypatch.setattr(sweep.envs, "model_digest", lambda name: "0123456789ab")
    spec = sweep_spec.SweepSpec.from_dict(SPEC)
    with pytest.raises(ValueError, match="another version of the 'point' scene"):
        sweep.run_sweep(spec, out, prepare=point_prepare(), progress=False)
    # nor is it reused by another sweep
    pending = [(c, list(c.runs)) for c in sweep_spec.expand(spec)]
    assert sweep._reuse([out], pending, tmp_path / "new", type(pending[0][0].cfg)) == pending


def test_model_digest_ignores_comments_and_layout(tmp_path, monkeypatch):
    lever = (envs.base.ASSETS / "lever.xml").read_text()
    digest = envs.model_digest("lever")
    assert digest is not None and len(digest) == 12 and digest != envs.model_digest("door")
    monkeypatch.setattr(envs.LeverEnv, "assets", tmp_path)
    (tmp_path / "lever.xml").write_text("<!-- a note -->\n" + lever.replace("\n", "\n\n"))
    assert envs.model_digest("lever") == digest
    (tmp_path / "lever.xml").write_text(lever.replace('size="0.005 0.02 0.025"', 'size="0.005 0.01 0.025"'))
    assert envs.model_digest("lever") != digest
    (tmp_path / "lever.xml").write_text(lever)
    assert envs.model_digest("lever") == digest
    monkeypatch.setattr(envs.LeverEnv, "behaviour_version", envs.LeverEnv.behaviour_version + 1)
    assert envs.model_digest("lever") != digest  # same MJCF, code that measures something else
    with pytest.raises(ValueError, match="unknown env 'kitchen'"):
        envs.model_digest("kitchen")


def test_only_runs_the_selected_runs(point, tmp_path):
    calls = []
    spec = sweep_spec.SweepSpec.from_dict(SPEC)
    result = sweep.run_sweep(spec, tmp_path, prepare=point_prepare(calls), progress=False,
                                 only={"agent": ["gmm"], "seed": [1]})
    assert [c.agent for c in calls] == ["gmm"] and result["runs"] == 2
    done = sorted(p.parent.name for p in (tmp_path / "cells").rglob("*/summary.json") if p.parent.parent.name != "cells")
    assert done == sorted(r.name for r in sweep_spec.expand(spec)[0].runs if r.values["seed"] == 1)
    assert "(n=2)" in (tmp_path / "table.md").read_text()
    cfg_file = next((tmp_path / "cells").rglob("*/config.yaml"))
    text = cfg_file.read_text()

    def still_done(saved: str) -> None:
        """With `saved` as the finished run's config.yaml the sweep skips the run."""
        cfg_file.write_text(saved)
        again = sweep.run_sweep(spec, tmp_path, prepare=point_prepare(calls), progress=False,
                                only={"agent": ["gmm"], "seed": [1]})
        assert again["skipped"] == 2 and len(calls) == 1

    # A key added to the config after a run finished takes its default there: the run stays done.
    assert "\nfinal_eval_batch: 0\n" in text
    still_done(text.replace("\nfinal_eval_batch: 0\n", "\n"))
    # A key that sets only the speed (trainer.SPEED_ONLY_KEYS) may differ: the run stays done.
    still_done(text.replace("\nfinal_eval_batch: 0\n", "\nfinal_eval_batch: 7\n"))
    # A buffer_capacity above what the run stores (8 decisions here) computes the same run; below it not.
    assert "\nbuffer_capacity: 256\n" in text
    still_done(text.replace("\nbuffer_capacity: 256\n", "\nbuffer_capacity: 100000\n"))
    cfg_file.write_text(text.replace("\nbuffer_capacity: 256\n", "\nbuffer_capacity: 4\n"))
    with pytest.raises(ValueError, match=r"different config \(buffer_capacity: 4 -> 256\)"):
        sweep.run_sweep(spec, tmp_path, prepare=point_prepare(), progress=False, only={"agent": ["gmm"], "seed": [1]})
    cfg_file.write_text(text + "retired_key: 1\n")
    with pytest.raises(ValueError, match=r"config no longer loads: unknown config key\(s\) \['retired_key'\]"):
        sweep.run_sweep(spec, tmp_path, prepare=point_prepare(), progress=False, only={"agent": ["gmm"]})
    cells = sweep_spec.expand(spec)
    for only, message in [({"env": ["point"]}, r"--only names 'env', not an axis of sweep 'point' nor a key one of its bundles sets; its axes"),
                          ({"setting": [0]}, r"cannot select on bundle axis 'setting'; select on a key it sets: \['noise'"),
                          ({"agent": ["ppo"]}, r"--only agent: value\(s\) \['ppo'\] not on the axis"),
                          ({"noise": [0.05]}, r"--only noise: value\(s\) \[0.05\] not on the axis; its values: \[0.01, 0.0\]")]:
        with pytest.raises(ValueError, match=message):
            sweep_spec.select(spec, cells, only)
    # A key a bundle sets selects like an axis (Table III's agent, inside its model bundle).
    picked = sweep_spec.select(spec, cells, {"noise": [0.0], "agent": ["sac"]})
    assert sorted(r.values["seed"] for r in picked) == [0, 1]
    assert all(r.cfg.noise == 0.0 and r.cfg.sac.actor_lr == 1e-3 and r.cfg.agent == "sac" for r in picked)


@pytest.mark.parametrize("processes", [1, 2])
def test_sharded_over_4_devices_equals_unsharded(swept, tmp_path, processes):
    """4 devices in one process, or 2 processes ("hosts") of 2 devices each."""
    # One run fewer per cell, so 3 runs are padded to 4 devices (and no sac cell, to save time).
    spec = dict(SPEC, exclude=[{"seed": 1, "noise": 0.0}, {"agent": "sac"}])
    multiprocess.run(f"import test_sweep; test_sweep.run_point_sweep({spec!r}, {str(tmp_path)!r})",
                     processes=processes, devices_per_process=4 // processes, timeout=300)
    reference = swept["out"]
    if jax.default_backend() != "cpu":  # the sharded runs are on CPU devices: compare CPU with CPU
        reference = tmp_path / "one_cpu"
        multiprocess.run(f"import test_sweep; test_sweep.run_point_sweep({spec!r}, {str(reference)!r})",
                         processes=1, devices_per_process=1, timeout=300)
    compared = 0
    for cell in swept["cells"]:
        for r in cell.runs:
            d = tmp_path / "cells" / cell.name / r.name
            if (r.values["seed"] == 1 and r.values["noise"] == 0.0) or r.values["agent"] == "sac":
                assert not d.exists()
                continue
            summary = json.loads((d / "summary.json").read_text())
            assert (summary["devices"], summary["processes"]) == (4, processes)
            assert_same_records(records(d), records(reference / "cells" / cell.name / r.name))
            compared += 1
    assert compared == 6


@pytest.mark.parametrize("change, message", [
    ({"axes": {"sede": [0, 1]}}, r"unknown axis 'sede': an axis is a config key"),
    ({"axes": {"seed": []}}, r"axis 'seed' is empty"),
    ({"axes": {"seed": 3}}, r"axis 'seed' must be a list of values, got 3"),
    ({"axes": {"seed": [0, "one"]}}, r"axis 'seed': config key 'seed' expects int, got 'one' \(str\)"),
    ({"axes": {"noise": [0.01, True]}}, r"config key 'noise' expects float, got True"),
    ({"axes": {"sensor": ["yes"]}}, r"config key 'sensor' expects bool, got 'yes'"),
    ({"axes": {"seed": [0, 0]}}, r"axis 'seed' repeats a value"),
    ({"axes": {"m": [{"agent": "sac"}, 3]}}, r"axis 'm' mixes mappings and plain values"),
    ({"axes": {"m": [{"sac.lr": 1e-3}]}}, r"unknown config key 'sac.lr' in axis 'm'"),
    ({"axes": {"agent": ["sac"], "m": [{"agent": "gmm"}]}}, r"config key 'agent' is set by two axes"),
    ({"axes": {"agent": ["ppo"]}}, r"unknown agent 'ppo'"),
    ({"axes": {"env": ["kitchen"]}}, r"unknown env 'kitchen'; valid envs"),
    ({"axes": {"noise": [-0.1]}}, r"noise must be >= 0, got -0.1"),
    ({"axes": {"seed": [0]}, "exclude": [{"seed": 0}]}, r"exclude leaves no runs"),
    ({"axes": {"seed": [0]}, "exclude": [{"sede": 0}]}, r"unknown config key 'sede' in exclude"),
    ({"axis": {"seed": [0]}}, r"unknown sweep spec key\(s\) \['axis'\]"),
    ({"axes": {}}, r"sweep spec needs 'axes'"),
    ({"table": "table9"}, r"unknown table 'table9'"),
    ({"base": {"num_envs": "4"}}, r"base: config key 'num_envs' expects int, got '4'"),
    ({"base": {"sac.ae_lr": "3e-3"}}, r"expects float, got '3e-3' \(str\); write it as 0.003"),
])
def test_bad_specs_give_clear_errors(change, message):
    data = {"name": "bad", "axes": {"seed": [0]}, **change}
    with pytest.raises(ValueError, match=message):
        sweep_spec.expand(sweep_spec.SweepSpec.from_dict(data))


def test_bad_spec_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        sweep_spec.SweepSpec.load(tmp_path / "none.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="must hold a mapping"):
        sweep_spec.SweepSpec.load(tmp_path / "list.yaml")


def test_group_size_and_memory_limits():
    assert memory.group_size(10, per_run=100, per_device=1000, n_devices=1) == 10
    assert memory.group_size(10, per_run=100, per_device=450, n_devices=1) == 4
    assert memory.group_size(3, per_run=100, per_device=1000, n_devices=4) == 4    # padded
    assert memory.group_size(10, per_run=100, per_device=250, n_devices=4) == 8
    with pytest.raises(ValueError, match="one run needs 1000 B but a device has 999 B usable"):
        memory.group_size(2, per_run=1000, per_device=999, n_devices=1)
    assert memory.parse_bytes("8GiB") == 8 * 2**30 and memory.parse_bytes("1e9") == 10**9
    with pytest.raises(ValueError, match="cannot read a memory size from 'lots'"):
        memory.parse_bytes("lots")


@pytest.mark.parametrize("name", ["table2", "table3", "door"])
def test_paper_layouts_render(name, tmp_path):
    from sacgmm_jax.experiment import tables

    spec = sweep_spec.SweepSpec.load(ROOT / "configs" / "sweeps" / f"{name}.yaml")
    cells = sweep_spec.expand(spec)
    rng = np.random.default_rng(0)
    runs = [{"cell": c.name, "run": r.name, "cfg": r.cfg, "curve": [(512, rng.uniform()), (1024, rng.uniform())],
             "summary": {"final": {"success": 0.5}, "values": r.values, "base_gmm": {"success": 0.2}}}
            for c in cells for r in c.runs]
    md, panel_of, line_of = tables._layout(spec.table, runs)
    lines = md.splitlines()
    assert all(line.count("|") == lines[0].count("|") for line in lines), md
    if name == "table2":
        assert "Peg Insertion, with noise, with tactile" in lines[0] and "Lever Sliding, no noise, no depth" in lines[0]
        gmm = next(line for line in lines if line.startswith("| GMM |"))
        assert gmm.count("x [paper x]") == 4 and "[paper 20%]" in gmm and "[paper 39%]" in gmm
        assert "50 ± 0% (n=5) [paper 86%]" in next(line for line in lines if line.startswith("| SAC-GMM |"))
        # a planned cell not yet run reads "not run", not the paper's "x" (not applicable)
        planned = [r["cfg"] for r in runs]
        part = tables._layout(spec.table, [r for r in runs if not (r["cfg"].agent == "sac" and r["cfg"].sensor)],
                              planned)[0]
        sac_line = next(line for line in part.splitlines() if line.startswith("| SAC |"))
        assert sac_line.count("not run [paper 0%]") == 4 and "x [paper" not in sac_line
        # columns come from the spec, not from what has finished: with no lever depth run done,
        # its columns stay, each entry "not run"
        part = tables._layout(spec.table, [r for r in runs if not (r["cfg"].env == "lever" and r["cfg"].sensor)],
                              planned)[0]
        head, sacgmm = part.splitlines()[0], next(x for x in part.splitlines() if x.startswith("| SAC-GMM |"))
        assert head == lines[0] and "Lever Sliding, with noise, with depth" in head
        assert sacgmm.endswith("| not run [paper 81%] | 50 ± 0% (n=5) [paper 42%] | not run [paper 52%] |"), sacgmm
    if name == "table3":
        assert "| SAC | dense | 61440 (paper 60K) |" in md and "[paper 30%]" in md and "[paper 81%]" in md
    if name == "door":
        assert lines[0] == "| Model | Door Opening, no RGB | Door Opening, with RGB |", lines[0]
        # the paper's real-robot figures where it ran them: the GMM without a sensor, SAC-GMM with the camera
        assert "| GMM | 50 ± 0% (n=5) [paper 10%] | x [paper x] |" in md, md
        assert "| SAC-GMM | 50 ± 0% (n=5) [paper -] | 50 ± 0% (n=5) [paper 90%] |" in md, md
        # the paper reports no SAC on the door: "-", not its "x" (not applicable)
        part = tables._layout(spec.table, [r for r in runs if r["cfg"].agent != "sac"], [r["cfg"] for r in runs])[0]
        assert "| SAC | not run [paper -] | not run [paper -] |" in part, part
        assert {panel_of(r["cfg"]) for r in runs} == {"Door Opening, RGB off", "Door Opening, RGB on"}
    tables.plot_curves(runs, tmp_path / "c.png", panel_of, line_of, name)
    assert (tmp_path / "c.png").stat().st_size > 1000
