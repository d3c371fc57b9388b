"""Train SAC-GMM or a baseline on one env.

    python train.py --env lever --num-envs 64
    python train.py --env peg --agent resgmm --noise 0 --no-sensor --out runs/peg_resgmm
    python train.py --config configs/my.yaml --sac.actor_lr 1e-4 --delta.mean_scale 0.02
    python train.py --env lever --demos my_demos.npz

Defaults come from the typed `TrainConfig`, then `configs/envs/<env>.yaml`, then
`configs/agents/<agent>.yaml`, then `--config FILE`, then flags. Every config key is a flag
(`--sac.batch_size 128`, or `--set sac.batch_size=128`); the list is at the end of --help.

The output directory belongs to one run: a second command on it stops with an error while the
first runs; repeating a finished or killed run's command is an error unless it says --resume
(continue from the newest checkpoint) or --overwrite (delete the run's outputs and start again).
"""
from __future__ import annotations

import sys

SHORT = {  # flag -> config key
    "env": "env", "agent": "agent", "num_envs": "num_envs", "seed": "seed", "steps": "interactions",
    "noise": "noise", "reward": "reward", "demos": "demos", "physics": "physics",
}


def _parser():
    from sacgmm_jax.experiment import cli
    from sacgmm_jax.refine.trainer import TrainConfig

    p = cli.Parser(description=__doc__, epilog=cli.config_help(TrainConfig()))
    p.add_argument("--env", help="peg | lever | door")
    p.add_argument("--agent", help="sacgmm | resgmm | sac | gmm")
    p.add_argument("--num-envs", dest="num_envs", help="parallel environments")
    p.add_argument("--seed")
    p.add_argument("--steps", help="interactions: SAC decisions stored (env steps for sac/resgmm)")
    p.add_argument("--noise", help="std (m) of the observed-target noise; 0 = noise-free ablation")
    p.add_argument("--reward", help="sparse | dense")
    p.add_argument("--physics", help="MJX implementation: jax (default) | warp (NVIDIA GPUs, needs warp-lang)")
    p.add_argument("--demos", metavar="FILE", help="fit the skill to these demonstrations (.npz / .csv; "
                   "sacgmm_jax/refine/demo_file.py) instead of the env's scripted expert")
    p.add_argument("--no-sensor", dest="no_sensor", action="store_true", help="sensor-free ablation")
    p.add_argument("--config", action="append", default=[], help="YAML file of config keys (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="any config key")
    p.add_argument("--out", help="output directory (default runs/<env>_<agent>_s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its newest checkpoint")
    p.add_argument("--overwrite", action="store_true", help="delete the run in --out (its outputs only) and start again")
    p.add_argument("--no-progress", dest="no_progress", action="store_true")
    cli.add_determinism_flag(p)
    cli.add_compile_cache_flag(p)
    from sacgmm_jax.experiment import distributed

    distributed.add_flags(p)
    return p


def parse(argv: list[str]):
    """(TrainConfig, args) from the command line; errors name the bad flag or key."""
    from sacgmm_jax.experiment import config as config_lib
    from sacgmm_jax.refine.trainer import TrainConfig

    parser = _parser()
    args, rest = parser.parse_known_args(argv)
    valid = config_lib.flat_keys(TrainConfig())
    overrides: dict[str, str] = {}
    i = 0
    while i < len(rest):
        tok = rest[i]
        if not tok.startswith("--"):
            parser.error(f"unexpected argument {tok!r}")
        key, eq, value = tok[2:].partition("=")
        key = key.replace("-", "_")
        if key not in valid:
            parser.error(f"unknown flag --{tok[2:].partition('=')[0]}; valid flags: "
                         f"{sorted('--' + k.replace('_', '-') for k in SHORT)} and every config key: {valid}")
        if not eq:
            if i + 1 >= len(rest):
                parser.error(f"flag --{key} needs a value")
            i += 1
            value = rest[i]
        overrides[key] = value
        i += 1
    for item in args.set:
        key, eq, value = item.partition("=")
        if not eq:
            parser.error(f"--set expects KEY=VALUE, got {item!r}")
        overrides[key.strip()] = value
    for flag, key in SHORT.items():
        if getattr(args, flag) is not None:
            overrides[key] = getattr(args, flag)
    if args.no_sensor:
        overrides["sensor"] = "false"

    try:
        cfg = config_lib.resolve(overrides, tuple(args.config))
    except ValueError as e:
        parser.error(str(e))
    return cfg, args


def main(argv: list[str] | None = None) -> int:
    from sacgmm_jax.experiment import cli

    def body() -> int:
        cfg, args = parse(sys.argv[1:] if argv is None else argv)
        if args.deterministic:
            cli.use_deterministic_kernels()
        if args.compile_cache:
            cli.use_compile_cache(cfg.cache_dir)
        from sacgmm_jax.experiment import distributed, run as run_lib

        distributed.initialize_from_flags(args)
        out = args.out or f"runs/{cfg.env}_{cfg.agent}_s{cfg.seed}"
        summary = run_lib.run(cfg, out, resume=args.resume, overwrite=args.overwrite,
                              progress=not args.no_progress)
        if distributed.is_main():
            print(run_lib.format_summary(summary))
            print(f"outputs in {out}/ (metrics.jsonl, success.png, summary.json)")
        return 0

    from sacgmm_jax.experiment.run import TrainingDiverged

    return cli.main_of(body, diverged=(TrainingDiverged,))


if __name__ == "__main__":
    sys.exit(main())
