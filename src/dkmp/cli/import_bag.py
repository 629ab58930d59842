"""``dkmp import-bag``: import demonstrations from a ROS 2 bag into a dataset file (HDF5).

Register with :func:`register` on an argparse subparsers object; the handler is
:func:`run_import_bag`. ``rosbags`` (the optional extra ``dkmp[bags]``) is imported only when the
command runs.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path

from dkmp._io import check_writable
from dkmp.errors import DkmpError, InputError


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``import-bag`` subcommand to ``subparsers`` and return its parser."""
    p = subparsers.add_parser(
        "import-bag",
        help="import demonstrations from a ROS 2 bag (sqlite3 or mcap)",
        description="Read the demonstrations of a ROS 2 bag as a topic map describes them "
        "(poses, wrist forces, image, point cloud, pedal or time ranges; see "
        "docs/import-bag.md), resample them onto one clock in the robot's base frame, and "
        "write them as a dkmp dataset with their provenance.",
    )
    p.add_argument(
        "bag", type=Path, metavar="BAG", help="ROS 2 bag directory (or its .db3 / .mcap file)"
    )
    p.add_argument(
        "--topics", type=Path, required=True, metavar="MAP.toml", help="topic map (TOML)"
    )
    p.add_argument(
        "--labels",
        type=Path,
        default=None,
        metavar="FILE",
        help="labels file (TOML or JSON): class and landmarks per demonstration "
        "(default: the topic map's 'labels')",
    )
    p.add_argument(
        "--out", type=Path, required=True, metavar="DATA.h5", help="dataset file to write"
    )
    p.add_argument(
        "--split-seed",
        type=int,
        default=None,
        metavar="N",
        help="also store the paper's stratified train/val/test split, made with this seed "
        "(at least 9 demonstrations; unbalanced classes are stratified proportionally)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.set_defaults(func=run_import_bag)
    return p


def _same_file(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def check_output(out: Path, inputs: list[Path], force: bool) -> None:
    """Refuse an existing ``out`` without ``force``, and an ``out`` that is one of the inputs
    (or a file inside an input bag directory)."""
    check_writable(out, force)
    for path in inputs:
        candidates = [path] + (sorted(path.iterdir()) if path.is_dir() else [])
        for candidate in candidates:
            if _same_file(out, candidate):
                raise InputError(f"--out {out}: that is the input {candidate}; write elsewhere")


@contextlib.contextmanager
def _warnings_to_stderr() -> Iterator[None]:
    """Show the importer's logged warnings (skips, cuts, reorders) as one line each."""
    logger = logging.getLogger("dkmp.data.importers")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("dkmp import-bag: warning: %(message)s"))
    old_propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = old_propagate


def run_import_bag(args: argparse.Namespace) -> int:
    """Run ``dkmp import-bag``; returns the exit code (0). Raises DkmpError on bad input."""
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise DkmpError("import-bag needs the rosbags library: pip install 'dkmp[bags]'") from None
    from dkmp.data import write_dataset
    from dkmp.data.importers.rosbag import import_bag, load_inputs, storage_format

    tmap, labels = load_inputs(args.topics, args.labels)
    check_output(args.out, [args.bag, tmap.path, labels.path], args.force)
    with _warnings_to_stderr():
        result = import_bag(args.bag, tmap, labels)
    dataset = result.dataset
    if args.split_seed is not None:
        dataset = dataset.with_paper_split(args.split_seed)
    write_dataset(args.out, dataset, force=args.force)
    skipped = f", {len(result.skipped)} skipped" if result.skipped else ""
    print(
        f"imported {len(dataset)} demonstrations{skipped} from {args.bag} "
        f"({storage_format(args.bag)}) to {args.out}"
    )
    return 0
