"""The ``dkmp`` command.

Every sub-command has ``--help`` and checks all its options, inputs and outputs before it starts
working.  Whatever goes wrong is one line on stderr that names the option or the file (``--debug``
adds the traceback); outputs appear whole or not at all.  Exit status: :data:`EXIT_STATUS`.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import json
import math
import os
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

import dkmp_entry
from dkmp._io import Output, check_outputs, remove_stale_temporaries, require_input
from dkmp.errors import (
    DatasetError,
    DemonstrationIndexError,
    DkmpError,
    InputError,
    ModelFileError,
)

EXIT_OK = 0
EXIT_FAILURE = 1  # a bad input file or value, or a failure while running
EXIT_USAGE = 2  # a bad command-line argument (argparse's own status)
EXIT_OOD = 3  # predict: refused, the scene lies outside the model's training envelope (or,
# with --propose, a proposed landmark is below the confidence threshold)
EXIT_INTERRUPTED = dkmp_entry.EXIT_INTERRUPTED  # 130: Ctrl-C, as a shell reports SIGINT
EXIT_STATUS = {
    EXIT_OK: "done",
    EXIT_FAILURE: "bad input file or value, or a failure while running",
    EXIT_USAGE: "bad command-line argument",
    EXIT_OOD: "refused: the scene lies outside what the model was trained on (--allow-ood), "
    "or a proposed landmark is below the confidence threshold (--accept-low-confidence)",
    EXIT_INTERRUPTED: "interrupted",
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
    "3 predict refused a scene outside the model's training envelope (--allow-ood); "
    "130 interrupted. Outputs are written whole or not at all; an existing output is replaced "
    "only with --force; an output may not be, contain or lie among the files of an input, and a "
    "directory is replaced only if dkmp wrote everything in it."
)


class UsageError(InputError):
    """A command-line argument that argparse could not check alone (it depends on another);
    reported like argparse's own errors, with exit status 2."""


# -- argument types ---------------------------------------------------------------------------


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


def path_type(text: str) -> Path:
    """An argparse type: a non-empty path."""
    if not text or "\0" in text:
        raise argparse.ArgumentTypeError(f"expected a path, got {text!r}")
    return Path(text)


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


def _set_threads(n: int | None) -> None:
    import torch

    torch.set_num_threads(default_threads() if n is None else min(n, usable_cores()))


def _training_config(args: argparse.Namespace):
    from dkmp.endpoint import TrainingConfig
    from dkmp.policy import DKMPConfig

    overrides = {"seed": args.seed, "progress": not args.quiet}
    if args.epochs is not None:
        overrides["max_epochs"] = args.epochs
    return DKMPConfig(training=TrainingConfig(**overrides))


# -- checks and reading, shared by the commands -----------------------------------------------


def _say(args: argparse.Namespace, text: str) -> None:
    print(f"dkmp {args.command}: {text}", file=sys.stderr)


def _prepare(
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
            _say(args, f"removed {what} of killed dkmp runs in {directory}")
        for path, target in sweep.orphaned:
            _say(
                args,
                f"warning: {path} holds the previous {target} of a killed dkmp run; rename it "
                "back if you want it",
            )
        if sweep.kept:
            more = f" and {len(sweep.kept) - 1} more" if len(sweep.kept) > 1 else ""
            _say(
                args,
                f"warning: left {sweep.kept[0]}{more}: an older dkmp's or another host's "
                "temporary; remove it if no dkmp is writing there",
            )


def _name_option(exc: DkmpError, option: str, path: Path) -> None:
    """Make ``exc``'s message start with the option (and the file) it is about."""
    message = str(exc)
    if message.startswith(option):
        return
    exc.args = (
        f"{option} {message}" if message.startswith(str(path)) else f"{option} {path}: {message}",
    )


@contextlib.contextmanager
def _about(option: str, path: Path) -> Iterator[None]:
    """Errors raised in the block are about the input ``option`` names."""
    try:
        yield
    except DkmpError as exc:
        _name_option(exc, option, path)
        raise


def _read_data(option: str, path: Path, heavy: bool = False, demos: list[int] | None = None):
    """The dataset at ``path``, light (no images or point clouds) unless ``heavy`` (then for
    the demonstrations ``demos`` only, or all); errors name ``option``."""
    from dkmp.data import read_dataset

    try:
        with _about(option, path):
            return read_dataset(path, images=heavy, point_clouds=heavy, demos=demos)
    except OSError as exc:
        raise DatasetError(f"{option} {path}: cannot read it ({exc.strerror or exc})") from exc
    except (ValueError, TypeError, KeyError, IndexError, OverflowError, RecursionError) as exc:
        if isinstance(exc, DkmpError):
            raise
        raise DatasetError(
            f"{option} {path}: not a readable dkmp dataset ({type(exc).__name__}: {exc})"
        ) from exc


def _load_model(option: str, path: Path):
    """The DKMP policy saved at ``path``; errors name ``option``."""
    from dkmp.policy import DKMPPolicy

    try:
        with _about(option, path):
            return DKMPPolicy.load(path)
    except OSError as exc:
        raise ModelFileError(f"{option} {path}: cannot read it ({exc.strerror or exc})") from exc
    except (
        ValueError,
        TypeError,
        KeyError,
        IndexError,
        AttributeError,
        OverflowError,
        RecursionError,
        MemoryError,
    ) as exc:
        if isinstance(exc, DkmpError):
            raise
        raise ModelFileError(
            f"{option} {path}: not a valid dkmp model ({type(exc).__name__}: {exc})"
        ) from exc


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


# -- train ------------------------------------------------------------------------------------


def cmd_train(args: argparse.Namespace) -> int:
    from dkmp._io import atomic_directory
    from dkmp.evaluation import plot_training_curve
    from dkmp.policy import DKMPPolicy

    data = require_input("--data", args.data)
    out = args.out
    _prepare(args, {"--data": data}, [Output("--out", out, directory=True)])
    _set_threads(args.threads)
    ds = _read_data("--data", data)
    with _about("--data", data):
        train, val = ds.subset("train"), ds.subset("val")
    policy = DKMPPolicy(_training_config(args))
    # The model and its figure appear together: the run writes into one temporary directory,
    # renamed into place at the end.
    with atomic_directory(out, force=args.force) as tmp:
        with _about("--data", data):  # what fit refuses is in the training data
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


# -- evaluate ---------------------------------------------------------------------------------


def cmd_evaluate(args: argparse.Namespace) -> int:
    from dkmp._io import atomic_files, write_json
    from dkmp.evaluation import TableRow, evaluate_trajectories, markdown_table, plot_top_view

    model = require_input("--model", args.model, "directory")
    data = require_input("--data", args.data)
    out_json = args.out_json or model / f"metrics-{args.split}.json"
    figure = args.figure or out_json.with_suffix(".png")
    outputs = [Output("--out-json", out_json), Output("--figure", figure)]
    _prepare(args, {"--model": model, "--data": data}, outputs)
    policy = _load_model("--model", model)
    ds = _read_data("--data", data)
    with _about("--data", data):
        demos = ds.subset(args.split)
        if not demos:
            raise InputError(f"holds no demonstrations in the split --split {args.split}")
        pred = policy.predict_trajectories(demos, policy.config.n_steps)
        metrics = evaluate_trajectories(pred, demos)
    scenario = demos[0].scenario
    row = TableRow(scenario, policy.training_summary.get("scenario", "?"), "DKMP", metrics)
    summary = {"model": str(model), "data": str(data), "split": args.split, **metrics.to_dict()}
    title = f"DKMP on {scenario} ({args.split}, n={len(demos)})"
    with atomic_files([out_json, figure], force=args.force) as (json_tmp, figure_tmp):
        write_json(json_tmp, summary, force=True)
        plot_top_view(demos, pred, figure_tmp, title, force=True)
    print(markdown_table([row]), end="")
    print(f"metrics → {out_json}, figure → {figure}")
    return EXIT_OK


# -- predict ----------------------------------------------------------------------------------


def _check_predict_options(args: argparse.Namespace) -> None:
    """The combinations of ``predict``'s options argparse cannot check alone."""
    proposing = ("--scene", args.scene), ("--demo", args.demo), ("--cloud", args.cloud)
    if not args.propose:
        given = [o for o, v in proposing if v is not None]
        if args.accept_low_confidence:
            given.append("--accept-low-confidence")
        if args.confidence_threshold is not None:
            given.append("--confidence-threshold")
        if given:
            raise UsageError(f"argument {given[0]}: only with --propose")
        return
    if (args.scene is None) == (args.cloud is None):
        raise UsageError(
            "argument --propose: give the scene as --scene FILE.h5 --demo I, or as --cloud "
            "FILE.npz (one of them)"
        )
    if args.scene is not None and args.demo is None:
        raise UsageError("argument --scene: needs --demo I (the demonstration's index)")
    if args.cloud is not None and args.demo is not None:
        raise UsageError("argument --demo: only with --scene")


def _proposed_landmarks(args: argparse.Namespace, scene: Path):
    """Propose the landmarks of ``predict``'s scene: the :class:`~dkmp.proposal.Proposal`.

    From ``--scene FILE.h5 --demo I`` (the demonstration's cloud, its segmentation mapped
    through the dataset's camera) or ``--cloud FILE.npz`` (:func:`dkmp.proposal.load_cloud_npz`).
    Errors name the option and the file.
    """
    from dkmp.proposal import (
        DEFAULT_CONFIDENCE_THRESHOLD,
        GeometricProposer,
        load_cloud_npz,
    )

    threshold = args.confidence_threshold
    proposer = GeometricProposer(
        threshold=DEFAULT_CONFIDENCE_THRESHOLD if threshold is None else threshold
    )
    if args.cloud is not None:
        with _about("--cloud", scene):
            cloud, labels, camera = load_cloud_npz(scene)
            return proposer.propose(cloud, labels, camera)
    from dkmp.proposal_eval import camera_from_metadata, scene_labels

    # The one scene's cloud and image only (a file's clouds can be large).
    try:
        dataset = _read_data("--scene", scene, heavy=True, demos=[args.demo])
    except DemonstrationIndexError as exc:
        n = exc.n_demos
        raise InputError(
            f"--demo {args.demo}: {scene} holds {n} demonstrations (indices 0..{n - 1})"
        ) from None
    demo = dataset.demos[args.demo]
    where = f"--scene {scene}"
    if demo.point_cloud.shape[0] == 0:
        raise InputError(f"{where}: demonstration {args.demo} has no point cloud to propose from")
    with _about("--scene", scene):
        camera = camera_from_metadata(dataset.metadata)
    labels = scene_labels(demo)
    if labels is not None and camera is None:
        raise InputError(
            f"{where}: the metadata has no 'camera' (as dkmp simulate writes it) to map "
            f"demonstration {args.demo}'s segmentation onto its point cloud"
        )
    with _about("--scene", scene):
        return proposer.propose(demo.point_cloud, labels, camera)


def cmd_predict(args: argparse.Namespace) -> int:
    from dkmp._io import write_json

    _check_predict_options(args)
    model = require_input("--model", args.model, "directory")
    outputs = [Output("--out", args.out)] if args.out else []
    proposal = None
    if args.propose:
        option = "--scene" if args.scene is not None else "--cloud"
        scene = require_input(option, args.scene if args.scene is not None else args.cloud)
        _prepare(args, {"--model": model, option: scene}, outputs)
        proposal = _proposed_landmarks(args, scene)
        print(proposal.table(), file=sys.stderr)
        low = proposal.low_confidence()
        missing = [p.name for p in proposal.landmarks if p.position is None]
        reason = None
        if missing:
            reason = f"no position proposed for {', '.join(missing)}"
        elif low and not args.accept_low_confidence:
            reason = (
                f"confidence below {proposal.threshold:.2f} for {', '.join(low)} "
                "(--accept-low-confidence predicts anyway)"
            )
        if reason is None:
            try:
                landmarks = proposal.as_landmarks()
            except InputError as exc:
                reason = f"the proposed landmarks are not valid ({exc})"
        if reason is None and low:
            _say(
                args,
                f"warning: predicting with {', '.join(low)} below the confidence threshold "
                f"{proposal.threshold:.2f} (--accept-low-confidence)",
            )
        if reason is not None:
            print(
                f"dkmp predict: refused (exit 3): {reason}; click these landmarks and pass "
                "them with --landmarks",
                file=sys.stderr,
            )
            result = {"refused": True, "reason": reason, "proposal": proposal.to_dict()}
            if args.out:
                write_json(args.out, result, force=args.force)
            else:
                json.dump(result, sys.stdout)
                sys.stdout.write("\n")
            return EXIT_OOD
        landmarks_option, landmarks_file = option, scene
    else:
        landmarks_file = require_input("--landmarks", args.landmarks, "readable")
        _prepare(args, {"--model": model, "--landmarks": landmarks_file}, outputs)
        landmarks = read_landmarks(landmarks_file)
        landmarks_option = "--landmarks"
    policy = _load_model("--model", model)
    with _about(landmarks_option, landmarks_file):
        pred = policy.predict(landmarks, args.n_steps)
        explanation = policy.explain(landmarks)
    result = {"landmarks": landmarks.to_dict(), **pred.to_dict()}
    result["attribution"] = explanation.to_dict()
    if proposal is not None:
        result["proposal"] = proposal.to_dict()
    verdict = pred.verdict
    if not verdict.in_distribution:
        refused = not args.allow_ood
        action = "refused (exit 3; --allow-ood outputs it)" if refused else "output anyway"
        print(f"dkmp predict: warning: {verdict.message()}; {action}", file=sys.stderr)
        if refused:
            result = {
                "refused": True,
                "landmarks": result["landmarks"],
                "in_distribution": result["in_distribution"],
            }
            if proposal is not None:
                result["proposal"] = proposal.to_dict()
    if args.out:
        write_json(args.out, result, force=args.force)
        print(f"trajectory ({len(pred.phases)} points) → {args.out}")
    else:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    return EXIT_OOD if result.get("refused") else EXIT_OK


# -- demo -------------------------------------------------------------------------------------


def cmd_demo(args: argparse.Namespace) -> int:
    """Main job on an embedded default: toy data → train → evaluate → table + figure."""
    from dkmp._io import atomic_directory
    from dkmp.data import write_dataset
    from dkmp.evaluation import (
        TableRow,
        evaluate_trajectories,
        markdown_table,
        plot_top_view,
        plot_training_curve,
        write_tables,
    )
    from dkmp.policy import DKMPPolicy
    from dkmp.synthetic import toy_dataset

    out = args.out
    _prepare(args, {}, [Output("--out", out, directory=True)])
    _set_threads(args.threads)
    t0 = time.perf_counter()
    rows = []
    # Everything goes into one temporary directory, renamed into place when all is written.
    with atomic_directory(out, force=args.force) as tmp:
        for scenario in ("phantom", "ex-vivo"):
            n = args.demos or (252 if scenario == "phantom" else 270)
            ds = toy_dataset(scenario, n, args.seed)
            write_dataset(tmp / f"{scenario}.h5", ds)
            policy = DKMPPolicy(_training_config(args))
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
        f"toy data (dkmp.synthetic), seed {args.seed}; results in {out} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    return EXIT_OK


# -- reproduce --------------------------------------------------------------------------------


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
    from dkmp.reproduce import (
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
    _prepare(args, {}, [Output("--out", out, directory=True)])
    _set_threads(args.threads)
    config = ReproduceConfig(
        n_demos=sizes,
        seeds=args.seeds,
        deepmp_seeds=args.deepmp_seeds,
        workers=args.workers,
        seed=args.seed,
        progress=not args.quiet,
        methods=tuple(args.methods) if args.methods else ReproduceConfig().methods,
        dkmp=_training_config(args),
    )
    if args.data_source == "toy":
        from functools import partial

        from dkmp.synthetic import toy_dataset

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


# -- commands registered by other modules -----------------------------------------------------

#: Inputs and outputs of the commands other modules register, for the checks every command
#: makes before it starts: command → ({dest: option} of inputs, {dest: option} of outputs).
OTHER_COMMAND_PATHS: dict[str, tuple[dict[str, str], dict[str, str]]] = {
    "simulate": ({}, {"out": "--out"}),
    # Without --out, split replaces DATA.h5 itself (with --force): its own, atomic, business.
    "split": ({"data": "DATA.h5"}, {"out": "--out"}),
    "import-bag": ({"bag": "BAG", "topics": "--topics", "labels": "--labels"}, {"out": "--out"}),
    # trial checks its --model directories itself (SCENARIO=DIR); teleop appends to its --out.
    "trial": ({}, {"out": "--out"}),
    "gui": ({"model": "--model", "scene": "--scene"}, {"log": "--log"}),
}
#: The outputs among those that are directories, written and replaced as a whole.
OTHER_COMMAND_DIRECTORIES = {("trial", "out")}
#: Seeds of those commands' options, checked against the limit of ``--seed``.
OTHER_COMMAND_SEEDS = {"seed": "--seed", "split_seed": "--split-seed"}


def _check_other_command(args: argparse.Namespace) -> None:
    """The generic checks for a command registered by another module: its seeds within the
    limits, its outputs neither inputs nor existing without ``--force``."""
    for dest, option in OTHER_COMMAND_SEEDS.items():
        value = getattr(args, dest, None)
        if isinstance(value, int) and not 0 <= value <= SEED_MAX:
            raise UsageError(
                f"argument {option}: expected a number from 0 to {SEED_MAX}, got {value}"
            )
    inputs, outputs = OTHER_COMMAND_PATHS.get(args.command, ({}, {}))
    given = [
        Output(opt, Path(getattr(args, d)), (args.command, d) in OTHER_COMMAND_DIRECTORIES)
        for d, opt in outputs.items()
        if getattr(args, d)
    ]
    if given:
        paths = {opt: getattr(args, d, None) for d, opt in inputs.items()}
        _prepare(args, {k: Path(v) for k, v in paths.items() if v is not None}, given)


# -- parser -----------------------------------------------------------------------------------


def _add_common(p: argparse.ArgumentParser, seed: bool = True) -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help="replace existing outputs (only what dkmp wrote; never an input)",
    )
    if seed:
        p.add_argument(
            "--seed", type=seed_type, default=0, help=f"random seed, 0..{SEED_MAX} (default 0)"
        )


def _add_training(p: argparse.ArgumentParser) -> None:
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


def _add_debug(p: argparse.ArgumentParser, top: bool = False) -> None:
    # On the sub-commands, SUPPRESS keeps `dkmp --debug train` from being reset by train's
    # default.
    p.add_argument(
        "--debug",
        action="store_true",
        default=False if top else argparse.SUPPRESS,
        help="show the traceback of an error",
    )


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (and exit status 2, as argparse's)."""

    commands: dict[str, argparse.ArgumentParser]  # the sub-commands' parsers, by name

    def error(self, message: str) -> None:  # type: ignore[override]
        message = " ".join(message.split())[:MESSAGE_MAX_CHARS]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: The modules that register the other commands, in the order of ``dkmp --help``, with the
#: commands each adds.  Each imports what its commands need only when they run (rosbags, MuJoCo,
#: viser, ...).
COMMAND_MODULES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("dkmp.sim.command", ("simulate",)),  # the optional extra dkmp[sim]
    ("dkmp.importers.command", ("import-bag",)),
    ("dkmp.data_command", ("split",)),
    ("dkmp.study_command", ("study",)),
    ("dkmp.execution.command", ("execute",)),
    ("dkmp.execution.trial_command", ("trial", "teleop")),
    ("dkmp.gui.command", ("gui",)),
)
_OPTIONAL_COMMAND_MODULES = ("dkmp.sim.command",)


def _register_other_commands(sub: argparse._SubParsersAction, command: str | None) -> bool:
    """Add the commands of :data:`COMMAND_MODULES` to ``sub``: all, or with ``command`` only
    the module of ``command`` (none for dkmp's own).  False if ``command`` names none of them (a
    typo, or the command of an extra that is not installed)."""
    if command in _OWN_COMMANDS:
        return True
    found = command is None
    for module, commands in COMMAND_MODULES:
        if command is not None and command not in commands:
            continue
        try:
            register = importlib.import_module(module).register
        except ImportError:
            if module not in _OPTIONAL_COMMAND_MODULES:
                raise
            continue
        register(sub)
        found = True
    return found


def chosen_command(argv: Sequence[str]) -> str | None:
    """The command ``dkmp ARGV`` runs, when parsing it needs that command's parser only: the
    first argument, after nothing but ``--debug`` (or an abbreviation argparse accepts).  None
    when it may need all (``--help``, an error that lists the commands, anything unusual)."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg
        if not (len(arg) > 2 and "--debug".startswith(arg)):
            return None
    return None


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train DKMP on a dataset's train/val split",
        description="Train DKMP (ProMP by EM + endpoint network) on FILE.h5.",
    )
    p.add_argument("--data", type=path_type, required=True, help="dataset file (HDF5, dkmp format)")
    p.add_argument("--out", type=path_type, required=True, help="model directory to write")
    _add_common(p)
    _add_training(p)
    p.set_defaults(func=cmd_train)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a model on a dataset split",
        description="Table-I metrics, direction success and a Fig.-4 plot.",
    )
    p.add_argument("--model", type=path_type, required=True, help="model directory")
    p.add_argument("--data", type=path_type, required=True, help="dataset file")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument(
        "--out-json", type=path_type, help="metrics file (default MODEL/metrics-SPLIT.json)"
    )
    p.add_argument(
        "--figure", type=path_type, help="top-view PNG (default beside the metrics file)"
    )
    _add_common(p, seed=False)
    p.set_defaults(func=cmd_evaluate)


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "predict",
        help="predict a retraction from landmarks (clicked, or proposed from the scene)",
        description="Print the predicted trajectory for landmarks in a JSON file "
        '{"start": [x,y,z], "left": ..., "right": ..., "next": ..., "grasp": ...} '
        f"(metres) or a 5x3 list in that order; at most {LANDMARKS_MAX_BYTES >> 20} MiB. "
        "With --propose the landmarks are proposed from the scene's point cloud and "
        "segmentation (dkmp.proposal) and printed with their confidences on stderr; a "
        "landmark below the confidence threshold is left to the surgeon: the command refuses "
        "(exit 3) unless --accept-low-confidence.",
    )
    p.add_argument("--model", type=path_type, required=True, help="model directory")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--landmarks", type=path_type, help="JSON file with the five landmarks")
    source.add_argument(
        "--propose",
        action="store_true",
        help="propose the landmarks from the scene (--scene FILE.h5 --demo I, or --cloud "
        "FILE.npz) and predict with them",
    )
    p.add_argument(
        "--scene",
        type=path_type,
        help="with --propose: a dataset (.h5) whose demonstration --demo holds the point cloud "
        "and the segmentation (mapped through the camera in the dataset's metadata)",
    )
    p.add_argument(
        "--demo",
        type=bounded_int(0, DEMOS_MAX * 10),
        help="with --scene: index of the demonstration (0-based)",
    )
    p.add_argument(
        "--cloud",
        type=path_type,
        help="with --propose: an .npz with 'cloud' (P, 6: x, y, z in m, r, g, b in 0..1), "
        "optionally 'labels' (P,) of object ids and 'camera_position' (3,)",
    )
    p.add_argument(
        "--confidence-threshold",
        type=unit_interval,
        default=None,
        help="with --propose: landmarks below this confidence are left to the surgeon "
        "(0..1, default 0.5)",
    )
    p.add_argument(
        "--accept-low-confidence",
        action="store_true",
        help="with --propose: predict even with landmarks below the confidence threshold",
    )
    p.add_argument(
        "--n-steps",
        type=bounded_int(2, N_STEPS_MAX),
        default=None,
        help=f"trajectory points, 2..{N_STEPS_MAX} (default: the model's)",
    )
    p.add_argument("--out", type=path_type, help="write the JSON here instead of printing it")
    p.add_argument(
        "--allow-ood",
        action="store_true",
        help="output the prediction even for a scene outside the model's training envelope "
        "(its warning and score stay in the JSON); without it such a scene exits with 3",
    )
    _add_common(p, seed=False)
    p.epilog = EPILOG.replace(
        "3 predict refused a scene outside the model's training envelope (--allow-ood); ",
        "3 predict refused a scene outside the model's training envelope (--allow-ood), or "
        "with --propose a landmark below the confidence threshold (--accept-low-confidence) "
        "or without a proposed position; ",
    )
    p.set_defaults(func=cmd_predict)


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
    _add_common(p)
    _add_training(p)
    p.set_defaults(func=cmd_demo)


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
        help="sim: the MuJoCo simulator (default); toy: dkmp.synthetic, seconds",
    )
    cores = usable_cores()
    p.add_argument(
        "--workers",
        type=bounded_int(1, cores),
        default=min(2, cores),
        help=f"simulation and training processes, 1..{cores} (default {min(2, cores)}; the "
        "results do not depend on it)",
    )
    _add_common(p)
    _add_training(p)
    p.set_defaults(func=cmd_reproduce)


#: dkmp's own commands, in the order of ``dkmp --help``, with the function adding each one's
#: parser.
_OWN_PARSERS: dict[str, Callable[[argparse._SubParsersAction], None]] = {
    "train": _add_train,
    "evaluate": _add_evaluate,
    "predict": _add_predict,
    "demo": _add_demo,
    "reproduce": _add_reproduce,
}
_OWN_COMMANDS = tuple(_OWN_PARSERS)


def build_parser(command: str | None = None) -> _Parser:
    """The ``dkmp`` parser with every command, or enough to parse a command line of
    ``command`` (see :func:`chosen_command`): then only that command's parser is built and only
    the module that registers it imported (``dkmp predict`` starts faster).
    """
    parser = _Parser(
        prog="dkmp",
        description="Domain knowledge-informed movement primitives for gallbladder retraction.",
        epilog=EPILOG,
    )
    _add_debug(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, add in _OWN_PARSERS.items():
        if command is None or name == command:
            add(sub)
    if not _register_other_commands(sub, command):
        return build_parser()  # the command is not there: argparse's error lists all
    for p in sub.choices.values():
        _add_debug(p)
        p.epilog = p.epilog or EPILOG
    parser.commands = sub.choices
    return parser


# -- running ----------------------------------------------------------------------------------


def _one_line(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= MESSAGE_MAX_CHARS else text[: MESSAGE_MAX_CHARS - 3] + "..."


def _os_error_message(exc: OSError) -> str:
    """An OSError as '<file>: <reason>' (Python's own text names the file last, if at all)."""
    if exc.filename is None:
        return str(exc)
    text = f"{exc.filename}: {exc.strerror or exc}"
    return text + (f" (and {exc.filename2})" if exc.filename2 else "")


def _error_message(exc: Exception) -> str:
    if isinstance(exc, DkmpError):
        return exc.cli_message()
    if isinstance(exc, OSError):
        return _os_error_message(exc)
    if isinstance(exc, MemoryError):
        return "out of memory: the inputs ask for more than this machine has"
    return (
        f"unexpected {type(exc).__name__}: {exc} (a bug in dkmp; rerun with --debug to see the "
        "traceback, and please report it)"
    )


def _show_warning(command: str, message, category, filename, lineno, file=None, line=None):
    """Warnings as one line each, like errors (not Python's two-line form with source)."""
    print(f"dkmp {command}: warning: {_one_line(str(message))}", file=sys.stderr)


def _silence_stdout() -> None:
    """After the reader of our stdout went away (``| head``): send what is left nowhere, so
    that the interpreter's last flush does not fail again."""
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` stands for an interrupt: a KeyboardInterrupt among its causes (a library
    that turned one into its own error), or one that came and could not be raised yet."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return dkmp_entry.interrupt_pending()


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dkmp ARGV``; return the exit status (argparse's own errors and ``--help`` raise
    SystemExit with status 2 and 0).

    The ``dkmp`` command is :func:`dkmp_entry.main`, which runs this one under its own SIGINT
    handler (an interrupt anywhere, the imports included, reaches the ``except
    KeyboardInterrupt`` here or there); called from Python, this one leaves SIGINT alone.
    """
    parser = build_parser(chosen_command(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    command = args.command
    with warnings.catch_warnings():
        warnings.showwarning = functools.partial(_show_warning, command)
        try:
            if command not in _OWN_COMMANDS:
                _check_other_command(args)
            status = int(args.func(args) or 0)
            sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
            return status
        except UsageError as exc:
            parser.commands[command].error(str(exc))
        except BrokenPipeError:
            _silence_stdout()
            return EXIT_FAILURE
        except KeyboardInterrupt:
            return dkmp_entry.interrupted(command)
        except Exception as exc:
            if _caused_by_interrupt(exc):
                return dkmp_entry.interrupted(command)
            if getattr(args, "debug", False):
                traceback.print_exception(exc)
            print(f"dkmp {command}: error: {_one_line(_error_message(exc))}", file=sys.stderr)
            return EXIT_FAILURE
    return EXIT_FAILURE  # not reached: sub.error exits


if __name__ == "__main__":  # python -m dkmp.cli: as the dkmp command
    sys.exit(dkmp_entry.main())
