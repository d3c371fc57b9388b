"""Check that a code change changed no behaviour: fixed-seed CPU runs against stored references.

    python bench/same_metrics.py                      # compare this tree with bench/reference/
    python bench/same_metrics.py --write DIR          # write references from this tree into DIR
    python bench/same_metrics.py --only configs       # just the resolved configs (seconds)

Three checks, each against files written by the same script from a reference commit
(bench/reference/README.md names it):
  configs  the resolved config of `train.py --env E --agent A` for every env and agent, and of
           every run of every sweep spec in configs/sweeps/ (no training)
  runs     a tiny `train.py` run of each agent (lever, sensor off, and SAC-GMM with the depth
           sensor): metrics.jsonl and config.yaml, timing fields dropped
  sweep    `sweep.py configs/sweeps/tiny.yaml --set num_envs=4`: table.md and every run's
           metrics.jsonl
Exit status 0 only if everything matches exactly.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "bench" / "reference"
TIMING = {"chunk_s", "env_steps_per_s", "wall_s"}
ENVS = ("door", "lever", "peg")
AGENTS = ("sacgmm", "resgmm", "sac", "gmm")
TINY = ["--num-envs", "4", "--no-progress",
        "--set", "eval_episodes=2", "--set", "final_eval_episodes=4", "--set", "eval_every=32",
        "--set", "chunk_iterations=2", "--set", "updates_per_iteration=2", "--set", "buffer_capacity=4096",
        "--set", "sac.hidden=32,32", "--set", "sac.batch_size=16", "--set", "checkpoint_every=100000"]
# name -> flags: each agent on the lever without the sensor; SAC-GMM once more with it.
RUNS = {
    "gmm": ["--env", "lever", "--agent", "gmm", "--no-sensor"],
    "sac": ["--env", "lever", "--agent", "sac", "--no-sensor", "--steps", "128", "--set", "warmup=32",
            "--set", "demo_episodes=2"],
    "resgmm": ["--env", "lever", "--agent", "resgmm", "--no-sensor", "--steps", "128", "--set", "warmup=32"],
    "sacgmm": ["--env", "lever", "--agent", "sacgmm", "--no-sensor", "--steps", "64", "--set", "warmup=16",
               "--set", "window=8"],
    "sacgmm_sensor": ["--env", "lever", "--agent", "sacgmm", "--steps", "32", "--set", "warmup=16",
                      "--set", "window=8", "--set", "image_size=32"],
}


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    return env


def configs() -> dict:
    """{name: resolved config dict} for every env x agent of train.py and every sweep spec's run."""
    code = r"""
import json, sys
from pathlib import Path
sys.path.insert(0, ".")
import train
try:
    from sacgmm_jax.experiment import config as config_lib, sweep_spec
except ImportError:  # the layout before sacgmm_jax/experiment/
    from sacgmm_jax import config as config_lib, sweep as sweep_spec
out = {}
for env in %r:
    for agent in %r:
        cfg, _ = train.parse(["--env", env, "--agent", agent])
        out[f"train/{env}/{agent}"] = config_lib.to_dict(cfg)
for path in sorted(Path("configs/sweeps").glob("*.yaml")):
    spec = sweep_spec.SweepSpec.load(path)
    for cell in sweep_spec.expand(spec):
        for r in cell.runs:
            out[f"sweep/{spec.name}/{cell.name}/{r.name}"] = config_lib.to_dict(r.cfg)
print("CONFIGS" + json.dumps(out))
""" % (ENVS, AGENTS)
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=_env(), capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"resolving configs failed:\n{p.stderr}")
    line = next(x for x in p.stdout.splitlines() if x.startswith("CONFIGS"))
    return json.loads(line[len("CONFIGS"):])


def _records(path: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING}
            for line in path.read_text().splitlines()]


def _config(path: Path) -> dict:
    import yaml

    cfg = yaml.safe_load(path.read_text())
    cfg.pop("cache_dir")  # a temporary directory
    return cfg


def runs(tmp: Path) -> dict:
    """{name: {"metrics": records, "config": dict}} of the tiny train.py runs."""
    out = {}
    for name, flags in RUNS.items():
        d, t0 = tmp / name, time.perf_counter()
        cmd = [sys.executable, "train.py", *flags, *TINY, "--set", f"cache_dir={tmp / 'cache'}",
               "--out", str(d)]
        p = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True)
        if p.returncode:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr[-4000:]}")
        out[name] = {"metrics": _records(d / "metrics.jsonl"), "config": _config(d / "config.yaml")}
        print(f"  ran {name} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return out


def sweep(tmp: Path) -> dict:
    """table.md and each run's metrics of the tiny sweep."""
    d = tmp / "tiny"
    cmd = [sys.executable, "sweep.py", "configs/sweeps/tiny.yaml", "--out", str(d), "--set", "num_envs=4",
           "--set", f"cache_dir={tmp / 'cache'}", "--no-progress"]
    p = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr[-4000:]}")
    return {"table": (d / "table.md").read_text(),
            "runs": {str(m.parent.relative_to(d)): _records(m) for m in sorted(d.glob("cells/*/*/metrics.jsonl"))}}


def _untimed_table(text: str) -> str:
    """table.md without its wall-time figures (the header's total, the runs table's last two columns)."""
    import re

    text = re.sub(r"\d+ s of group wall time", "_ s of group wall time", text)
    out, timed = [], False
    for line in text.splitlines():
        if line.startswith("|"):
            timed = timed or "Group wall" in line
            if timed:
                line = "|".join(line.split("|")[:-3]) + "|"
        else:
            timed = False
        out.append(line)
    return "\n".join(out)


def _diff(a, b, path: str = "") -> list[str]:
    """Where two JSON-like values differ (at most a few lines per top-level entry)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}: key {k!r} only in {'reference' if k in a else 'this tree'}" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += _diff(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} entries in the reference, {len(b)} here"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _diff(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: reference {a!r}, this tree {b!r}"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--write", help="write references into this directory instead of comparing")
    p.add_argument("--only", action="append", choices=("configs", "runs", "sweep"))
    args = p.parse_args(argv)
    checks = args.only or ["configs", "runs", "sweep"]
    failed = False
    with tempfile.TemporaryDirectory() as tmp:
        for check in checks:
            print(f"{check} ...", file=sys.stderr)
            got = {"configs": lambda: configs(), "runs": lambda: runs(Path(tmp)),
                   "sweep": lambda: sweep(Path(tmp))}[check]()
            if args.write:
                Path(args.write).mkdir(parents=True, exist_ok=True)
                (Path(args.write) / f"{check}.json").write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
                continue
            ref = json.loads((REFERENCE / f"{check}.json").read_text())
            if check == "sweep":
                ref["table"], got["table"] = _untimed_table(ref["table"]), _untimed_table(got["table"])
            diffs = _diff(ref, json.loads(json.dumps(got)))
            n = len(ref) if check != "sweep" else len(ref["runs"]) + 1
            if diffs:
                failed = True
                print(f"{check}: DIFFERS ({len(diffs)} values)\n  " + "\n  ".join(diffs[:40]))
            else:
                print(f"{check}: same ({n} entries)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
