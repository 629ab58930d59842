"""``dkmp simulate``: generate a simulated demonstration dataset (HDF5).

Register with :func:`register` on an argparse subparsers object; the handler is
:func:`run_simulate`. MuJoCo is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import time

from dkmp._io import check_writable
from dkmp.errors import InputError

#: Demonstrations drawn in the preview (first ones of each class).
PREVIEW_PER_CLASS = 1


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``simulate`` subcommand to ``subparsers`` and return its parser."""
    p = subparsers.add_parser(
        "simulate",
        help="generate a simulated demonstration dataset (MuJoCo)",
        description="Simulate gallbladder retractions by a scripted expert and write them to an "
        "HDF5 dataset with the paper's split.",
    )
    from dkmp.cli.args import DEMOS_MAX, bounded_int, path_type, seed_type, usable_cores

    cores = usable_cores()
    p.add_argument("--scenario", choices=("phantom", "ex-vivo"), required=True)
    p.add_argument(
        "--demos",
        type=bounded_int(3, DEMOS_MAX, multiple_of=3),
        required=True,
        help=f"number of demonstrations, a multiple of 3 from 3 to {DEMOS_MAX}",
    )
    p.add_argument("--seed", type=seed_type, default=0, help="random seed (default 0)")
    p.add_argument("--out", type=path_type, required=True, help="output .h5 file")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument(
        "--workers",
        type=bounded_int(1, cores),
        default=min(2, cores),
        help=f"worker processes, 1..{cores} (default {min(2, cores)})",
    )
    p.add_argument(
        "--preview",
        type=path_type,
        default=None,
        help="directory for preview PNGs (written together with the dataset, or not at all)",
    )
    p.add_argument(
        "--store-models",
        action="store_true",
        help="store each demonstration's compiled MuJoCo model (MJB with the state as a "
        "keyframe; adds 0.45-0.84 MB per demonstration, docs/simulation.md)",
    )
    p.set_defaults(func=run_simulate)
    return p


def run_simulate(args: argparse.Namespace) -> int:
    """Run ``dkmp simulate``; returns the exit code (0). Raises DkmpError on bad input."""
    from dkmp.data import CLASSES, write_dataset
    from dkmp.sim.generate import GenerationConfig, generate_dataset

    if args.preview is not None and args.preview.absolute() == args.out.absolute():
        raise InputError("--preview: must not be the --out file")
    check_writable(args.out, args.force, "--out")
    if args.preview is not None:
        check_writable(args.preview, args.force, "--preview")
    start = time.perf_counter()
    config = GenerationConfig(store_scene_model=bool(getattr(args, "store_models", False)))
    dataset = generate_dataset(
        args.scenario, args.demos, args.seed, n_workers=args.workers, config=config
    )
    if args.preview is None:
        write_dataset(args.out, dataset, force=args.force)
        files: list = []
    else:
        from dkmp._io import atomic_directory
        from dkmp.sim.preview import write_previews

        chosen = []
        for cls in CLASSES:
            chosen += [d for d in dataset.demos if d.next_class == cls][:PREVIEW_PER_CLASS]
        # Previews and dataset together: a dataset that fails to write takes its previews along.
        with atomic_directory(args.preview, force=args.force) as tmp:
            files = write_previews(chosen, tmp, args.scenario)
            write_dataset(args.out, dataset, force=args.force)
    seconds = time.perf_counter() - start
    print(f"wrote {len(dataset)} {args.scenario} demonstrations to {args.out} in {seconds:.1f} s")
    if args.preview is not None:
        print(f"wrote {len(files)} preview images to {args.preview}")
    return 0
