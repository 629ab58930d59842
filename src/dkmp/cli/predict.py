"""``dkmp predict``: the trajectory for one scene's landmarks (given, or proposed from a
scene's cloud), with its spread and the in-distribution verdict, as JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dkmp._io import Output, require_input
from dkmp.cli.args import (
    DEMOS_MAX,
    EPILOG,
    EXIT_OK,
    EXIT_OOD,
    LANDMARKS_MAX_BYTES,
    N_STEPS_MAX,
    UsageError,
    about,
    add_common,
    bounded_int,
    load_model,
    path_type,
    prepare,
    read_data,
    read_landmarks,
    say,
    unit_interval,
)
from dkmp.errors import (
    DemonstrationIndexError,
    InputError,
)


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
    """Propose the landmarks of ``predict``'s scene: the
    :class:`~dkmp.perception.proposal.Proposal`.

    From ``--scene FILE.h5 --demo I`` (the demonstration's cloud, its segmentation mapped
    through the dataset's camera) or ``--cloud FILE.npz``
    (:func:`dkmp.perception.proposal.load_cloud_npz`).
    Errors name the option and the file.
    """
    from dkmp.perception.proposal import (
        DEFAULT_CONFIDENCE_THRESHOLD,
        GeometricProposer,
        load_cloud_npz,
    )

    threshold = args.confidence_threshold
    proposer = GeometricProposer(
        threshold=DEFAULT_CONFIDENCE_THRESHOLD if threshold is None else threshold
    )
    if args.cloud is not None:
        with about("--cloud", scene):
            cloud, labels, camera = load_cloud_npz(scene)
            return proposer.propose(cloud, labels, camera)
    from dkmp.experiments.proposal_eval import camera_from_metadata, scene_labels

    # The one scene's cloud and image only (a file's clouds can be large).
    try:
        dataset = read_data("--scene", scene, heavy=True, demos=[args.demo])
    except DemonstrationIndexError as exc:
        n = exc.n_demos
        raise InputError(
            f"--demo {args.demo}: {scene} holds {n} demonstrations (indices 0..{n - 1})"
        ) from None
    demo = dataset.demos[args.demo]
    where = f"--scene {scene}"
    if demo.point_cloud.shape[0] == 0:
        raise InputError(f"{where}: demonstration {args.demo} has no point cloud to propose from")
    with about("--scene", scene):
        camera = camera_from_metadata(dataset.metadata)
    labels = scene_labels(demo)
    if labels is not None and camera is None:
        raise InputError(
            f"{where}: the metadata has no 'camera' (as dkmp simulate writes it) to map "
            f"demonstration {args.demo}'s segmentation onto its point cloud"
        )
    with about("--scene", scene):
        return proposer.propose(demo.point_cloud, labels, camera)


def cmd_predict(args: argparse.Namespace) -> int:
    from dkmp._io import write_json

    _check_predict_options(args)
    model = require_input("--model", args.model, "directory")
    outputs = [Output("--out", args.out)] if args.out else []
    proposal = None
    if args.propose:
        from dkmp.perception.proposal import decide

        option = "--scene" if args.scene is not None else "--cloud"
        scene = require_input(option, args.scene if args.scene is not None else args.cloud)
        prepare(args, {"--model": model, option: scene}, outputs)
        proposal = _proposed_landmarks(args, scene)
        print(proposal.table(), file=sys.stderr)
        decision = decide(proposal, accept_low_confidence=args.accept_low_confidence)
        reason = decision.refusal
        if decision.cause == "low confidence":
            reason = f"{reason} (--accept-low-confidence predicts anyway)"
        if reason is None and decision.left:
            say(
                args,
                f"warning: predicting with {', '.join(decision.left)} below the confidence "
                f"threshold {proposal.threshold:.2f} (--accept-low-confidence)",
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
        landmarks = decision.landmarks
        landmarks_option, landmarks_file = option, scene
    else:
        landmarks_file = require_input("--landmarks", args.landmarks, "readable")
        prepare(args, {"--model": model, "--landmarks": landmarks_file}, outputs)
        landmarks = read_landmarks(landmarks_file)
        landmarks_option = "--landmarks"
    policy = load_model("--model", model)
    with about(landmarks_option, landmarks_file):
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


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "predict",
        help="predict a retraction from landmarks (clicked, or proposed from the scene)",
        description="Print the predicted trajectory for landmarks in a JSON file "
        '{"start": [x,y,z], "left": ..., "right": ..., "next": ..., "grasp": ...} '
        f"(metres) or a 5x3 list in that order; at most {LANDMARKS_MAX_BYTES >> 20} MiB. "
        "With --propose the landmarks are proposed from the scene's point cloud and "
        "segmentation (dkmp.perception.proposal) and printed with their confidences on stderr; a "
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
    add_common(p, seed=False)
    p.epilog = EPILOG.replace(
        "3 predict refused a scene outside the model's training envelope (--allow-ood); ",
        "3 predict refused a scene outside the model's training envelope (--allow-ood), or "
        "with --propose a landmark below the confidence threshold (--accept-low-confidence) "
        "or without a proposed position; ",
    )
    p.set_defaults(func=cmd_predict)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``dkmp predict``."""
    _add_predict(sub)
