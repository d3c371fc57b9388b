"""A finished sweep as the paper's tables (ours beside the paper's numbers) and learning curves.

Reads the runs' summary.json and metrics.jsonl under out_dir/cells/ and writes out_dir/table.md
and out_dir/curves.png (for the `curve` layout also curves_episodes.png, against the training
episodes ended, beside the paper's real-robot point). Success is the final evaluation's (final_eval_episodes trials per run) of
each run's last policy, and in a second table of its best-evaluated policy (`selected_view`),
as mean +- sample std (ddof 1) over the runs of an entry (the seeds), with the mean paired
difference to the base GMM on the same episodes (+- its sample std over seeds). Layouts (a spec's `table`):
  table1  models x {peg, lever}                          (paper Table I)
  table2  models x env x {no noise, noise} x {no sensor, sensor}   (Table II)
  table3  (model, reward, interactions) x env            (Table III)
  curve   models x env [x {no sensor, sensor} where both run], for learning curves (the door)
  plain   one row per cell and vmapped setting (any other sweep)
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Callable

import numpy as np

from sacgmm_jax.refine.settings import VMAPPED_KEYS
from sacgmm_jax.experiment.sweep_spec import config_value

MODELS = {"gmm": "GMM", "sac": "SAC", "resgmm": "Res-GMM", "sacgmm": "SAC-GMM"}
ENVS = {"peg": "Peg Insertion", "lever": "Lever Sliding", "door": "Door Opening"}
SENSORS = {"peg": "tactile", "lever": "depth", "door": "RGB"}

# The paper's success rates (%), from /work/shared/paper/sac_gmm_icra22.tex. None: not applicable
# ("x" in Table II: the GMM has no sensor to turn on).
PAPER_TABLE1 = {("gmm", "peg"): 20, ("gmm", "lever"): 54, ("sac", "peg"): 0, ("sac", "lever"): 0,
                ("resgmm", "peg"): 30, ("resgmm", "lever"): 62, ("sacgmm", "peg"): 86, ("sacgmm", "lever"): 81}
# (agent, env, noisy, sensor) -> %; column order as in the paper.
_T2 = {"gmm": {"peg": (20, None, 10, None), "lever": (54, None, 39, None)},
       "sac": {"peg": (0, 0, 0, 0), "lever": (0, 0, 0, 0)},
       "resgmm": {"peg": (24, 30, 26, 23), "lever": (49, 62, 29, 38)},
       "sacgmm": {"peg": (44, 86, 33, 56), "lever": (68, 81, 42, 52)}}
T2_COLUMNS = ((False, False), (False, True), (True, False), (True, True))   # (noisy, sensor)
PAPER_TABLE2 = {(a, e, n, s): v[e][i] for a, v in _T2.items() for e in v for i, (n, s) in enumerate(T2_COLUMNS)}
# (agent, reward) -> (interactions as printed, {env: %})
PAPER_TABLE3 = {("sac", "dense"): ("60K", {"peg": 60, "lever": 30}),
                ("sacgmm", "sparse"): ("20K", {"peg": 86, "lever": 81})}
# Real-robot door (Sec. IV-C): GMM 10%, SAC-GMM 90% after ~100 episodes; SAC and Res-GMM unnumbered.
PAPER_DOOR = {("gmm", "door"): 10, ("sacgmm", "door"): 90}
PAPER_DOOR_CURVE = (100, 0.9, "paper SAC-GMM, real robot (~100 episodes)")   # (episodes, success, label)

NOTES = {
    "table1": "Note: the paper's Table I numbers are its Table II's *no-noise*, with-sensor columns "
              "(GMM 20/54, Res-GMM 30/62, SAC-GMM 86/81); compare with the noise this sweep ran at in mind.",
    "curve": "Note: the paper's door numbers are from the real robot (GMM 10%, SAC-GMM 90% after ~100 episodes); "
             "ours are the simulated push door.",
}


def episodes_at_evals(records: list[dict]) -> list[int]:
    """The training episodes ended (summed over the envs) by each evaluation of a run's
    metrics.jsonl records: the `episodes` of its last train record at or before the evaluation's
    decision count, 0 before the first."""
    train = [(x["decisions"], x["episodes"]) for x in records if x["kind"] == "train" and "episodes" in x]
    return [max(((d, e) for d, e in train if d <= x["decisions"]), default=(0, 0))[1]
            for x in records if x["kind"] == "eval"]


def load(out: Path, cells) -> list[dict]:
    """One dict per finished run: cfg fields, summary, its eval curve [(decisions, success)] and
    the training episodes ended by each of those evaluations."""
    runs = []
    for cell in cells:
        for r in cell.runs:
            d = out / "cells" / cell.name / r.name
            if not (d / "summary.json").exists():
                continue
            summary = json.loads((d / "summary.json").read_text())
            records = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
            curve = [(x["decisions"], x["success"]) for x in records if x["kind"] == "eval"]
            runs.append({"cell": cell.name, "run": r.name, "cfg": r.cfg, "summary": summary, "curve": curve,
                         "curve_episodes": episodes_at_evals(records)})
    return runs


def mean_std(values) -> str:
    """'m ± s' in percent: mean and sample std (ddof 1; '-' for one value) of fractions."""
    v = 100 * np.asarray(values, float)
    sd = f"{np.std(v, ddof=1):.0f}" if len(v) > 1 else "-"
    return f"{np.mean(v):.0f} ± {sd}"


def _stats(runs: list[dict]) -> str:
    done = [r["summary"] for r in runs if r["summary"]["final"] is not None]
    bad = len(runs) - len(done)
    if not done:
        return f"diverged ({bad})" if bad else "-"
    text = f"{mean_std([s['final']['success'] for s in done])}% (n={len(done)})"
    paired = [s["paired"]["diff"] for s in done if s.get("paired") and s["agent"] != "gmm"]
    if len(paired) == len(done):
        text += f", vs GMM {'+' if np.mean(paired) >= 0 else ''}{mean_std(paired)}"
    return text + (f", {bad} diverged" if bad else "")


def _entry(runs: list[dict], paper, planned: bool) -> str:
    # "x": not in the sweep (the paper's "x": not applicable); "not run": planned, not finished yet;
    # "[paper -]": a cell the sweep runs that the paper does not report
    ours = _stats(runs) if runs else ("not run" if planned else "x")
    theirs = f"{paper}%" if paper is not None else ("-" if planned else "x")
    return f"{ours} [paper {theirs}]"


def _grid(runs: list[dict], planned: list, row_of: Callable, col_of: Callable, rows: list, cols: list,
          row_label: Callable, col_labels: list[str], paper: Callable, row_head: tuple[str, ...] = ("Model",)) -> str:
    """Markdown table: a row per `rows` entry (labelled by `row_label`, one string per
    `row_head` column), a column per `cols` entry, each kept if some `planned` config falls in it
    (so a column the sweep has not run yet reads "not run" rather than vanishing)."""
    by = defaultdict(list)
    for r in runs:
        by[(row_of(r["cfg"]), col_of(r["cfg"]))].append(r)
    keys = {(row_of(c), col_of(c)) for c in planned}
    rows = [x for x in rows if any(k[0] == x for k in keys)]
    cols_present = [i for i, c in enumerate(cols) if any(k[1] == c for k in keys)]
    head = "| " + " | ".join(list(row_head) + [col_labels[i] for i in cols_present]) + " |"
    lines = [head, "|" + " --- |" * (len(cols_present) + len(row_head))]
    for row in rows:
        cells = [_entry(by.get((row, cols[i]), []), paper(row, cols[i]), (row, cols[i]) in keys) for i in cols_present]
        lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _with_sensor(env: str, on: bool) -> str:
    """A column's sensor setting: 'with RGB' / 'no RGB'."""
    return f"{'with' if on else 'no'} {SENSORS.get(env, 'sensor')}"


def _sensor_on(cfg) -> str:
    """A curve panel's sensor setting: 'RGB on' / 'RGB off'."""
    return f"{SENSORS.get(cfg.env, 'sensor')} {'on' if cfg.sensor else 'off'}"


def _envs(cfgs):
    return [e for e in list(ENVS) + sorted({c.env for c in cfgs} - set(ENVS)) if any(c.env == e for c in cfgs)]


def _layout(table: str, runs: list[dict], planned: list | None = None):
    """(markdown, panel_of(cfg) -> panel label, line_of(cfg) -> line label) for a layout of the
    finished `runs`; `planned` (every run config of the sweep; default: the finished runs') sets
    the rows and columns."""
    planned = [r["cfg"] for r in runs] if planned is None else planned
    agent = lambda c: c.agent
    model = lambda c: MODELS.get(c.agent, c.agent)
    envs = _envs(planned)
    if table in ("table1", "curve"):
        paper = {**PAPER_TABLE1, **PAPER_DOOR}   # a table1-layout sweep may hold the door too
        if len({c.sensor for c in planned}) < 2:
            md = _grid(runs, planned, agent, lambda c: c.env, list(MODELS), envs, MODELS.get,
                       [ENVS.get(e, e) for e in envs], lambda a, e: paper.get((a, e)))
            return md, lambda c: ENVS.get(c.env, c.env), model
        # sensor on and off: a column each; the paper's figure goes where the paper ran that model
        # (the GMM without a sensor, the others with theirs)
        cols = [(e, s) for e in envs for s in (False, True)]
        labels = [f"{ENVS.get(e, e)}, {_with_sensor(e, s)}" for e, s in cols]
        md = _grid(runs, planned, agent, lambda c: (c.env, c.sensor), list(MODELS), cols, MODELS.get, labels,
                   lambda a, col: paper.get((a, col[0])) if col[1] == (a != "gmm") else None)
        return md, lambda c: f"{ENVS.get(c.env, c.env)}, {_sensor_on(c)}", model
    if table == "table2":
        cols = [(e, n, s) for e in envs for n, s in T2_COLUMNS]
        labels = [f"{ENVS.get(e, e)}, {'with' if n else 'no'} noise, {_with_sensor(e, s)}" for e, n, s in cols]
        md = _grid(runs, planned, agent, lambda c: (c.env, c.noise > 0, c.sensor), list(MODELS), cols, MODELS.get, labels,
                   lambda a, col: PAPER_TABLE2.get((a, *col)))
        panel = lambda c: f"{c.env}, {'noise' if c.noise > 0 else 'no noise'}, {_sensor_on(c)}"
        return md, panel, model
    if table == "table3":
        keys = sorted({(c.agent, c.reward, c.interactions) for c in planned},
                      key=lambda k: (list(MODELS).index(k[0]) if k[0] in MODELS else 9, k[1], k[2]))

        def label(k):
            paper_n = PAPER_TABLE3.get(k[:2], ("?",))[0]
            return f"{MODELS.get(k[0], k[0])} | {k[1]} | {k[2]} (paper {paper_n})"

        md = _grid(runs, planned, lambda c: (c.agent, c.reward, c.interactions), lambda c: c.env, keys, envs, label,
                   [ENVS.get(e, e) for e in envs], lambda k, e: PAPER_TABLE3.get(k[:2], (None, {}))[1].get(e),
                   row_head=("Model", "Reward", "Interactions"))
        return md, lambda c: ENVS.get(c.env, c.env), lambda c: f"{model(c)}, {c.reward}, {c.interactions}"
    # plain: one row per (cell, vmapped setting other than the seed)
    by = defaultdict(list)
    for r in runs:
        setting = {k: v for k, v in r["summary"]["values"].items() if k in VMAPPED_KEYS and k != "seed"}
        by[(r["cell"], json.dumps(setting))].append(r)
    lines = ["| Cell | Setting | Success | Base GMM |", "| --- | --- | --- | --- |"]
    for (cell, setting), rs in by.items():
        base = np.mean([r["summary"]["base_gmm"]["success"] for r in rs])
        lines.append(f"| {cell} | {setting} | {_stats(rs)} | {100 * base:.0f}% |")
    varied = sorted({k for r in runs for k in r["summary"]["values"] if k in VMAPPED_KEYS and k != "seed"})

    def line(c):  # one curve per model and vmapped setting
        return ", ".join([model(c)] + [f"{k} {config_value(c, k)}" for k in varied])

    return "\n".join(lines), lambda c: c.env, line


def selected_view(runs: list[dict]) -> list[dict]:
    """`runs` with each learning run's best-evaluated policy (summary "selected", scored on the
    same final episodes) in place of its last policy. The GMM's runs stay as they are (nothing
    to select); learning runs written before the selection existed are left out."""
    out = []
    for r in runs:
        s = r["summary"]
        if s.get("selected") is not None and s["final"] is not None:
            out.append({**r, "summary": {**s, "final": s["selected"], "paired": s["paired_selected"]}})
        elif s["agent"] == "gmm" or s["final"] is None:
            out.append(r)
    return out


def _run_list(runs: list[dict]) -> str:
    # build: the cell's env, skill and compiles, done while the cell before it ran ("-": not recorded)
    lines = ["| Cell | Run | Success | 95% CI | Base GMM | Paired diff [95% CI] | Best-evaluated policy (decision) | "
             "Interactions | Env steps | Group wall (s) | Cell build (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in runs:
        s, f = r["summary"], r["summary"]["final"]
        succ = "diverged" if f is None else f"{100 * f['success']:.0f}% ({f['successes']}/{f['trials']})"
        ci = "" if f is None else f"[{100 * f['ci95'][0]:.0f}, {100 * f['ci95'][1]:.0f}]%"
        p = s.get("paired")
        pd = "-" if not p else f"{100 * p['diff']:+.0f} [{100 * p['ci95'][0]:+.0f}, {100 * p['ci95'][1]:+.0f}]"
        sel = s.get("selected")
        best = "-" if not sel else f"{100 * sel['success']:.0f}% ({sel['decisions']})"
        lines.append(f"| {r['cell']} | {r['run']} | {succ} | {ci} | {100 * s['base_gmm']['success']:.0f}% | {pd} | "
                     f"{best} | {s['interactions']} | {s['env_steps']} | {s['wall_s']:.0f} | "
                     f"{'-' if s.get('build_s') is None else format(s['build_s'], '.0f')} |")
    return "\n".join(lines)


def plot_curves(runs: list[dict], path: Path, panel_of: Callable, line_of: Callable, title: str,
                against: str = "decisions", marks: Callable = lambda panel: []) -> None:
    """Evaluation success against interactions (`against` "decisions") or against the training
    episodes ended by then ("episodes": each evaluation at the mean over the line's runs, log
    scale): mean and +-std band over the runs of each line; models without learning (GMM) as a
    dashed level at their final success; `marks(panel)`: [(x, y, label)] points to draw."""
    if against not in ("decisions", "episodes"):
        raise ValueError(f"against must be 'decisions' or 'episodes', got {against!r}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(dict.fromkeys(panel_of(r["cfg"]) for r in runs))
    colors = {label: f"C{i % 10}" for i, label in enumerate(dict.fromkeys(line_of(r["cfg"]) for r in runs))}
    ncol = min(len(panels), 4)
    nrow = -(-len(panels) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False, sharey=True)
    for ax, panel in zip(axes.flat, panels):
        lines = defaultdict(list)
        for r in runs:
            if panel_of(r["cfg"]) == panel:
                lines[line_of(r["cfg"])].append(r)
        for label, rs in lines.items():
            color = colors[label]
            if not any(r["curve"] for r in rs):
                ok = [r["summary"]["final"]["success"] for r in rs if r["summary"]["final"]]
                if ok:
                    ax.axhline(np.mean(ok), ls="--", color=color, label=f"{label} (n={len(ok)})")
                continue
            xs = sorted({d for r in rs for d, _ in r["curve"]})
            ys = np.full((len(rs), len(xs)), np.nan)
            eps = np.full((len(rs), len(xs)), np.nan)
            for i, r in enumerate(rs):
                for j, (d, s) in enumerate(r["curve"]):
                    ys[i, xs.index(d)] = s
                    if against == "episodes":
                        eps[i, xs.index(d)] = r["curve_episodes"][j]
            mean, std = np.nanmean(ys, axis=0), np.nanstd(ys, axis=0)
            at = xs if against == "decisions" else np.maximum(np.nanmean(eps, axis=0), 1)  # 1: log scale
            ax.plot(at, mean, marker=".", color=color, label=f"{label} (n={len(rs)})")
            ax.fill_between(at, mean - std, mean + std, color=color, alpha=0.2)
        for x, y, label in marks(panel):
            ax.plot([x], [y], marker="*", ms=10, ls="", color="k", zorder=5, label=label)
        ax.set_title(panel, fontsize=9)
        if against == "episodes":
            ax.set_xscale("log")
        ax.set_xlabel("interactions (decisions)" if against == "decisions" else "training episodes ended (all envs)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, **({} if against == "decisions" else {"loc": "lower right", "framealpha": 0.6}))
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    axes[0][0].set_ylabel("eval success rate")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write(spec, cells, out: Path) -> str:
    """Write out/table.md and out/curves.png for the finished runs; returns the markdown."""
    runs = load(out, cells)
    if not runs:
        return ""
    table, panel_of, line_of = _layout(spec.table, runs, [r.cfg for c in cells for r in c.runs])
    devices = sorted({f"{r['summary']['devices']} x {r['summary']['device_kind']}" for r in runs})
    walls = {(r["cell"], r["summary"]["group"]): r["summary"]["wall_s"] for r in runs}  # runs of a group share it
    selected = []
    if any(r["summary"].get("selected") for r in runs):
        selected = [
            "## The best-evaluated policy",
            "Each learning run's policy of its best periodic evaluation (the latest of equal ones; "
            "the original code's model selection), scored on the same final episodes as the table above, "
            "which scores each run's last policy.",
            _layout(spec.table, selected_view(runs), [r.cfg for c in cells for r in c.runs])[0]]
    md = "\n\n".join([
        f"# Sweep {spec.name}",
        f"Final success of each run's last policy over its final evaluation, mean ± sample std over runs (seeds), and the mean ± std of each run's paired difference to the base GMM on the same episodes; "
        f"[paper X%] is the paper's number for that entry. {len(runs)} runs in {len(cells)} cells, "
        f"{sum(walls.values()):.0f} s of group wall time on {', '.join(devices)}.",
        table,
        *([NOTES[spec.table]] if spec.table in NOTES else []),
        *selected,
        "![learning curves](curves.png)",
        *(["![learning curves against training episodes](curves_episodes.png)"] if spec.table == "curve" else []),
        "## Runs",
        _run_list(runs),
    ]) + "\n"
    (out / "table.md").write_text(md)
    plot_curves(runs, out / "curves.png", panel_of, line_of, f"sweep {spec.name}")
    if spec.table == "curve":
        plot_curves(runs, out / "curves_episodes.png", panel_of, line_of, f"sweep {spec.name}", "episodes",
                    lambda panel: [PAPER_DOOR_CURVE] if panel.startswith(ENVS["door"]) and not panel.endswith("off") else [])
    return md
