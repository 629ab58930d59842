"""``dkmp gui``: serve the surgeon's screen (:mod:`dkmp.gui.app`) on this machine.

By default it opens on a live simulated surgery (the scenario's default model,
:mod:`dkmp.assist.default_model`); ``--scene FILE.h5 --demo I`` opens on a recorded scene instead
(picking and prediction only: there is no robot to execute on).  ``--propose`` pre-fills the
landmarks of every scene from a landmark proposal (:mod:`dkmp.perception.proposal`; the confident
ones,
marked with their confidence), so the surgeon confirms or corrects.  It serves on loopback and
prints the address; another host needs ``--allow-remote`` (and gets a warning: whoever reaches
the page can drive the robot).  Ctrl-C stops it; the surgery log stays where it was saved.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import signal
import sys
import threading
import time
from pathlib import Path

from dkmp.errors import InputError

#: Where logs go without ``--log``.
DEFAULT_LOG_DIR = Path("runs/gui")


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``gui`` subcommand to ``subparsers`` and return its parser."""
    from dkmp.cli.args import bounded_int, path_type, seed_type, unit_interval

    p = subparsers.add_parser(
        "gui",
        help="the surgeon's screen: pick landmarks in the browser, see the prediction, confirm",
        description="Serve the landmark-picking page (viser) on a live simulated surgery with "
        "the simulated Panda (default) or on a recorded scene (--scene). Needs the gui extra: "
        "pip install 'dkmp[gui]'.",
    )
    p.add_argument(
        "--model",
        type=path_type,
        default=None,
        help="model directory (default: the scenario's default model, made once and cached)",
    )
    p.add_argument(
        "--scenario",
        choices=("phantom", "ex-vivo"),
        default=None,  # None: not given (the live defaults are set in run_gui)
        help="live surgery: the simulated specimen and its force limit (default phantom)",
    )
    p.add_argument(
        "--seed", type=seed_type, default=None, help="live surgery: which one (default 0)"
    )
    p.add_argument(
        "--steps",
        type=bounded_int(1, 300),
        default=None,
        help="live surgery: retractions planned, 1..300 (default 6)",
    )
    p.add_argument(
        "--scene",
        type=path_type,
        default=None,
        help="a dataset file (HDF5, with point clouds): open on one of its recorded scenes; "
        "nothing is executed there (no robot)",
    )
    p.add_argument(
        "--demo",
        type=bounded_int(0, 10**7),
        default=None,
        help="with --scene: index of the demonstration (default 0)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument(
        "--port",
        type=bounded_int(0, 65535),
        default=8080,
        help="TCP port (default 8080; 0: any free port; a busy one moves to the next free)",
    )
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a non-loopback --host (whoever reaches the page can drive the robot)",
    )
    p.add_argument(
        "--log",
        type=path_type,
        default=None,
        help=f"surgery log to write (JSON; default {DEFAULT_LOG_DIR}/surgery-<time>.json)",
    )
    p.add_argument(
        "--no-realtime",
        action="store_true",
        help="run the simulated robot as fast as it computes (default: at wall-clock speed)",
    )
    p.add_argument(
        "--max-points",
        type=bounded_int(1000, 5_000_000),
        default=200_000,
        help="largest point cloud drawn, 1000..5000000 (larger ones are subsampled)",
    )
    p.add_argument(
        "--propose",
        action="store_true",
        help="pre-fill each scene's landmarks from the landmark proposal "
        "(dkmp.perception.proposal): the "
        "confident ones are set and marked, the others left to click; the surgeon confirms or "
        "corrects (corrections are counted in the log)",
    )
    p.add_argument(
        "--confidence-threshold",
        type=unit_interval,
        default=None,
        help="with --propose: landmarks proposed below this confidence are left to the surgeon "
        "(0..1, default 0.5)",
    )
    p.add_argument("--force", action="store_true", help="replace an existing --log")
    p.set_defaults(func=run_gui)
    return p


def _model_loader(args: argparse.Namespace, source, say):
    """What loads the model in the app's background thread (its errors go to the page)."""
    from dkmp.cli.args import load_model

    if args.model is not None:
        return lambda: load_model("--model", args.model), str(args.model)

    def default():
        from dkmp.assist.default_model import default_model

        if source.kind == "recorded":
            source.open()  # its scenario is known once the file is read
        return default_model(source.scenario, say=say)

    return default, "default model"


def _check_source_options(args: argparse.Namespace) -> None:
    """Options of the other source are refused, not silently ignored: a recorded scene is not
    simulated (its scenario is the file's), and a live surgery has no recorded demonstration."""
    from dkmp.cli.args import UsageError

    if args.scene is not None:
        live = [
            name
            for name, given in (
                ("--scenario", args.scenario is not None),
                ("--seed", args.seed is not None),
                ("--steps", args.steps is not None),
                ("--no-realtime", args.no_realtime),
            )
            if given
        ]
        if live:
            raise UsageError(
                f"argument {live[0]}: only for a live surgery, not with --scene (a recorded "
                "scene's scenario is the file's, and nothing is executed there)"
            )
    elif args.demo is not None:
        raise UsageError("argument --demo: only with --scene")


def run_gui(args: argparse.Namespace) -> int:
    """Run ``dkmp gui`` until Ctrl-C (or SIGTERM, SIGHUP): the robot holds, the log records
    the interruption, and the KeyboardInterrupt goes on to dkmp's main (exit status 130)."""
    from dkmp.cli.args import UsageError
    from dkmp.gui.app import SurgeonApp, check_host, is_loopback
    from dkmp.gui.sources import LiveSource, RecordedSource

    try:
        import viser  # noqa: F401
    except ImportError:
        raise InputError("dkmp gui needs the gui extra (viser): pip install 'dkmp[gui]'") from None
    try:
        host = check_host(args.host, args.allow_remote)
    except InputError as exc:
        raise UsageError(f"argument {exc}") from None
    proposer = None
    if args.confidence_threshold is not None and not args.propose:
        raise UsageError("argument --confidence-threshold: only with --propose")
    if args.propose:
        from dkmp.perception.proposal import DEFAULT_CONFIDENCE_THRESHOLD, GeometricProposer

        threshold = args.confidence_threshold
        proposer = GeometricProposer(
            threshold=DEFAULT_CONFIDENCE_THRESHOLD if threshold is None else threshold
        )
    _check_source_options(args)
    if args.scene is not None:
        from dkmp._io import require_input

        source = RecordedSource(
            require_input("--scene", args.scene), 0 if args.demo is None else args.demo
        )
    else:
        source = LiveSource(
            args.scenario or "phantom",
            0 if args.seed is None else args.seed,
            6 if args.steps is None else args.steps,
        )

    shown: list = []  # the app, once it exists: the model's progress goes to its page too

    def say(text: str) -> None:
        print(f"dkmp gui: {text}", file=sys.stderr, flush=True)
        if shown:
            shown[0].show_progress(text)

    log = args.log
    if log is None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
        log = DEFAULT_LOG_DIR / f"surgery-{stamp}.json"
    load, label = _model_loader(args, source, say)
    if threading.current_thread() is threading.main_thread():
        # A service manager's stop (SIGTERM) or a closed terminal (SIGHUP) ends it like
        # Ctrl-C: the robot holds, the log says so; the exit status is the signal's own.
        from dkmp._interrupt import raise_terminated

        signal.signal(signal.SIGTERM, raise_terminated)
        signal.signal(signal.SIGHUP, raise_terminated)
    app = SurgeonApp(
        source,
        load,
        label,
        host=host,
        port=args.port,
        log_path=log,
        realtime=not args.no_realtime,
        max_points=args.max_points,
        propose=args.propose,
        proposer=proposer,
    )
    shown.append(app)
    try:
        if not is_loopback(host):
            say(
                f"warning: serving on {host}, not loopback: whoever reaches {app.url} can pick "
                "landmarks and confirm retractions"
            )
        if args.port and app.port != args.port:
            say(f"port {args.port} is busy; serving on {app.port}")
        print(f"the surgeon's screen: {app.url} ({source.title}; Ctrl-C stops)", flush=True)
        print(f"surgery log: {log}", flush=True)
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        say("interrupted: the robot holds; stopping")
        if not app.interrupt():
            say("the retraction did not end within 30 s of the stop")
        raise  # dkmp's main: one line, exit status 130
    finally:
        app.close()
        print(app.log.summary(), flush=True)
