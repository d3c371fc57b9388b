"""Run an ablation sweep from a spec: one compile per cell, the cell's runs in one vmapped program.

    python sweep.py configs/sweeps/table2.yaml
    python sweep.py configs/sweeps/tiny.yaml --out /tmp/tiny --set num_envs=4
    python sweep.py configs/sweeps/table1.yaml --memory-limit 16GiB
    python sweep.py configs/sweeps/table1.yaml --only env=lever --only agent=sacgmm,gmm
    python sweep.py configs/sweeps/table1.yaml --reuse results/table2

Writes per-run metrics under OUT/cells/, OUT/table.md, OUT/curves.png and OUT/timing.json (the
wall time of each call that ran cells, summed; default OUT: results/<spec name>). Run the same command again to resume an interrupted sweep: finished runs
are skipped. Axes and cells: sacgmm_jax/experiment/sweep_spec.py; memory splitting: sacgmm_jax/experiment/memory.py.
"""
from __future__ import annotations

import os
import signal
import sys

import yaml


def _parser():
    from sacgmm_jax.experiment import cli

    p = cli.Parser(description=__doc__)
    p.add_argument("spec", help="sweep spec YAML (configs/sweeps/*.yaml)")
    p.add_argument("--out", help="output directory (default results/<spec name>)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config key for every run, on top of the spec's base (YAML value)")
    p.add_argument("--only", action="append", default=[], metavar="AXIS=V1,V2",
                   help="run only the runs with these axis values, or values of a key a bundle axis sets (repeatable), e.g. --only env=lever "
                        "--only agent=sacgmm,gmm; the table shows every finished run")
    p.add_argument("--memory-limit", dest="memory_limit",
                   help="usable memory per device, e.g. 16GiB (default: the device's free memory, or host RAM)")
    p.add_argument("--reuse", action="append", default=[], metavar="DIR",
                   help="another sweep's output directory (repeatable): its finished runs with the same "
                        "config are copied in instead of run again (Table I's runs are in Table II's)")
    p.add_argument("--overwrite", action="store_true",
                   help="delete the sweep's outputs in --out (spec.yaml, cells/, table.md, curves.png, curves_episodes.png, timing.json) and start again; "
                        "without it a sweep resumes, skipping its finished runs")
    p.add_argument("--no-progress", dest="no_progress", action="store_true")
    p.add_argument("--no-compile-ahead", dest="compile_ahead", action="store_false",
                   help="compile each program at its first call instead of while the previous cell runs")
    p.add_argument("--build-ahead", dest="build_ahead", type=int, default=1, metavar="N",
                   help="cells built and compiled at once, in threads, while one runs (default 1); builds at "
                        "once share Python's lock and took 2-3.6 times as long each on an H200 (BENCHMARKS.md, "
                        "\"Sweeps\")")
    p.add_argument("--compile-workers", dest="compile_workers", type=int, default=0, metavar="N",
                   help="other Python processes that compile the cells after the first, in order, into the compile "
                        "cache while the sweep runs; a cell's build then waits for its worker and loads its "
                        "programs (default 0: the sweep compiles every cell itself)")
    cli.add_determinism_flag(p)
    cli.add_compile_cache_flag(p)
    from sacgmm_jax.experiment import distributed

    distributed.add_flags(p)
    return p


def _yaml_value(text: str, what: str):
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"{what}: {text!r} is not a YAML value ({getattr(e, 'problem', None) or e})") from None


def _on_sigterm(signum, frame):
    from sacgmm_jax.experiment import sweep

    if not sweep.stop_at_next_chunk():   # else the group training stops after its chunk, keeping its state
        raise sweep.Terminated("SIGTERM")


def main(argv: list[str] | None = None) -> int:
    from sacgmm_jax.experiment import cli

    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        overrides = {}
        for item in args.set:
            key, eq, value = item.partition("=")
            if not eq:
                parser.error(f"--set expects KEY=VALUE, got {item!r}")
            overrides[key.strip()] = _yaml_value(value, f"--set {key.strip()}")
        only: dict[str, list] = {}
        for item in args.only:
            axis, eq, values = item.partition("=")
            if not eq or not values:
                parser.error(f"--only expects AXIS=V1[,V2...], got {item!r}")
            only.setdefault(axis.strip(), []).extend(_yaml_value(v, f"--only {axis.strip()}") for v in values.split(","))
        if args.deterministic:
            cli.use_deterministic_kernels()
        import jax

        from sacgmm_jax.experiment import distributed, sweep, sweep_spec
        from sacgmm_jax.refine.trainer import TrainConfig

        try:
            spec = sweep_spec.SweepSpec.load(args.spec, overrides)
        except ValueError as e:
            if not overrides:
                raise
            sweep_spec.SweepSpec.load(args.spec)   # the spec's own error, if it has one
            raise ValueError(f"{e} (--set applies to every run of the spec, also those --only leaves out: "
                             "put a key that only some runs take in a spec of those runs)") from None
        if args.compile_cache:
            cli.use_compile_cache(spec.base.get("cache_dir", TrainConfig.cache_dir))
        distributed.initialize_from_flags(args)
        out = args.out or f"results/{spec.name}"
        # SIGTERM: the finished runs are on disk already; a group training keeps its state after
        # its chunk (the next call goes on from it); run_sweep adds this call's times to timing.json.
        signal.signal(signal.SIGTERM, _on_sigterm)
        try:
            result = sweep.run_sweep(spec, out, progress=not args.no_progress, memory_limit=args.memory_limit,
                                     only=only, compile_ahead=args.compile_ahead, reuse=args.reuse,
                                     overwrite=args.overwrite, build_ahead=args.build_ahead,
                                     compile_workers=args.compile_workers)
        except sweep.Terminated:
            print(f"\nsweep {spec.name}: stopped by SIGTERM; its finished runs are in {out}/, their cells' times "
                  "in timing.json", file=sys.stderr, flush=True)
            sys.stdout.flush()
            os._exit(143)   # not waiting for the threads that may still compile the next cells
        if not distributed.is_main():
            return 0
        print(f"sweep {spec.name}: {result['runs']} runs in {result['cells']} cells "
              f"({result['skipped']} already done), {result['wall_s']:.0f} s on {jax.device_count()} x {jax.devices()[0]}")
        print(f"outputs in {out}/ (table.md, curves.png, cells/)")
        return 0

    return cli.main_of(body)


if __name__ == "__main__":
    sys.exit(main())
