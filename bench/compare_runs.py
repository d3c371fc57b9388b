"""How far two runs of one config differ: the first logged decision where they part, the
largest difference of each training metric, and their final outcomes on the same episodes.

    python bench/compare_runs.py runs/a runs/b [--json out.json]

For repeatability: on the CPU two runs of a seed are bitwise equal; on the GPU, without
`--deterministic`, XLA's reductions may sum in another order and the runs drift apart.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _records(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]


def compare(a: Path, b: Path) -> dict:
    ra, rb = _records(a), _records(b)
    skip = {"chunk_s", "env_steps_per_s"}  # wall-clock figures
    first_diff, max_diff = None, {}
    for x, y in zip(ra, rb):
        for k in sorted(set(x) & set(y) - skip):
            if isinstance(x[k], (int, float)) and not isinstance(x[k], bool):
                d = abs(float(x[k]) - float(y[k]))
                max_diff[k] = max(max_diff.get(k, 0.0), d)
                if d > 0 and first_diff is None:
                    first_diff = {"decisions": x.get("decisions"), "kind": x.get("kind"), "key": k}
            elif x[k] != y[k] and first_diff is None:
                first_diff = {"decisions": x.get("decisions"), "kind": x.get("kind"), "key": k}
    # A run killed before its end has no summary: its logged records are still compared.
    sa, sb = (json.loads((r / "summary.json").read_text()) if (r / "summary.json").exists() else {}
              for r in (a, b))
    fa, fb = (np.asarray(next((x["outcomes"] for x in rs[::-1] if x.get("kind") == "final"), []), float)
              for rs in (ra, rb))
    out = {
        "runs": [str(a), str(b)],
        "records": [len(ra), len(rb)],
        "identical": first_diff is None and len(ra) == len(rb),
        "first_difference": first_diff,
        "max_abs_difference": {k: v for k, v in max_diff.items() if v > 0},
        "finished": [bool(sa), bool(sb)],
        "final_success": [s.get("final", {}).get("success") for s in (sa, sb)],
        "wall_s": [sa.get("wall_s"), sb.get("wall_s")],
        "xla_flags": [sa.get("xla_flags"), sb.get("xla_flags")],
    }
    if fa.size and fa.size == fb.size:
        out["final_episodes_differing"] = int((fa != fb).sum())
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--json")
    args = p.parse_args()
    result = compare(Path(args.a), Path(args.b))
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
