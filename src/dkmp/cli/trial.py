"""``dkmp trial`` (simulated surgeries with the robotic assistance) and ``dkmp teleop``
(teleoperated recording of demonstrations on the simulated Panda).

Register with :func:`register` on an argparse subparsers object.  MuJoCo, torch and matplotlib
are imported only when a command runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from dkmp.errors import InputError

#: ``--scenario`` choices of ``dkmp trial``: one scenario or both (the default).
TRIAL_SCENARIOS = ("phantom", "ex-vivo", "both")
#: ``SurgeonConfig().max_retractions``, repeated so that building the parser (every ``dkmp``
#: command does) does not import the trial's simulation code (a test keeps the two equal).
DEFAULT_MAX_RETRACTIONS = 20


class _KeepTables(argparse.HelpFormatter):
    """Reflows the description paragraph by paragraph, and keeps a paragraph whose lines start
    with two spaces (a table) as it is written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        paragraphs = []
        for paragraph in text.split("\n\n"):
            if paragraph.startswith("  "):
                paragraphs.append("\n".join(indent + line for line in paragraph.splitlines()))
            else:
                paragraphs.append(super()._fill_text(paragraph, width, indent))
        return "\n\n".join(paragraphs)


def _table(rows: list[tuple[str, str]], width: int = 78) -> str:
    """Two columns, the second wrapped, each line indented by two spaces."""
    import textwrap

    left = max(len(a) for a, _ in rows) + 2
    lines = []
    for a, b in rows:
        wrapped = textwrap.wrap(b, max(20, width - left - 2), break_on_hyphens=False) or [""]
        lines.append(f"  {a:<{left}}{wrapped[0]}")
        lines += [f"  {'':<{left}}{more}" for more in wrapped[1:]]
    return "\n".join(lines)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``trial`` and ``teleop`` subcommands to ``subparsers``."""
    from dkmp.cli.args import bounded_int, seed_type, unit_interval, usable_cores

    cores = usable_cores()
    p = subparsers.add_parser(
        "trial",
        help="simulated surgeries with the robotic assistance (the paper's Sec. IV.B)",
        description="Run simulated surgeries: in each, the simulated surgeon dissects a "
        "gallbladder from fully attached to separated while DKMP predicts and the simulated "
        "Panda executes every retraction under the scenario's force limit; each retraction is "
        "rated by a stated rule (direction, tension at the next dissection point, force limit, "
        "no penetration of the liver). Writes DIR/report.md, DIR/trial.json, the figures and "
        "every outcome record. Without --model the default model of the scenario is used "
        "(dkmp.assist.default_model: trained once on the simulated paper-size dataset and cached).",
    )
    p.add_argument(
        "--model",
        action="append",
        default=None,
        metavar="[SCENARIO=]DIR",
        help="model directory; SCENARIO=DIR gives one scenario's model (repeat for both); a "
        "bare DIR is used for every scenario run (default: the default models)",
    )
    p.add_argument(
        "--scenario",
        choices=TRIAL_SCENARIOS,
        default="both",
        help="phantom, ex-vivo, or both (default: both, one after the other in the report)",
    )
    p.add_argument(
        "--surgeries",
        type=bounded_int(1, 100),
        default=5,
        help="surgeries per scenario, 1..100 (default 5, as in the paper)",
    )
    p.add_argument(
        "--max-retractions",
        type=bounded_int(1, 200),
        default=DEFAULT_MAX_RETRACTIONS,
        help="retractions at most per surgery, 1..200 (default "
        f"{DEFAULT_MAX_RETRACTIONS}; a gallbladder not separated by then is reported)",
    )
    p.add_argument(
        "--allow-ood",
        action="store_true",
        help="execute predictions for scenes outside the model's training envelope (else they "
        "are refused after the surgeon's re-clicks, and count as failed retractions)",
    )
    p.add_argument(
        "--landmarks",
        choices=("clicked", "proposed"),
        default="clicked",
        help="clicked (default): the simulated surgeon clicks all five landmarks; proposed: "
        "the landmark proposal (dkmp.perception.proposal) gives the confident ones and the surgeon "
        "clicks "
        "only the others (the report counts the clicks per retraction)",
    )
    p.add_argument(
        "--confidence-threshold",
        type=unit_interval,
        default=None,
        help="with --landmarks proposed: landmarks proposed below this confidence are clicked "
        "(0..1, default 0.5)",
    )
    p.add_argument("--seed", type=seed_type, default=0, help="seed (default 0)")
    p.add_argument(
        "--out", type=Path, default=Path("runs/trial"), help="output directory (runs/trial)"
    )
    p.add_argument(
        "--workers",
        type=bounded_int(1, cores),
        default=min(2, cores),
        help=f"surgeries simulated side by side, 1..{cores} (default {min(2, cores)}); the "
        "results do not depend on it",
    )
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument(
        "--force", action="store_true", help="replace an existing --out (only what dkmp wrote)"
    )
    p.set_defaults(func=run_trial_command)

    from dkmp.assist.gamepad import mapping_rows  # the standard library and numpy only

    p = subparsers.add_parser(
        "teleop",
        help="record demonstrations by driving the simulated Panda (keyboard, gamepad or script)",
        description="Drive the simulated Panda that holds the gallbladder in a simulated "
        "surgery and record each retraction as a demonstration (with the image and point cloud "
        "at its start and the clicked landmarks) appended to FILE.h5, one atomic commit per "
        "demonstration (an interrupted session loses at most the current one). The file is "
        "created if missing; train on it after 'dkmp split'. Input: the keyboard (keys: see "
        "--keys), a gamepad (--gamepad) or a script (--script).\n\n"
        "The gamepad (Xbox / PlayStation labels, the kernel's code):\n\n" + _table(mapping_rows()),
        formatter_class=_KeepTables,
    )
    p.add_argument("--scenario", choices=("phantom", "ex-vivo"), help="required")
    p.add_argument(
        "--out", type=Path, metavar="FILE.h5", help="dataset file to append to (required)"
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument(
        "--script",
        type=Path,
        default=None,
        help="read the actions from a file, one per line ('start', 'up', 'wait 1.5', 'end', "
        "...; see --keys) instead of the keyboard",
    )
    source.add_argument(
        "--gamepad",
        nargs="?",
        const="",
        default=None,
        metavar="NAME_OR_PATH",
        help="drive with a gamepad (a Linux input device) instead of the keyboard: the first "
        "gamepad of /proc/bus/input/devices, the device whose name contains NAME, or the "
        "event node /dev/input/eventN; the sticks and triggers set the velocity, "
        "proportional to their deflection, the buttons act (mapping above and in --keys)",
    )
    p.add_argument(
        "--view",
        choices=("auto", "window", "png", "text"),
        default="auto",
        help="window: a MuJoCo viewer (needs a display); png: the camera's view as "
        "--view-dir/view.png every half second of simulation, with a status line; text: the "
        "status line only; auto (default): window if a display exists, else png",
    )
    p.add_argument(
        "--view-dir",
        type=Path,
        default=None,
        help="directory of the png view (default: beside --out, FILE-view/)",
    )
    p.add_argument(
        "--speed-step",
        type=float,
        default=5.0,
        help="velocity change per motion key, mm/s (default 5; at most 50)",
    )
    p.add_argument(
        "--drop-split",
        action="store_true",
        help="append to a file that stores a train/val/test split, removing the split",
    )
    p.add_argument("--seed", type=seed_type, default=0, help="seed (default 0)")
    p.add_argument("--keys", action="store_true", help="list the keys and actions, then exit")
    p.set_defaults(func=run_teleop_command)


def _choose_gl_backend() -> None:
    """Set MuJoCo's headless OpenGL default (EGL, else OSMesa; a value the user set stays)
    before the trial's worker processes or the viewer start: importing :mod:`dkmp.sim` sets it,
    and parsing a ``dkmp trial`` or ``dkmp teleop`` command line does not import it."""
    from dkmp.sim._mujoco import set_gl_default

    set_gl_default()


def _say(text: str) -> None:
    print(f"dkmp trial: {text}", file=sys.stderr, flush=True)


def parse_models(values: list[str] | None, scenarios: tuple[str, ...]) -> dict[str, Path | None]:
    """``--model`` values → scenario → directory (``None``: the default model).

    Raises
    ------
    InputError
        A scenario named twice or not run, two bare directories, or a bare directory beside
        scenario ones.
    """
    from dkmp.scenario import SCENARIOS

    chosen: dict[str, Path | None] = {s: None for s in scenarios}
    bare: list[Path] = []
    named: set[str] = set()
    for value in values or []:
        head, sep, tail = value.partition("=")
        if sep and head in SCENARIOS:
            if head in named:
                raise InputError(f"--model: {head} is given twice")
            if head not in scenarios:
                raise InputError(
                    f"--model {value}: the trial does not run {head} (--scenario "
                    f"{'/'.join(scenarios)})"
                )
            named.add(head)
            chosen[head] = Path(tail)
        else:
            bare.append(Path(value))
    if len(bare) > 1:
        raise InputError(
            "--model: expected one bare model directory, or SCENARIO=DIR per scenario; got "
            f"{len(bare)} bare directories"
        )
    if bare and named:
        raise InputError("--model: give either one bare directory or SCENARIO=DIR, not both")
    if bare:
        chosen = {s: bare[0] for s in scenarios}
    return chosen


def run_trial_command(args: argparse.Namespace) -> int:
    """Run ``dkmp trial``; returns the exit status (0). Raises DkmpError on bad input."""
    from dataclasses import replace

    from dkmp._io import Output, atomic_directory, check_outputs, require_input
    from dkmp.assist.trial import SurgeonConfig, TrialConfig, run_trial
    from dkmp.assist.trial_report import write_report
    from dkmp.scenario import SCENARIOS

    scenarios = SCENARIOS if args.scenario == "both" else (args.scenario,)
    if args.confidence_threshold is not None and args.landmarks != "proposed":
        raise InputError("--confidence-threshold: only with --landmarks proposed")
    models = parse_models(args.model, scenarios)
    inputs = {}
    for scenario, path in models.items():
        if path is not None:
            require_input("--model", path, "directory")
            if not (path / "model.json").is_file():
                raise InputError(f"--model {path}: holds no model.json (not a DKMP model)")
            inputs[f"--model ({scenario})"] = path
    check_outputs([Output("--out", args.out, directory=True)], inputs, args.force)
    _choose_gl_backend()
    say = (lambda text: None) if args.quiet else _say
    resolved: dict[str, str] = {}
    for scenario, path in models.items():
        if path is None:
            from dkmp.assist.default_model import default_model, default_model_path

            default_model(scenario, say=say)  # made (and cached) on the first call
            path = default_model_path(scenario)
        resolved[scenario] = str(path)
    config = TrialConfig(
        surgeries=args.surgeries,
        seed=args.seed,
        surgeon=replace(SurgeonConfig(), max_retractions=args.max_retractions),
        allow_ood=args.allow_ood,
        landmarks=args.landmarks,
        **(
            {}
            if args.confidence_threshold is None
            else {"confidence_threshold": args.confidence_threshold}
        ),
    )
    counts = {s: 0 for s in scenarios}

    def progress(event: dict) -> None:
        counts[event["scenario"]] += 1
        verdict = "successful" if event["success"] else "failed"
        clicks = f", {event['clicks']} clicks" if args.landmarks == "proposed" else ""
        say(
            f"{event['scenario']} surgery {event['surgery'] + 1}/{args.surgeries}, retraction "
            f"{event['retraction'] + 1}: next point {event['next_class']} → "
            f"{event['stop_reason']}, {verdict} (dissected {100 * event['progress']:.0f} %"
            f"{clicks})"
        )

    def done(surgery: dict) -> None:
        ok = sum(r["rating"]["success"] for r in surgery["retractions"])
        end = "separated" if surgery["separated"] else f"{100 * surgery['final_progress']:.0f} %"
        say(
            f"{surgery['scenario']} surgery {surgery['surgery'] + 1} done: "
            f"{ok}/{len(surgery['retractions'])} successful, {end}, "
            f"{surgery['wall_seconds']:.0f} s"
            + (f" ({surgery['error']})" if surgery["error"] else "")
        )

    say(
        f"{args.surgeries} surgeries per scenario ({', '.join(scenarios)}), seed {args.seed}, "
        f"{args.workers} worker(s)"
    )
    t0 = time.perf_counter()
    results = run_trial(resolved, config, workers=args.workers, progress=progress, on_surgery=done)
    wall = time.perf_counter() - t0
    command = "dkmp trial " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["trial"] else "dkmp trial"
    with atomic_directory(args.out, force=args.force) as tmp:
        summaries = write_report(tmp, results, config, resolved, wall, command, args.workers)
    for scenario, s in summaries.items():
        rate = "–" if s["success_rate"] is None else f"{100 * s['success_rate']:.0f} %"
        paper = s["paper"]
        print(
            f"{scenario}: {s['successful']}/{s['retractions']} successful retractions ({rate}, "
            f"95 % CI {100 * s['wilson_95'][0]:.0f}–{100 * s['wilson_95'][1]:.0f} %) in "
            f"{s['surgeries']} surgeries; paper {paper['successful']}/{paper['retractions']}"
        )
        if args.landmarks == "proposed" and s["clicks_mean"] is not None:
            print(
                f"{scenario}: landmarks proposed: {s['clicks_first_round_mean']:.2f} clicks per "
                f"retraction in the first round (all five: 5), {s['clicks_mean']:.2f} with the "
                f"re-click rounds; {s['retractions_without_click']} of {s['retractions']} "
                "retractions without a click"
            )
    print(f"report → {args.out / 'report.md'} ({wall / 60:.1f} min)")
    return 0


def run_teleop_command(args: argparse.Namespace) -> int:
    """Run ``dkmp teleop``; returns the exit status (0). Raises DkmpError on bad input."""
    from dkmp.assist import teleop
    from dkmp.assist.gamepad import GamepadInput
    from dkmp.assist.gamepad import mapping_help as gamepad_mapping

    if args.keys:
        print("keys: " + teleop.key_help())
        print("actions: " + "; ".join(f"{k}: {v}" for k, v in teleop.ACTIONS.items()))
        print("gamepad: " + gamepad_mapping())
        return 0
    for option, value in (("--scenario", args.scenario), ("--out", args.out)):
        if value is None:
            raise InputError(f"{option}: required (see dkmp teleop --help)")
    out = args.out
    if out.is_dir():
        raise InputError(f"--out {out}: is a directory; expected a dataset file (.h5)")
    if not out.absolute().parent.is_dir():
        raise InputError(f"--out {out}: its directory does not exist")
    if not 0 < args.speed_step <= 50:
        raise InputError(f"--speed-step: expected 0 < mm/s <= 50, got {args.speed_step}")
    script = None
    if args.script is not None:
        from dkmp._io import require_input

        require_input("--script", args.script, "readable")
        script = teleop.commands_from_file(args.script)
    view_kind = args.view
    if view_kind == "auto":
        has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        view_kind = "window" if has_display else "png"
    _choose_gl_backend()
    # The input first (the keyboard fails without a terminal, the gamepad without a device),
    # put back or closed whatever happens next.
    if script is not None:
        source = teleop.ScriptInput(script)
    elif args.gamepad is not None:
        source = GamepadInput.open(args.gamepad)
    else:
        source = teleop.KeyboardInput()
    try:
        if view_kind == "window":
            view = teleop.window_view()
        elif view_kind == "png":
            folder = args.view_dir or out.absolute().parent / f"{out.stem}-view"
            view = teleop.png_view(folder)
            print(f"dkmp teleop: the camera's view is in {folder / 'view.png'}", file=sys.stderr)
        else:
            view = teleop.text_view()
        if isinstance(source, GamepadInput):
            print(
                f"dkmp teleop: gamepad {source.device_name}: {gamepad_mapping()}", file=sys.stderr
            )
        elif source.interactive:
            print("dkmp teleop: " + teleop.key_help(), file=sys.stderr)
        session = teleop.TeleopSession(
            args.scenario,
            out,
            source,
            seed=args.seed,
            view=view,
            speed_step=args.speed_step / 1000.0,
            drop_split=args.drop_split,
        )
        saved = session.run()
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            close()
    if getattr(source, "gone", False):
        print("dkmp teleop: the gamepad was disconnected; the session ended", file=sys.stderr)
    print(
        f"recorded {len(saved)} demonstrations ({session.discarded} discarded) → {out} "
        f"({len(session.writer)} in the file)"
    )
    return 0
