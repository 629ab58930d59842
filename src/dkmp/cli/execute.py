"""``dkmp execute``: one assisted retraction on the simulated scene by the simulated Panda.

The surgeon (simulated) clicks the five landmarks in the point cloud, DKMP predicts, the trigger
confirms, the force-limited executor runs the trajectory on the Panda.  Prints a one-line
outcome and writes ``DIR/outcome.json`` (the outcome record with the prediction, the scene and
the frames), ``DIR/outcome.png`` (force against the limit, path from above) and
``DIR/frame.png`` (the camera's image after the retraction, with the predicted and executed
paths drawn in).

Register with :func:`register` on an argparse subparsers object.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from dkmp.cli.args import EXIT_FAULT, EXIT_OOD

#: Exit status of a retraction that never moved: refused (e.g. out of distribution) or not
#: confirmed (a fault ends with :data:`dkmp.cli.args.EXIT_FAULT`, the robot in a safe hold).
EXIT_NOT_EXECUTED = EXIT_OOD


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``execute`` subcommand to ``subparsers`` and return its parser."""
    from dkmp.cli.args import bounded_int, path_type, seed_type

    p = subparsers.add_parser(
        "execute",
        help="one assisted retraction: clicked landmarks → DKMP → confirm → simulated Panda",
        description="One assisted retraction on the simulated scene: the simulated surgeon "
        "clicks the five landmarks in the point cloud, DKMP predicts, the trigger confirms, "
        "the simulated Franka Panda executes under the scenario's force limit.",
    )
    p.add_argument(
        "--model",
        type=path_type,
        default=None,
        help="model directory (default: DKMP trained on the simulated dataset, made once and "
        "cached; see dkmp.assist.default_model)",
    )
    p.add_argument("--scenario", choices=("phantom", "ex-vivo"), required=True)
    p.add_argument(
        "--seed", type=seed_type, default=0, help="draws the surgery scene and the clicks"
    )
    p.add_argument(
        "--trigger",
        choices=("key", "http", "pedal", "auto"),
        default="key",
        help="the surgeon's confirm: key (Enter, a second press stops), http (POST "
        "/confirm on loopback), pedal (a USB foot pedal by --pedal name; releasing stops), "
        "auto (simulation only; default: key)",
    )
    p.add_argument("--pedal", default=None, help="input device name or /dev/input/eventN")
    p.add_argument(
        "--port", type=bounded_int(0, 65535), default=0, help="http trigger port (0: any free)"
    )
    p.add_argument(
        "--confirm-timeout",
        type=bounded_int(1, 3600),
        default=None,
        help="seconds to wait for the confirm (default: as long as it takes)",
    )
    p.add_argument(
        "--calibration",
        type=path_type,
        default=None,
        help="hand-eye calibration file (dkmp-transform JSON, base ← scene) to use instead of "
        "the simulated scene's exact transform",
    )
    p.add_argument(
        "--setup",
        type=path_type,
        default=None,
        help="a lab file (dkmp.hardware.lab, docs/real-lab.md): its force limit (1 N unless it "
        "sets one), workspace, travel and calibration over the simulated scene's; a real arm "
        "in it is refused (dkmp execute drives the simulated Panda)",
    )
    p.add_argument(
        "--allow-ood",
        action="store_true",
        help="execute even when the scene lies outside the model's training envelope",
    )
    p.add_argument("--out", type=path_type, default=Path("runs/execute"), help="output directory")
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run_execute)
    return p


def _say(args: argparse.Namespace, text: str) -> None:
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)


def run_execute(args: argparse.Namespace) -> int:
    """Run ``dkmp execute``; returns the exit status (0 for a normal stop)."""
    import importlib.util

    from dkmp.errors import InputError

    if importlib.util.find_spec("mujoco") is None:
        raise InputError("dkmp execute needs the simulator: pip install 'dkmp[sim]'")
    from dkmp._io import Output, atomic_directory, check_outputs, require_input, write_json
    from dkmp.assist.assisted import AssistedSurgery
    from dkmp.frames import RigidTransform
    from dkmp.robot.control.trigger import make_trigger

    inputs = {}
    if args.model is not None:
        inputs["--model"] = require_input("--model", args.model, "directory")
    if args.calibration is not None:
        inputs["--calibration"] = require_input("--calibration", args.calibration, "readable")
    if args.setup is not None:
        inputs["--setup"] = require_input("--setup", args.setup, "readable")
    check_outputs([Output("--out", args.out, directory=True)], inputs, args.force)
    calibration = RigidTransform.load(args.calibration) if args.calibration else None
    overrides = None
    if args.setup is not None:
        from dkmp.hardware.lab import load_lab

        lab = load_lab(args.setup)
        if lab.real:
            raise InputError(
                f"--setup {args.setup}: robot.kind = '{lab.robot.kind}': dkmp execute drives the "
                "simulated Panda; no command drives a real arm yet (docs/real-lab.md)"
            )
        if lab.scenario != args.scenario:
            raise InputError(
                f"--setup {args.setup}: its scenario is '{lab.scenario}', --scenario is "
                f"'{args.scenario}'"
            )
        if lab.calibration is not None:
            if calibration is not None:
                raise InputError(
                    f"--calibration and --setup {args.setup} both give a calibration; give one"
                )
            calibration = lab.calibration
        overrides = lab.safety_overrides
    if args.model is not None:
        from dkmp.cli.args import load_model

        policy = load_model("--model", args.model)
    else:
        from dkmp.assist.default_model import default_model

        policy = default_model(args.scenario, say=lambda text: _say(args, text))
    trigger = make_trigger(args.trigger, port=args.port, pedal=args.pedal)
    _stop_on_signals()
    try:
        with AssistedSurgery(
            args.scenario, args.seed, steps=1, calibration=calibration, safety_overrides=overrides
        ) as surgery:
            observation = surgery.observe()
            t0 = time.perf_counter()
            landmarks, clicked_ok = surgery.click(observation)
            assistance = surgery.predict(policy, landmarks)
            verdict = assistance.prediction.verdict
            _say(
                args,
                f"{args.scenario}, seed {args.seed}: next dissection point "
                f"{observation.next_class}; predicted in {assistance.predict_seconds * 1e3:.2f} "
                f"ms; {verdict.message()}",
            )
            if args.trigger == "http":
                _say(
                    args,
                    f"confirm: POST {trigger.url}/confirm?token={trigger.token} (a second POST "
                    "stops; so does POST /stop with the token)",
                )
            elif args.trigger != "auto":
                _say(args, f"confirm: {trigger.how_to_confirm}")
            outcome = surgery.execute(
                assistance, trigger, allow_ood=args.allow_ood, confirm_timeout=args.confirm_timeout
            )
            frame = surgery.scene.render()
            record = {
                **outcome.to_dict(),
                "scenario": args.scenario,
                "seed": args.seed,
                "model": str(args.model) if args.model else "default (dkmp.assist.default_model)",
                "trigger": args.trigger,
                "setup": None if args.setup is None else str(args.setup),
                "next_class": observation.next_class,
                "landmarks_clicked_ok": bool(clicked_ok),
                "landmarks_exact": observation.exact.tolist(),
                "prediction": assistance.to_dict(),
                "base_from_scene": surgery.base_from_scene.to_dict(),
                "positions_scene": surgery.to_scene(outcome.positions).tolist()
                if len(outcome.positions)
                else [],
                "penetration_m": float(surgery.scene.penetration()),
                "scene_state": surgery.state(),
                "wall_seconds_total": time.perf_counter() - t0,
            }
            image = _overlay(
                frame.rgb_full,
                surgery.camera,
                assistance.trajectory_scene,
                record["positions_scene"],
            )
    finally:
        trigger.close()
    with atomic_directory(args.out, force=args.force) as tmp:
        write_json(tmp / "outcome.json", record)
        outcome.plot(
            tmp / "outcome.png",
            title=f"dkmp execute: {args.scenario}, seed {args.seed}, next point "
            f"{observation.next_class}",
        )
        _save_png(tmp / "frame.png", image)
    print(outcome.summary())
    _say(args, f"outcome.json, outcome.png, frame.png → {args.out}")
    if outcome.stop_reason == "fault":
        return EXIT_FAULT
    if not outcome.moved:
        return EXIT_NOT_EXECUTED
    return 0


def _stop_on_signals() -> None:
    """SIGTERM (a service manager's stop) and SIGHUP (the terminal closed) stop the command
    like Ctrl-C: the arm holds, then the command ends with the signal's own status."""
    import signal
    import threading

    from dkmp import _interrupt

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, _interrupt.raise_terminated)


def _overlay(rgb: np.ndarray, camera, predicted: np.ndarray, executed) -> np.ndarray:
    """The camera image with the predicted (dashed white) and executed (green) paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = rgb.shape[:2]
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(rgb)
    for points, style in (
        (predicted, dict(color="white", ls="--", lw=1.5, label="predicted")),
        (executed, dict(color="#2ca02c", lw=2, label="executed")),
    ):
        pts = np.asarray(points, float).reshape(-1, 3)
        if len(pts):
            uv, _ = camera.project(pts)
            ax.plot(uv[:, 0], uv[:, 1], **style)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.axis("off")
    ax.legend(loc="lower right", fontsize=7, framealpha=0.6)
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def _save_png(path: Path, image: np.ndarray) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, image)
