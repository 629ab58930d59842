"""``dkmp train``: DKMP trained on a dataset file, saved as a model directory."""

from __future__ import annotations

import argparse

from dkmp._io import Output, require_input
from dkmp.cli.args import (
    EXIT_OK,
    about,
    add_common,
    add_training,
    path_type,
    prepare,
    read_data,
    set_threads,
    training_config,
)


def cmd_train(args: argparse.Namespace) -> int:
    from dkmp._io import atomic_directory
    from dkmp.experiments.plots import plot_training_curve
    from dkmp.model.policy import DKMPPolicy

    data = require_input("--data", args.data)
    out = args.out
    prepare(args, {"--data": data}, [Output("--out", out, directory=True)])
    set_threads(args.threads)
    ds = read_data("--data", data)
    with about("--data", data):
        train, val = ds.subset("train"), ds.subset("val")
    policy = DKMPPolicy(training_config(args))
    # The model and its figure appear together: the run writes into one temporary directory,
    # renamed into place at the end.
    with atomic_directory(out, force=args.force) as tmp:
        with about("--data", data):  # what fit refuses is in the training data
            policy.fit(train, val)
        policy.training_summary["scenario"] = train[0].scenario
        policy.training_summary["data"] = str(data)
        policy.save(tmp, force=True)
        plot_training_curve(policy.history.to_dict(), tmp / "training_curve.png", force=True)
    s = policy.training_summary
    print(
        f"trained DKMP on {s['n_train']} demonstrations (validation {s['n_val']}): EM "
        f"{s['em_iterations']} iterations; network {s['epochs_run']} epochs, best epoch "
        f"{s['best_epoch']}, {s['training_seconds']:.1f} s → {out}"
    )
    return EXIT_OK


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train DKMP on a dataset's train/val split",
        description="Train DKMP (ProMP by EM + endpoint network) on FILE.h5.",
    )
    p.add_argument("--data", type=path_type, required=True, help="dataset file (HDF5, dkmp format)")
    p.add_argument("--out", type=path_type, required=True, help="model directory to write")
    add_common(p)
    add_training(p)
    p.set_defaults(func=cmd_train)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``dkmp train``."""
    _add_train(sub)
