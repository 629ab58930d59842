"""What the ``dkmp`` commands share: the exit statuses and limits, the argument types, the
input loaders whose errors name the option, the common options."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from dkmp import _interrupt
from dkmp._io import Output, check_outputs, remove_stale_temporaries
from dkmp._validate import path_type  # noqa: F401 (an argument type, re-exported)
from dkmp.errors import (
    InputError,
    about,  # noqa: F401 (the commands' error context, re-exported)
)

EXIT_OK = 0
EXIT_FAILURE = 1  # a bad input file or value, or a failure while running
EXIT_USAGE = 2  # a bad command-line argument (argparse's own status)
# predict: refused, the scene lies outside the model's training envelope (or, with --propose, a
# proposed landmark is below the confidence threshold); execute: nothing moved (refused, or
# not confirmed)
EXIT_OOD = 3
EXIT_FAULT = 4  # execute: the retraction ended in a fault; the robot holds
EXIT_INTERRUPTED = _interrupt.EXIT_INTERRUPTED  # 130: Ctrl-C, as a shell reports SIGINT

EXIT_STATUS = {
    EXIT_OK: "done",
    EXIT_FAILURE: "bad input file or value, or a failure while running",
    EXIT_USAGE: "bad command-line argument",
    EXIT_OOD: "refused: the scene lies outside what the model was trained on (--allow-ood), "
    "or a proposed landmark is below the confidence threshold (--accept-low-confidence); "
    "execute: nothing moved (refused or not confirmed)",
    EXIT_FAULT: "execute: the retraction ended in a fault, the robot holds",
    EXIT_INTERRUPTED: "interrupted",
    129: "execute, gui: SIGHUP (the robot held first)",
    143: "execute, gui: SIGTERM (the robot held first)",
}


# Limits of the numeric options, stated in --help; chosen so that nothing is allocated or
# started that cannot finish.
SEED_MAX = 2**32 - 1  # what every random generator dkmp seeds accepts


DEMOS_MAX = 10_000  # per scenario; the paper has 252 and 270


EPOCHS_MAX = 1_000_000


N_STEPS_MAX = 10_000  # trajectory points of one prediction


SEEDS_MAX = 100  # repetitions of a reproduction


LANDMARKS_MAX_BYTES = 1 << 20  # five points need a few hundred bytes


MESSAGE_MAX_CHARS = 1000  # an error message longer than this is cut


EPILOG = (
    "exit status: 0 done; 1 bad input file or value, or a failure while running (one line on "
    "stderr naming the option or file; --debug adds the traceback); 2 bad command-line argument; "
    "3 predict refused a scene outside the model's training envelope (--allow-ood), or execute "
    "did not move (refused or not confirmed); 4 execute ended in a fault (the robot holds); "
    "130 interrupted; 143 and 129 SIGTERM and SIGHUP of execute and gui (the robot held "
    "first). Outputs are written whole or not at all; an existing output is replaced only with "
    "--force; an output may not be, contain or lie among the files of an input, and a "
    "directory is replaced only if dkmp wrote everything in it."
)


class UsageError(InputError):
    """A command-line argument that argparse could not check alone (it depends on another);
    reported like argparse's own errors, with exit status 2."""


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def bounded_int(low: int, high: int, multiple_of: int = 1) -> Callable[[str], int]:
    """An argparse type: a whole number in ``low..high`` (and a multiple of ``multiple_of``)."""

    def parse(text: str) -> int:
        shown = text if len(text) <= 24 else text[:20] + "..."
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {shown!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected a number from {low} to {high}, got {shown}")
        if value % multiple_of:
            raise argparse.ArgumentTypeError(
                f"expected a multiple of {multiple_of} from {low} to {high}, got {value}"
            )
        return value

    parse.__name__ = "whole number"
    return parse


def bounded_float(low: float, high: float) -> Callable[[str], float]:
    """An argparse type: a finite number in ``low..high`` (both included)."""

    def parse(text: str) -> float:
        shown = text if len(text) <= 24 else text[:20] + "..."
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {shown!r}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"expected a number from {low} to {high}, got {shown}")
        return value

    parse.__name__ = "number"
    return parse


seed_type = bounded_int(0, SEED_MAX)


unit_interval = bounded_float(0.0, 1.0)  # a confidence, a fraction


def default_threads(environ: Mapping[str, str] | None = None) -> int:
    """Torch threads for training when ``--threads`` is not given: what ``OMP_NUM_THREADS``
    allows, else 1 (the endpoint network is too small to gain from more, and a second thread
    fighting another process for a core made training ten times slower); never more than the
    cores this process may use."""
    environ = os.environ if environ is None else environ
    try:
        wanted = int(environ.get("OMP_NUM_THREADS", "1"))
    except ValueError:
        wanted = 1
    return max(1, min(wanted, usable_cores()))


def set_threads(n: int | None) -> None:
    import torch

    torch.set_num_threads(default_threads() if n is None else min(n, usable_cores()))


def training_config(args: argparse.Namespace):
    from dkmp.model.endpoint import TrainingConfig
    from dkmp.model.policy import DKMPConfig

    overrides = {"seed": args.seed, "progress": not args.quiet}
    if args.epochs is not None:
        overrides["max_epochs"] = args.epochs
    return DKMPConfig(training=TrainingConfig(**overrides))


def say(args: argparse.Namespace, text: str) -> None:
    print(f"dkmp {args.command}: {text}", file=sys.stderr)


def prepare(
    args: argparse.Namespace,
    inputs: Mapping[str, Path | None],
    outputs: Sequence[Output],
) -> None:
    """Before any work: refuse outputs that would lose data, and clear what killed runs left
    beside them (reported on stderr)."""
    check_outputs(outputs, inputs, args.force)
    for directory in sorted({o.path.absolute().parent for o in outputs}):
        sweep = remove_stale_temporaries(directory)
        if sweep.removed:
            n = len(sweep.removed)
            what = "a temporary" if n == 1 else f"{n} temporaries"
            say(args, f"removed {what} of killed dkmp runs in {directory}")
        for path, target in sweep.orphaned:
            say(
                args,
                f"warning: {path} holds the previous {target} of a killed dkmp run; rename it "
                "back if you want it",
            )
        if sweep.kept:
            more = f" and {len(sweep.kept) - 1} more" if len(sweep.kept) > 1 else ""
            say(
                args,
                f"warning: left {sweep.kept[0]}{more}: an older dkmp's or another host's "
                "temporary; remove it if no dkmp is writing there",
            )


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number")


def read_landmarks(path: Path, option: str = "--landmarks"):
    """Read one scene's landmarks from a JSON file of at most :data:`LANDMARKS_MAX_BYTES`:
    ``{"start": [x, y, z], ...}``, a 5 x 3 list, or either under a ``"landmarks"`` key (so a
    ``predict`` output can be read back).

    Raises
    ------
    InputError
        Naming ``option`` and the file: unreadable, too large, not UTF-8, not JSON, nested too
        deeply, or not five valid landmarks.
    """
    from dkmp.landmarks import Landmarks

    where = f"{option} {path}"
    try:
        with open(path, "rb") as f:
            data = f.read(LANDMARKS_MAX_BYTES + 1)  # bounded: the path may be /dev/zero
    except OSError as exc:
        raise InputError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    if len(data) > LANDMARKS_MAX_BYTES:
        raise InputError(
            f"{where}: larger than {LANDMARKS_MAX_BYTES >> 20} MiB; expected a small JSON file "
            "with five landmarks"
        )
    if not data.strip():
        raise InputError(f"{where}: is empty; expected JSON with five landmarks")
    try:
        raw = json.loads(data.decode("utf-8-sig"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise InputError(f"{where}: not UTF-8 text; expected JSON") from None
    except RecursionError:
        raise InputError(f"{where}: JSON nested too deeply; expected five landmarks") from None
    except ValueError as exc:
        reason = str(exc)
        if "integer string conversion" in reason:  # Python's own limit, 4300 digits
            reason = "a number with thousands of digits"
        raise InputError(f"{where}: not valid JSON ({reason})") from None
    if isinstance(raw, dict) and "landmarks" in raw:
        raw = raw["landmarks"]
    try:
        return Landmarks.from_dict(raw) if isinstance(raw, dict) else Landmarks.from_array(raw)
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        raise InputError(f"{where}: {exc}") from None


def add_common(p: argparse.ArgumentParser, seed: bool = True) -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help="replace existing outputs (only what dkmp wrote; never an input)",
    )
    if seed:
        p.add_argument(
            "--seed", type=seed_type, default=0, help=f"random seed, 0..{SEED_MAX} (default 0)"
        )


def add_training(p: argparse.ArgumentParser) -> None:
    cores = usable_cores()
    p.add_argument(
        "--epochs",
        type=bounded_int(1, EPOCHS_MAX),
        default=None,
        help=f"largest number of training epochs of the endpoint network, 1..{EPOCHS_MAX}",
    )
    p.add_argument(
        "--threads",
        type=bounded_int(1, cores),
        default=None,
        help=f"torch threads for training, 1..{cores} (the usable cores; default: "
        "OMP_NUM_THREADS, else 1)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_debug(p: argparse.ArgumentParser, top: bool = False) -> None:
    # On the sub-commands, SUPPRESS keeps `dkmp --debug train` from being reset by train's
    # default.
    p.add_argument(
        "--debug",
        action="store_true",
        default=False if top else argparse.SUPPRESS,
        help="show the traceback of an error",
    )


def read_data(option: str, path: Path, heavy: bool = False, demos: list[int] | None = None):
    """:func:`dkmp.data.hdf5.read_input`, imported when a command reads a dataset (h5py is
    not a cost of every command's start)."""
    from dkmp.data.hdf5 import read_input

    return read_input(option, path, heavy, demos)


def load_model(option: str, path: Path):
    """:func:`dkmp.model.policy.load_policy`, imported when a command loads a model."""
    from dkmp.model.policy import load_policy

    return load_policy(path, option)
