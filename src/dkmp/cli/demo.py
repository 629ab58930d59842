"""``dkmp demo``: the whole pipeline on the analytic toy scene, in seconds."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dkmp._io import Output
from dkmp.cli.args import (
    DEMOS_MAX,
    EXIT_OK,
    add_common,
    add_training,
    bounded_int,
    path_type,
    prepare,
    set_threads,
    training_config,
)


def cmd_demo(args: argparse.Namespace) -> int:
    """Main job on an embedded default: toy data → train → evaluate → table + figure."""
    from dkmp._io import atomic_directory
    from dkmp.data import write_dataset
    from dkmp.data.synthetic import toy_dataset
    from dkmp.experiments.plots import (
        TableRow,
        markdown_table,
        plot_top_view,
        plot_training_curve,
        write_tables,
    )
    from dkmp.model.metrics import evaluate_trajectories
    from dkmp.model.policy import DKMPPolicy

    out = args.out
    prepare(args, {}, [Output("--out", out, directory=True)])
    set_threads(args.threads)
    t0 = time.perf_counter()
    rows = []
    # Everything goes into one temporary directory, renamed into place when all is written.
    with atomic_directory(out, force=args.force) as tmp:
        for scenario in ("phantom", "ex-vivo"):
            n = args.demos or (252 if scenario == "phantom" else 270)
            ds = toy_dataset(scenario, n, args.seed)
            write_dataset(tmp / f"{scenario}.h5", ds)
            policy = DKMPPolicy(training_config(args))
            policy.fit(ds.subset("train"), ds.subset("val"))
            policy.training_summary["scenario"] = scenario
            policy.save(tmp / f"model-{scenario}")
            plot_training_curve(policy.history.to_dict(), tmp / f"training-curve-{scenario}.png")
            test = ds.subset("test")
            pred = policy.predict_trajectories(test)
            rows.append(TableRow(scenario, scenario, "DKMP", evaluate_trajectories(pred, test)))
            plot_top_view(
                test,
                pred,
                tmp / f"fig4-{scenario}.png",
                f"DKMP, trained and tested on toy {scenario} (n={len(test)})",
            )
        write_tables(rows, tmp / "table")
    print(markdown_table(rows), end="")
    print(
        f"toy data (dkmp.data.synthetic), seed {args.seed}; results in {out} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    return EXIT_OK


def _add_demo(sub: argparse._SubParsersAction) -> None:
    demos_help = f"a multiple of 6 from 12 to {DEMOS_MAX}"

    p = sub.add_parser(
        "demo",
        help="the main job on an embedded default (toy data)",
        description="Generate toy demonstration sets for both scenarios, train, "
        "evaluate, print the table and write the figures.",
    )
    p.add_argument(
        "--out",
        type=path_type,
        default=Path("runs/demo"),
        help="output directory (default runs/demo)",
    )
    p.add_argument(
        "--demos",
        type=bounded_int(12, DEMOS_MAX, multiple_of=6),
        default=None,
        help=f"demonstrations per scenario, {demos_help} (three classes, two ex vivo livers; "
        "default: the paper's 252 and 270)",
    )
    add_common(p)
    add_training(p)
    p.set_defaults(func=cmd_demo)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``dkmp demo``."""
    _add_demo(sub)
