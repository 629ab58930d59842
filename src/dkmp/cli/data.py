"""``dkmp split``: store a stratified train/val/test split in a dataset file.

Register with :func:`register` on an argparse subparsers object; the handler is
:func:`run_split`.
"""

from __future__ import annotations

import argparse
import math
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

from dkmp._io import check_writable
from dkmp.errors import DatasetError, InputError, OutputExistsError

if TYPE_CHECKING:
    from dkmp.data import DemonstrationSet


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {value}")
    return value


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and 0 <= value <= 1):
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text!r}")
    return value


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``split`` subcommand to ``subparsers`` and return its parser."""
    p = subparsers.add_parser(
        "split",
        help="store a stratified train/val/test split in a dataset",
        description="Split the demonstrations of DATA.h5 into train, validation and test sets, "
        "stratified by the class of the next dissection point (proportionally when the classes "
        "are unbalanced) and spread over specimens, and write the dataset with the split to "
        "--out (or back to DATA.h5 with --force). Default sizes: the paper's (Sec. III.C).",
    )
    p.add_argument("data", type=Path, metavar="DATA.h5", help="dataset file (HDF5, dkmp format)")
    sizes = p.add_mutually_exclusive_group()
    sizes.add_argument(
        "--sizes",
        nargs=3,
        type=_count,
        metavar=("TRAIN", "VAL", "TEST"),
        help="numbers of demonstrations, adding up to the dataset's",
    )
    sizes.add_argument(
        "--fractions",
        nargs=3,
        type=_fraction,
        metavar=("TRAIN", "VAL", "TEST"),
        help="fractions adding up to 1 (sizes rounded by largest remainder)",
    )
    p.add_argument("--seed", type=_count, default=0, help="split seed (default 0)")
    p.add_argument(
        "--out", type=Path, default=None, metavar="OUT.h5", help="output file (default: DATA.h5)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite --out, or replace DATA.h5 (atomically) when --out is not given",
    )
    p.set_defaults(func=run_split)
    return p


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and a.samefile(b))
    except OSError:
        return False


def run_split(args: argparse.Namespace) -> int:
    """Run ``dkmp split``; returns the exit code (0). Raises DkmpError on bad input."""
    from dkmp.data import paper_split_sizes, read_dataset, split_sizes, write_dataset

    out = args.data if args.out is None else args.out
    in_place = _same_file(args.data, out)
    if in_place and not args.force:
        if not args.data.exists():
            raise DatasetError(f"{args.data}: no such dataset file")
        raise OutputExistsError(
            f"{out} is the input; give --out OUT.h5, or --force to replace {args.data} "
            "(atomically: it stays as it is if anything fails)"
        )
    if not in_place:
        check_writable(out, args.force)
    # Read everything (images, clouds): the whole dataset is written back with the split.
    dataset = read_dataset(args.data)
    n = len(dataset)
    if args.sizes is not None:
        if sum(args.sizes) != n:
            raise InputError(
                f"--sizes: expected three counts adding up to {n} (the demonstrations in "
                f"{args.data}), got {' '.join(map(str, args.sizes))}"
            )
        sizes = tuple(args.sizes)
    elif args.fractions is not None:
        sizes = split_sizes(n, args.fractions)
    else:
        scenario = dataset.demos[0].scenario if dataset.demos else "phantom"
        sizes = paper_split_sizes(n, scenario)
    split = dataset.with_split(sizes, args.seed)
    write_dataset(out, split, force=True if in_place else args.force)
    print(describe_split(split, args.data, args.seed))
    print(f"wrote {out}")
    return 0


def describe_split(dataset: DemonstrationSet, data: Path, seed: int) -> str:
    """A table of the split sizes per class and per specimen, headed by the method."""
    from dkmp.data import CLASSES, SPLITS

    rows: list[tuple[str, list[int]]] = []
    members = {k: [dataset.demos[i] for i in dataset.splits[k]] for k in SPLITS}
    for cls in CLASSES:
        rows.append((cls, [sum(d.next_class == cls for d in members[k]) for k in SPLITS]))
    specimens = sorted(Counter(d.specimen for d in dataset.demos))
    for sp in specimens:
        rows.append((sp, [sum(d.specimen == sp for d in members[k]) for k in SPLITS]))
    rows.append(("total", [len(members[k]) for k in SPLITS]))
    width = max(len(name) for name, _ in rows) + 2
    lines = [
        f"split {len(dataset)} demonstrations of {data} (seed {seed}): {dataset.split_method}",
        " " * width + "".join(f"{k:>7}" for k in SPLITS),
    ]
    lines += [f"{name:<{width}}" + "".join(f"{v:>7}" for v in values) for name, values in rows]
    return "\n".join(lines)
