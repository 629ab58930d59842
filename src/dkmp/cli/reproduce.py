"""``dkmp reproduce``: the paper's evaluation (Table I over repetitions, Fig. 4, the report)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dkmp._io import Output
from dkmp.cli.args import (
    DEMOS_MAX,
    EXIT_OK,
    SEED_MAX,
    SEEDS_MAX,
    UsageError,
    add_common,
    add_training,
    bounded_int,
    path_type,
    prepare,
    set_threads,
    training_config,
    usable_cores,
)


def _check_reproduce_sizes(args: argparse.Namespace, sizes: dict[str, int]) -> None:
    """Sizes the data source can split (three classes; the toy ex vivo set has two livers)."""
    for scenario, option in (("phantom", "--phantom-demos"), ("ex-vivo", "--ex-vivo-demos")):
        step = 6 if args.data_source == "toy" and scenario == "ex-vivo" else 3
        if sizes[scenario] % step:
            raise UsageError(
                f"argument {option}: expected a multiple of {step} with --data-source "
                f"{args.data_source}, got {sizes[scenario]}"
            )
    last = args.seed + args.seeds - 1
    if last > SEED_MAX:
        raise UsageError(
            f"argument --seeds: --seed {args.seed} with --seeds {args.seeds} runs up to seed "
            f"{last}; expected at most {SEED_MAX}"
        )


def cmd_reproduce(args: argparse.Namespace) -> int:
    """Table I, direction success and Fig. 4 for DKMP, DeepMP and the references."""
    from dkmp.experiments.reproduce import (
        PAPER_SIZES,
        ReproduceConfig,
        render_report,
        run_reproduction,
        simulated_source,
    )

    out = args.out
    sizes = dict(PAPER_SIZES)
    if args.phantom_demos:
        sizes["phantom"] = args.phantom_demos
    if args.ex_vivo_demos:
        sizes["ex-vivo"] = args.ex_vivo_demos
    _check_reproduce_sizes(args, sizes)
    prepare(args, {}, [Output("--out", out, directory=True)])
    set_threads(args.threads)
    config = ReproduceConfig(
        n_demos=sizes,
        seeds=args.seeds,
        deepmp_seeds=args.deepmp_seeds,
        workers=args.workers,
        seed=args.seed,
        progress=not args.quiet,
        methods=tuple(args.methods) if args.methods else ReproduceConfig().methods,
        dkmp=training_config(args),
    )
    if args.data_source == "toy":
        from functools import partial

        from dkmp.data.synthetic import toy_dataset

        source = partial(toy_dataset, salted=True)  # no cross-scenario twins
    else:
        source = simulated_source(n_workers=args.workers, progress=not args.quiet)
    t0 = time.perf_counter()
    summary = run_reproduction(
        config, out, source=source, force=args.force, source_name=args.data_source
    )
    print(render_report(summary), end="")
    print(f"report → {out / 'report.md'} ({time.perf_counter() - t0:.0f} s)")
    return EXIT_OK


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="the paper's evaluation: Table I, success rates, Fig. 4",
        description="Simulate both datasets at paper size once; then, for each of --seeds "
        "repetitions, split them anew, train DKMP, DeepMP (in --deepmp-seeds of them), the "
        "reference baselines and the oracle on phantom and ex vivo, evaluate phantom→phantom, "
        "phantom→ex vivo and ex vivo→ex vivo; write report.md (means with 95 % confidence "
        "intervals), metrics.json (every repetition) and the figures.",
    )
    p.add_argument("--out", type=path_type, default=Path("runs/reproduce"), help="output directory")
    p.add_argument(
        "--seeds",
        type=bounded_int(1, SEEDS_MAX),
        default=5,
        help=f"repetitions of split, training and evaluation on the data (simulated once), "
        f"1..{SEEDS_MAX} (default 5); figures become means with 95 %% confidence intervals",
    )
    p.add_argument(
        "--deepmp-seeds",
        type=bounded_int(1, SEEDS_MAX),
        default=2,
        help="how many of the repetitions also train DeepMP, the slowest method (default 2)",
    )
    for scenario, default in (("phantom", 252), ("ex-vivo", 270)):
        p.add_argument(
            f"--{scenario}-demos",
            type=bounded_int(9, DEMOS_MAX, multiple_of=3),
            default=None,
            help=f"{scenario.replace('-', ' ')} demonstrations, a multiple of 3 from 9 to "
            f"{DEMOS_MAX} (6 for toy ex vivo; default {default})",
        )
    p.add_argument(
        "--methods",
        nargs="+",
        default=None,
        choices=["DKMP", "DeepMP", "nearest-neighbour", "ridge", "ProMP mean", "oracle"],
        help="methods to compare (default all; oracle: the regression on the simulator's "
        "hidden scene parameters)",
    )
    p.add_argument(
        "--data-source",
        choices=["sim", "toy"],
        default="sim",
        help="sim: the MuJoCo simulator (default); toy: dkmp.data.synthetic, seconds",
    )
    cores = usable_cores()
    p.add_argument(
        "--workers",
        type=bounded_int(1, cores),
        default=min(2, cores),
        help=f"simulation and training processes, 1..{cores} (default {min(2, cores)}; the "
        "results do not depend on it)",
    )
    add_common(p)
    add_training(p)
    p.set_defaults(func=cmd_reproduce)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``dkmp reproduce``."""
    _add_reproduce(sub)
