"""``dkmp study``: learning curves, few-shot transfer and the coverage of the endpoint region.

Register with :func:`register` on an argparse subparsers object; the work is
:func:`dkmp.experiments.study.run_study`.  The datasets are the two simulated ones of ``dkmp
reproduce``
(given with ``--phantom``/``--ex-vivo``, or simulated at the paper's sizes with ``--seed``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``study`` subcommand to ``subparsers`` and return its parser."""
    from dkmp.cli.args import SEEDS_MAX, bounded_int, path_type, seed_type, usable_cores
    from dkmp.experiments.methods import METHODS

    cores = usable_cores()
    p = subparsers.add_parser(
        "study",
        help="learning curves, few-shot transfer phantom → ex vivo, endpoint-region coverage",
        description="How much data DKMP needs: endpoint error and direction success against "
        "the number of training demonstrations for DKMP and the compared methods, phantom-"
        "trained DKMP adapted with k ex vivo demonstrations against training on the k alone, "
        "and the coverage of the calibrated 90 % endpoint region.",
    )
    p.add_argument("--phantom", type=path_type, default=None, help="phantom dataset (.h5)")
    p.add_argument("--ex-vivo", type=path_type, default=None, help="ex vivo dataset (.h5)")
    p.add_argument("--out", type=path_type, default=Path("runs/study"), help="output directory")
    p.add_argument("--seed", type=seed_type, default=0, help="first seed (data and training)")
    p.add_argument(
        "--seeds",
        type=bounded_int(1, SEEDS_MAX),
        default=None,
        help="repetitions per size for DKMP and the references (default 3)",
    )
    p.add_argument("--methods", nargs="+", choices=list(METHODS), default=None)
    p.add_argument(
        "--reduced", action="store_true", help="a fast smoke run (tiny sizes and epochs)"
    )
    p.add_argument(
        "--workers",
        type=bounded_int(1, cores),
        default=min(2, cores),
        help="simulation processes when the datasets are simulated",
    )
    p.add_argument(
        "--threads",
        type=bounded_int(1, cores),
        default=None,
        help="torch threads (default: OMP_NUM_THREADS, else 1)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run_study_command)
    return p


def run_study_command(args: argparse.Namespace) -> int:
    """Run ``dkmp study``; returns 0."""
    from dkmp._io import Output, check_outputs, require_input
    from dkmp.cli.args import about, set_threads
    from dkmp.data import read_dataset
    from dkmp.experiments.study import StudyConfig, reduced, run_study

    inputs = {}
    for option, path in (("--phantom", args.phantom), ("--ex-vivo", args.ex_vivo)):
        if path is not None:
            inputs[option] = require_input(option, path)
    check_outputs([Output("--out", args.out, directory=True)], inputs, args.force)
    set_threads(args.threads)
    say = (lambda text: None) if args.quiet else (lambda text: print(text, file=sys.stderr))
    start = time.perf_counter()
    datasets, notes = {}, []
    for scenario, option, path in (
        ("phantom", "--phantom", args.phantom),
        ("ex-vivo", "--ex-vivo", args.ex_vivo),
    ):
        if path is not None:
            with about(option, path):  # DeepMP needs the images, nobody the point clouds
                datasets[scenario] = read_dataset(path, point_clouds=False)
            notes.append(f"{scenario}: {path}")
        else:
            from dkmp.assist.default_model import DEFAULT_DEMOS
            from dkmp.sim.generate import generate_dataset

            n = DEFAULT_DEMOS[scenario]
            say(f"simulating {n} {scenario} demonstrations (seed {args.seed})")
            datasets[scenario] = generate_dataset(
                scenario, n, args.seed, n_workers=args.workers, progress=not args.quiet
            )
            notes.append(f"{scenario}: simulated, {n} demonstrations, seed {args.seed}")
    config = StudyConfig(seed=args.seed)
    if args.reduced:
        config = reduced(config)
    if args.seeds is not None:
        config = replace(config, seeds=args.seeds)
    if args.methods:
        config = replace(config, methods=tuple(args.methods))
    summary = run_study(
        config, args.out, datasets, force=args.force, log=say, data_note="; ".join(notes)
    )
    print(
        f"study written to {args.out} (report.md, study.json, learning-curves.png, "
        f"few-shot.png) in {time.perf_counter() - start:.0f} s "
        f"(study itself {summary['total_seconds']:.0f} s)"
    )
    return 0
