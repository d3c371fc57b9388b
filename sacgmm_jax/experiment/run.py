"""The host side of training: set-up, the one host loop (`train_loop`), evaluation, outputs.

`train_loop` drives one run (`SingleRun`) or a sweep's vmapped group (sweep.py) through the
same cadence: chunk -> records -> evaluation -> NaN check.

`run(cfg, out_dir)` writes into out_dir:
  config.yaml      the full config of the run
  skill.npz        the fitted skill it refines (caches.save_skill; deploy.py loads it)
  metrics.jsonl    one record per chunk (kind "train") and per evaluation (kind "eval")
  success.png      evaluation success rate against interactions
  summary.json     final success rate with its 95% interval, the base GMM's on the same episodes,
                   and the best-evaluated policy's ("selected", the original code's model selection)
  checkpoints/     orbax checkpoints of the whole TrainState (for --resume)

With several devices the env batch (the envs' states and observations) is split over them
with a `NamedSharding` (mesh axis "envs"); the agent, the replay buffer and the counters are
replicated, so XLA runs every env on its own device and the SAC update once per device on the
gathered transitions. The same command runs on one device or many, with the same metrics; with
several processes (`distributed.initialize`, one per host) the mesh spans every host's devices,
each process runs this same loop, and process 0 writes the files.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import yaml
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import envs
from sacgmm_jax.experiment import caches, checkpoint, config as config_lib, distributed, rundir
from sacgmm_jax.refine import demo_file, trainer
from sacgmm_jax.skill import stability


class TrainingDiverged(RuntimeError):
    """A loss became NaN or inf; the run stopped (its message names the checkpoint kept, if any)."""


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def paired_difference(agent: np.ndarray, base: np.ndarray, z: float = 1.96) -> dict:
    """Agent minus base success over the same episodes (per-episode 0/1 arrays of equal length):
    the mean difference and its 95% interval from the paired differences' standard error (normal
    approximation), and the episodes only one of the two solved."""
    agent, base = np.asarray(agent, float), np.asarray(base, float)
    if agent.shape != base.shape or agent.ndim != 1 or len(agent) == 0:
        raise ValueError(f"paired outcomes need two equal-length 1-D arrays, got {agent.shape} and {base.shape}")
    d = agent - base
    n = len(d)
    half = z * (d.std(ddof=1) / math.sqrt(n) if n > 1 else 1.0)
    return {"diff": float(d.mean()), "ci95": [float(d.mean() - half), float(d.mean() + half)],
            "agent_only": int((d > 0).sum()), "base_only": int((d < 0).sum()), "episodes": n}


def load_demos(env, cfg: trainer.TrainConfig) -> dict:
    """The demos a run fits its skill to: `cfg.demos`'s file in the env's control rate, else the
    env's scripted expert's (cached)."""
    if cfg.demos:
        return demo_file.load_demo_file(cfg.demos, ctrl_dt=env.config.ctrl_dt, dim=env.action_size,
                                        goal_tolerance=cfg.demo_tolerance)
    return caches.load_or_collect_demos(env, cfg)


def skill_verdict(skill, demos: dict) -> str:
    """One line on the fitted skill: its stability check and the demos it was fitted to."""
    # offset_tol: the float32 joint mixture leaves |b_k| of ~1e-6 m/s where SEDS has b_k = 0
    report = stability.check_stability(skill.gmm, key=jax.random.key(0), offset_tol=1e-4)
    return (f"skill: {skill.gmm.n_components}-component GMM from {len(demos['length'])} demos "
            f"({int(np.sum(demos['length']))} poses); {report}")


def prepare(cfg: trainer.TrainConfig, demos: dict | None = None, report=None,
            skill=None) -> trainer.Program:
    """Env, demos, skill and the compiled program for `cfg` (a given `skill` skips the demos and
    the fit); report(line) is told the skill's stability verdict (`skill_verdict`)."""
    env = envs.make(cfg.env, **cfg.env_overrides())
    if skill is None:
        if demos is None:
            demos = load_demos(env, cfg)
        if report is not None:
            report(f"building the program: the {cfg.env} skill, then XLA compiles the evaluation and the training "
                   "chunk (about 1-3 min, on a CPU or a GPU) ...")
        skill = caches.fit_skill_cached(jax.random.key(cfg.skill.demo_seed), demos, cfg.skill, cfg.cache_dir)
        if report is not None:
            report(skill_verdict(skill, demos))
    return trainer.build(cfg, env, skill)


def episode_keys(key: jax.Array, first, n: int) -> jax.Array:
    """(n,) keys, key i = fold_in(key, first + i): an episode's key depends on its index only, not
    on how the episodes are batched."""
    return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, first + jnp.arange(n))


def in_calls(call, episodes: int, batch: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode (success, return) of `episodes` episodes run in calls of `batch`: call(first)
    returns host {"success", "return"} of shape (..., batch) for episodes first, first + 1, ...;
    the last call is padded to a full batch (one compile) and the results cut back."""
    outs = [call(i * batch) for i in range(math.ceil(episodes / batch))]
    return tuple(np.concatenate([o[k] for o in outs], axis=-1)[..., :episodes] for k in ("success", "return"))


def _evaluate(program: trainer.Program, agent_state, key, episodes: int, base: bool = False,
              batch: int | None = None) -> dict:
    """Success rate and mean return over `episodes`, episode i on key fold_in(key, i), in calls
    of `batch` episodes (default eval_batch): the batch size changes no episode."""
    batch = batch or program.cfg.eval_batch
    agent_state = distributed.local(agent_state)  # evaluation is process-local
    succ, ret = in_calls(lambda first: jax.device_get(
        program.evaluate(agent_state, episode_keys(key, first, batch), base)), episodes, batch)
    return eval_record(succ, ret)


def eval_record(succ: np.ndarray, ret: np.ndarray) -> dict:
    """Success rate, its 95% interval and the mean return of per-episode results."""
    k = int(succ.sum())
    lo, hi = wilson_interval(k, len(succ))
    return {"success": k / len(succ), "successes": k, "trials": len(succ), "ci95": [lo, hi],
            "return": float(ret.mean()), "outcomes": [int(x) for x in np.asarray(succ) > 0.5]}


SUMMARY_KEYS = ("success", "successes", "trials", "ci95", "return")


def final_summary(final: dict, base: dict, selected: dict | None = None) -> dict:
    """The summary's "final", "base_gmm" and "paired" entries from two evaluation records of the
    same episodes (the base GMM's, run before training, and the agent's last policy's, after);
    with `selected` (`selected_record`, the best-evaluated policy on the same episodes) also
    "selected" and "paired_selected"."""
    out = {"final": {k: final[k] for k in SUMMARY_KEYS}, "base_gmm": {k: base[k] for k in SUMMARY_KEYS},
           "paired": paired_difference(final["outcomes"], base["outcomes"])}
    if selected is not None:
        out["selected"] = {"decisions": selected["policy_decisions"], "eval_success": selected["eval_success"],
                           **{k: selected[k] for k in SUMMARY_KEYS}}
        out["paired_selected"] = paired_difference(selected["outcomes"], base["outcomes"])
    return out


def selected_record(evaluate_best: Callable[[], dict], final: dict, decisions: int, best_decisions: int,
                    best_success: float) -> dict:
    """The final episodes' record of the policy with the best periodic evaluation (the original
    code's model selection; trainer.keep_best): `final`'s own where that policy is the last one,
    else evaluate_best()'s. policy_decisions: the decision it was kept at; eval_success: its
    periodic evaluation's success."""
    record = final if best_decisions == decisions else evaluate_best()
    return {**record, "policy_decisions": int(best_decisions), "eval_success": float(best_success)}


def _plot(records: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = [r for r in records if r["kind"] == "eval"]
    if not ev:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([r["decisions"] for r in ev], [r["success"] for r in ev], marker="o", label="agent")
    base = [r for r in records if r["kind"] == "baseline"]
    if base:
        ax.axhline(base[0]["success"], color="gray", ls="--", label="base GMM")
    ax.set_xlabel("interactions (decisions)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def env_devices(num_envs: int, devices: int | None = None) -> int:
    """How many devices a run's env batch is split over: the most, up to `devices` (default all),
    that divide num_envs evenly; with several processes, all devices of all of them."""
    if jax.process_count() > 1:
        n = jax.device_count()
        if devices is not None:
            raise ValueError(f"with {jax.process_count()} processes the env batch uses all {n} devices; "
                             f"leave devices unset (got {devices})")
        if num_envs % n:
            raise ValueError(f"with {jax.process_count()} processes the env batch is split over all {n} "
                             f"devices: num_envs ({num_envs}) must be a multiple of {n}")
        return n
    available = jax.device_count() if devices is None else min(devices, jax.device_count())
    if available < 1:
        raise ValueError(f"devices must be >= 1, got {devices}")
    return max(g for g in range(1, available + 1) if num_envs % g == 0)


def _sharded(program: trainer.Program, ts: trainer.TrainState, n_devices: int):
    """(ts placed on the mesh, chunk) with the env batch split over `n_devices` devices and
    everything else replicated; the chunk keeps that layout."""
    if n_devices == 1:
        return ts, program.chunk
    mesh = Mesh(np.array(jax.devices()[:n_devices]), ("envs",))
    split, rep = NamedSharding(mesh, PartitionSpec("envs")), NamedSharding(mesh, PartitionSpec())
    layout = jax.tree.map(lambda _: rep, ts).replace(
        env=jax.tree.map(lambda _: split, ts.env), obs=jax.tree.map(lambda _: split, ts.obs))
    ts = distributed.to_global(ts, layout)

    return ts, jax.jit(program.chunk, in_shardings=(layout, rep), out_shardings=(layout, rep))


class SingleRun:
    """One run as the group `train_loop` drives: the chunk on the env mesh, host values of
    length 1."""

    n = 1

    def __init__(self, program: trainer.Program, chunk, k_eval: jax.Array):
        self.program, self._chunk, self._k_eval = program, chunk, k_eval

    def chunk(self, ts, learn: bool):
        ts, metrics = self._chunk(ts, learn)
        return ts, {k: np.asarray(v)[None] for k, v in jax.device_get(metrics).items()}

    def counts(self, ts) -> dict[str, np.ndarray]:
        return {k: np.array([int(getattr(ts, k))]) for k in COUNTS}

    def eval_key(self, decisions: int) -> jax.Array:
        return jax.random.fold_in(self._k_eval, decisions)

    def evaluate(self, ts, key, episodes: int, base: bool = False) -> list[dict]:
        return [_evaluate(self.program, ts.agent, key, episodes, base=base)]

    def keep_best(self, ts, records: list[dict]):
        return ts.replace(**self.program.keep_best(ts.best_policy, ts.best_success, ts.best_decisions, ts.agent,
                                                   ts.decisions, np.float32(records[0]["success"])))


COUNTS = ("decisions", "env_steps", "episodes", "successes")


def train_loop(group, ts, cfg: trainer.TrainConfig, learns: bool, log: Callable[[int, dict], None],
               after_chunk: Callable[[object, int, int], bool] | None = None,
               on_diverged: Callable[[int, str], None] | None = None,
               diverged: list[str | None] | None = None) -> tuple[object, list[str | None], bool]:
    """The host loop of one run or of a sweep's vmapped group: chunk -> records -> evaluation ->
    NaN check, until `cfg.interactions` decisions.

    group: `SingleRun`, or a sweep's group (sweep._Group): n runs; chunk(ts, learn) -> (ts,
    host metrics (n,) each); counts(ts) -> host COUNTS (n,) each; eval_key(decisions);
    evaluate(ts, key, episodes) -> n records; keep_best(ts, records) -> ts with each run's best
    evaluated policy kept (trainer.keep_best). log(i, record) gets run i's records until it
    diverges; on_diverged(i, message) is told when it does (a single run raises there, before
    its state moves on). after_chunk(ts, before, now) -> True stops the loop early. diverged: why
    each run diverged before `ts` (a group resumed by the sweep), default none did.
    Returns (ts, why each run diverged or None, stopped early).
    """
    diverged = [None] * group.n if diverged is None else list(diverged)
    counts = group.counts(ts)
    decisions, steps_before = int(counts["decisions"][0]), counts["env_steps"]
    while learns and decisions < cfg.interactions:
        before = decisions
        learn = before >= cfg.warmup
        t_chunk = time.perf_counter()
        new_ts, metrics = group.chunk(ts, learn)
        metrics = {k: v for k, v in metrics.items() if learn or k in trainer.COLLECT_METRICS}
        counts = group.counts(new_ts)
        chunk_s = time.perf_counter() - t_chunk
        for i in range(group.n):
            bad = [k for k, v in metrics.items() if not np.isfinite(v[i])]
            if bad and diverged[i] is None:
                diverged[i] = (f"{', '.join(bad)} became NaN/inf in the chunk after decision {before} "
                               f"(env step {int(steps_before[i])})")
                if on_diverged is not None:
                    on_diverged(i, diverged[i])
        ts, decisions = new_ts, int(counts["decisions"][0])
        for i in range(group.n):
            if diverged[i] is None:
                log(i, {"kind": "train", "decisions": decisions, "env_steps": int(counts["env_steps"][i]),
                        "episodes": int(counts["episodes"][i]),
                        "train_success": int(counts["successes"][i]) / max(int(counts["episodes"][i]), 1),
                        "chunk_s": chunk_s,
                        "env_steps_per_s": (int(counts["env_steps"][i]) - int(steps_before[i])) / chunk_s,
                        **{k: float(v[i]) for k, v in metrics.items()}})
        if decisions // cfg.eval_every > before // cfg.eval_every or decisions >= cfg.interactions:
            ev = group.evaluate(ts, group.eval_key(decisions), cfg.eval_episodes)
            ts = group.keep_best(ts, ev)
            for i in range(group.n):
                if diverged[i] is None:
                    log(i, {"kind": "eval", "decisions": decisions, "env_steps": int(counts["env_steps"][i]), **ev[i]})
        steps_before = counts["env_steps"]
        if after_chunk is not None and after_chunk(ts, before, decisions):
            return ts, diverged, True
    return ts, diverged, False


# What a run writes into its directory (rundir.claim protects them).
OUTPUTS = ("config.yaml", "skill.npz", "metrics.jsonl", "summary.json", "success.png", "checkpoints")


def what_it_computes(flat: dict) -> dict:
    """A flattened config with buffer_capacity replaced by the replay rows the run fills
    (`trainer.replay_rows`; a capacity above what a run stores changes nothing) and the keys that
    only set the speed (`trainer.SPEED_ONLY_KEYS`) left out, and the GMM's sensor flag: equal for
    runs that compute the same."""
    out = {k: v for k, v in flat.items() if k not in trainer.SPEED_ONLY_KEYS}
    if out.get("agent") == "gmm":   # the GMM never reads the sensor: Table I's GMM is Table II's
        out.pop("sensor", None)
    try:
        out["buffer_capacity"] = trainer.replay_rows(**{k: flat[k] for k in trainer.REPLAY_ROW_KEYS})
    except (KeyError, TypeError):   # a partial or malformed config: compared key by key as it is
        pass
    return out


def config_differences(saved: dict, cfg: trainer.TrainConfig) -> list[str]:
    """'key: saved -> now' for every dotted key where a saved config.yaml computes something
    other than `cfg` (`what_it_computes`)."""
    now = config_lib.flatten_mapping(config_lib.to_dict(cfg))
    before = config_lib.flatten_mapping(saved) if isinstance(saved, dict) else {}
    a, b = what_it_computes(before), what_it_computes(now)
    return [f"{k}: {before.get(k, '(absent)')!r} -> {now.get(k, '(absent)')!r}"
            for k in sorted(set(a) | set(b)) if a.get(k, "(absent)") != b.get(k, "(absent)")]


def _check_resumable(cfg: trainer.TrainConfig, out: Path) -> None:
    """Why `--resume` cannot continue the run in `out`, as a ValueError; None if it can."""
    steps = checkpoint.steps_on_disk(out / "checkpoints")
    if not steps:
        if any((out / name).exists() for name in OUTPUTS):
            raise ValueError(f"--resume: {out} holds a run without a checkpoint (it stopped before the first, at "
                             f"decision {cfg.checkpoint_every}); start it again with --overwrite")
        raise ValueError(f"--resume: {out} holds no run to resume (check --out, or start without --resume)")
    cfg_path = out / "config.yaml"
    if cfg_path.exists():
        saved = config_lib.read_yaml(cfg_path)
        diff = config_differences(saved, cfg)
        if diff:
            raise ValueError(f"--resume: the config differs from the run's saved {cfg_path} in {len(diff)} key(s): "
                             f"{'; '.join(diff[:8])}{' ...' if len(diff) > 8 else ''}; resume with the same "
                             "flags, or give a new --out")


def run(cfg: trainer.TrainConfig, out_dir: str | Path, *, resume: bool = False, overwrite: bool = False,
        progress: bool = True, program: trainer.Program | None = None, stop_after_chunks: int | None = None,
        devices: int | None = None) -> dict:
    """Train (or, for agent gmm, only evaluate) and write the outputs; returns the summary.

    out_dir is claimed first (rundir.claim): locked for the run's life; a directory that holds a
    run is an error unless resume (continue it from its newest readable checkpoint) or
    overwrite (delete its outputs and start again). A start that fails before writing anything
    leaves no directory it created.
    devices: at most this many devices for the env batch (default all; `env_devices`).
    stop_after_chunks ends the loop early without a final evaluation (to test --resume).
    """
    out = Path(out_dir)
    created = not out.exists()
    mode = rundir.mode_of(resume, overwrite)
    lock = rundir.claim(out, OUTPUTS, mode) if distributed.is_main() else None
    try:
        if resume:
            _check_resumable(cfg, out)
        return _run(cfg, out, resume, progress, program, stop_after_chunks, devices)
    finally:
        if lock is not None:
            lock.release()
        if created and lock is not None:
            rundir.discard_if_empty(out)


def _say(message: str) -> None:
    if distributed.is_main():
        print(message, file=sys.stderr, flush=True)


def _run(cfg: trainer.TrainConfig, out: Path, resume: bool, progress: bool, program: trainer.Program | None,
         stop_after_chunks: int | None, devices: int | None) -> dict:
    main = distributed.is_main()
    t_start = time.perf_counter()
    if program is None:
        program = prepare(cfg, report=_say)
    if program.spec.learns and cfg.interactions <= cfg.warmup:
        _say(f"warning: interactions ({cfg.interactions}) <= warmup ({cfg.warmup}): SAC collects but never "
             "updates; the final policy is the untrained one")
    cfg_path = out / "config.yaml"
    if main and not (resume and cfg_path.exists()):
        cfg_path.write_text(yaml.safe_dump(config_lib.to_dict(cfg), sort_keys=False))
        caches.save_skill(out / "skill.npz", program.skill)   # what deploy.load_policy runs
    key = jax.random.key(cfg.seed)
    # The base GMM runs the final evaluation's episodes (k_final): the two are paired.
    k_init, k_demo, k_eval, k_final = jax.random.split(key, 4)

    metrics_path = out / "metrics.jsonl"
    mngr = checkpoint.manager(out / "checkpoints")
    ts = program.init(k_init)
    records: list[dict] = []
    restored = checkpoint.restore_latest(mngr, ts, report=_say, older=trainer.without_kept_policy(ts)) \
        if resume else None
    if restored is not None:
        step, ts = restored
        _say(f"resumed from decision {step} of {cfg.interactions} (checkpoint {out / 'checkpoints' / str(step)})")
        if metrics_path.exists():
            records = [r for r in map(json.loads, metrics_path.read_text().splitlines())
                       if r["decisions"] <= step]
    else:
        if program.add_demos is not None:
            ts = program.add_demos(ts, k_demo)
        base = _evaluate(program, ts.agent, k_final, cfg.final_eval_episodes, base=True)
        records.append({"kind": "baseline", "decisions": 0, "env_steps": 0, **base})
    n_devices = env_devices(cfg.num_envs, devices)
    ts, chunk = _sharded(program, ts, n_devices)
    if main:
        metrics_path.write_text("".join(json.dumps(r) + "\n" for r in records))

    def log(_: int, record: dict) -> None:
        records.append(record)
        if main:
            with metrics_path.open("a") as f:
                f.write(json.dumps(record) + "\n")
            if not progress and record["kind"] == "eval":
                print(f"decision {record['decisions']}/{cfg.interactions}: evaluation success {record['success']:.0%} "
                      f"({record['successes']}/{record['trials']}), {time.perf_counter() - t_start:.0f} s", flush=True)

    bar = None
    chunks = 0

    def after_chunk(ts, before: int, now: int) -> bool:
        nonlocal chunks, bar
        if now // cfg.checkpoint_every > before // cfg.checkpoint_every or now >= cfg.interactions:
            checkpoint.save(mngr, now, ts)
        if chunks == 0:
            _say(f"program ready after {time.perf_counter() - t_start:.0f} s; training")
            if progress and main:
                from tqdm import tqdm

                bar = tqdm(total=cfg.interactions, initial=before, unit="dec", dynamic_ncols=True,
                           desc=f"{cfg.agent}/{cfg.env}")
        if bar is not None:
            last_eval = next((r["success"] for r in reversed(records) if r["kind"] in ("eval", "baseline")), 0.0)
            bar.update(now - before)
            bar.set_postfix(success=f"{last_eval:.2f}", train_succ=f"{records[-1].get('train_success', 0):.2f}",
                            sps=f"{records[-1].get('env_steps_per_s', 0):.0f}")
        chunks += 1
        return stop_after_chunks is not None and chunks >= stop_after_chunks

    def diverged(_: int, message: str) -> None:
        steps = checkpoint.steps_on_disk(out / "checkpoints")
        kept = (f"its last good checkpoint is decision {steps[-1]} ({out / 'checkpoints' / str(steps[-1])}; "
                "--resume continues from it)" if steps else
                f"no checkpoint was written (the first comes at decision {cfg.checkpoint_every})")
        raise TrainingDiverged(f"{message}; the run stopped, {kept}")

    ts, _, _ = train_loop(SingleRun(program, chunk, k_eval), ts, cfg, program.spec.learns, log,
                          after_chunk, diverged)
    if bar is not None:
        bar.close()
    if stop_after_chunks is not None and int(ts.decisions) < cfg.interactions:
        return {"stopped_early": True, "decisions": int(ts.decisions)}

    final = _evaluate(program, ts.agent, k_final, cfg.final_eval_episodes,
                      base=not program.spec.learns)
    selected = None
    if program.spec.learns:
        selected = selected_record(
            lambda: _evaluate(program, trainer.best_agent(ts), k_final, cfg.final_eval_episodes),
            final, int(ts.decisions), int(ts.best_decisions), float(ts.best_success))
    base = next(r for r in records if r["kind"] == "baseline")
    summary = {
        "env": cfg.env, "agent": cfg.agent, "seed": cfg.seed, "noise": cfg.noise, "sensor": cfg.sensor,
        "interactions": int(ts.decisions), "env_steps": int(ts.env_steps), **final_summary(final, base, selected),
        "wall_s": time.perf_counter() - t_start, "device": str(jax.devices()[0]), "env_devices": n_devices,
        "xla_flags": os.environ.get("XLA_FLAGS", ""), "processes": jax.process_count(),
    }
    log(0, {"kind": "final", "decisions": int(ts.decisions), "env_steps": int(ts.env_steps), **final})
    if selected is not None:
        log(0, {"kind": "selected", "decisions": int(ts.decisions), "env_steps": int(ts.env_steps), **selected})
    if main:
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        _plot(records, out / "success.png", f"{cfg.agent} on {cfg.env} (noise {cfg.noise} m)")
    return summary


def format_summary(summary: dict) -> str:
    f, b, p = summary["final"], summary["base_gmm"], summary["paired"]
    rows = [
        ("model", "success", "95% CI", "trials"),
        ("base GMM", f"{b['success']:.0%}", f"[{b['ci95'][0]:.0%}, {b['ci95'][1]:.0%}]", str(b["trials"])),
        (summary["agent"], f"{f['success']:.0%}", f"[{f['ci95'][0]:.0%}, {f['ci95'][1]:.0%}]", str(f["trials"])),
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(f"paired over the same {p['episodes']} episodes: {summary['agent']} - base GMM = "
                 f"{100 * p['diff']:+.0f} points [{100 * p['ci95'][0]:+.0f}, {100 * p['ci95'][1]:+.0f}] "
                 f"({p['agent_only']} solved by {summary['agent']} only, {p['base_only']} by the GMM only)")
    sel, ps = summary.get("selected"), summary.get("paired_selected")
    if sel is not None and ps is not None:
        lines.append(f"the best-evaluated policy (decision {sel['decisions']}, {sel['eval_success']:.0%} in its "
                     f"evaluation) on the same episodes: {sel['success']:.0%} [{sel['ci95'][0]:.0%}, "
                     f"{sel['ci95'][1]:.0%}], {100 * ps['diff']:+.0f} points against the base GMM")
    lines.append(f"{summary['env']}, noise {summary['noise']} m, sensor {'on' if summary['sensor'] else 'off'}; "
                 f"{summary['interactions']} interactions, {summary['env_steps']} env steps, "
                 f"{summary['wall_s']:.0f} s on {summary['device']}")
    return "\n".join(lines)
