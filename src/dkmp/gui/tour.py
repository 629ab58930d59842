"""One pass through the surgeon's screen in headless Chromium, measured — the flow of its
end-to-end test, and the command that takes the README's screenshots.

:func:`tour` drives a live page like a surgeon who knows where the landmarks are: each click
goes to the pixel where the cloud point nearest to the true landmark is drawn (computed from
the tab's camera).  In order it

1. clicks on empty space (the page must say so);
2. picks the five landmarks with ``left`` and ``right`` exchanged — a scene outside the
   training envelope: the warning must show and Confirm stay disabled;
3. picks ``left`` again at the right place, which puts both ends of the line on one point:
   the validation message must show; then ``right`` again: the scene is in distribution;
4. checks that each landmark landed within a few millimetres of the intended point and that
   the drawn trajectory is the policy's output; screenshot ``gui-landmarks.png``;
5. confirms, waits for the retraction, checks the outcome record (page and log);
   screenshot ``gui-force.png``;
6. cuts, and waits for the next step of the surgery (a new cloud, the landmarks cleared).

:func:`prefill_tour` is the same retraction with the landmarks pre-filled from the landmark
proposal (``SurgeonApp(..., propose=True)``): it checks that the confident landmarks are set
and marked before any click, clicks only those left open, waits for the prediction, optionally
corrects one proposed landmark by re-picking it (counted as a correction), confirms, checks
the outcome and the logged proposal; screenshots ``gui-prefill.png`` (the pre-filled landmarks
with the prediction) and ``gui-prefill-force.png``; then cuts and checks that the next step is
pre-filled again, with the confirmed start carried over.

``python -m dkmp.gui.tour --out docs/figures [--model DIR] [--propose]`` runs it on the default
model (or the one given) and writes the screenshots.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.gui.browser import Browser, SurgeonPage, wait_for
from dkmp.gui.picking import nearest_point
from dkmp.landmarks import LANDMARK_INDEX, LANDMARK_NAMES

#: Longest wait (s) for any one thing the page does.
STEP_TIMEOUT = 90.0


def _intended(app: Any) -> dict[str, np.ndarray]:
    """The cloud point nearest to each true landmark (what a surgeon aims at and can hit)."""
    exact = app.view.exact
    return {n: nearest_point(app.cloud, exact[LANDMARK_INDEX[n]])[1] for n in LANDMARK_NAMES}


def _empty_pixel(page: SurgeonPage) -> tuple[float, float]:
    """A pixel of the view where no cloud point is drawn (a corner left of the panel)."""
    cam = page.camera()
    uv, depth = cam.project(page.app.cloud[:, :3])
    uv = uv[depth > 0]
    for x, y in ((0.04, 0.5), (0.04, 0.9), (0.3, 0.95), (0.5, 0.97)):
        px = np.array([x * cam.width, y * cam.height])
        if np.min(np.linalg.norm(uv - px, axis=1)) > 40:
            scale = page._canvas or page.page.locator("canvas").first.bounding_box()
            return (
                scale["x"] + px[0] * scale["width"] / cam.width,
                scale["y"] + px[1] * scale["height"] / cam.height,
            )
    raise RuntimeError("the cloud covers the whole view: no empty pixel to click")


def _click(page: SurgeonPage, name: str, point: np.ndarray) -> np.ndarray:
    """Click ``point`` for landmark ``name`` and wait until the app has it; returns it.

    One click, and a wait on the app's state: a click is never lost, only delayed while the
    page's main thread is busy (under software WebGL that was a shader compile of up to 23 s,
    see :mod:`dkmp.gui.drawing`).  A timeout says what the app was doing instead."""
    app = page.app
    before = app.landmarks.get(name)
    page.click_point(point)

    def landed() -> np.ndarray | None:
        got = app.landmarks.get(name)
        if got is None or (before is not None and np.array_equal(got, before)):
            return None
        return got

    try:
        return wait_for(landed, STEP_TIMEOUT, f"landmark {name} to be set")
    except TimeoutError as exc:
        events = [f"{e['kind']}: {e['message']}" for e in app.log.data["events"][-6:]]
        raise TimeoutError(
            f"{exc}: the app is {app.phase.value}, picking {app.landmarks.active!r}, "
            f"saying {app.message!r}; its last events: {events}"
        ) from None


def _confirm_and_watch(
    page: SurgeonPage, report: dict[str, Any], stage: Callable[[str], None], force_shot
) -> dict[str, Any]:
    """Confirm the plan, wait for the retraction to end, and record its ``outcome``, whether
    the page shows it (``outcome_on_page``) and what the log holds (``logged_outcome``);
    with ``force_shot`` (a path) a screenshot of the force profile and the outcome record.
    Returns the log's entry of the retraction."""
    from dkmp.gui.app import Phase

    app = page.app
    page.press("Confirm")
    wait_for(lambda: app.phase is Phase.EXECUTED, STEP_TIMEOUT, "the retraction to end")
    stage("executed")
    outcome = app.outcome
    report["outcome"] = outcome.to_dict()
    _wait_text(page, "Outcome record")
    report["outcome_on_page"] = outcome.stop_reason in page.text()
    entry = app.log.retractions[-1]
    report["logged_outcome"] = entry["outcome"]
    if force_shot is not None:
        # The panel scrolled so that the force profile and the outcome record show.
        page.page.get_by_text("Wrist force against the limit").first.evaluate(
            "element => element.scrollIntoView({block: 'start'})"
        )
        time.sleep(1.0)  # the last frames of the motion
        page.dismiss_notices()
        page.screenshot(force_shot)
    return entry


def _pick_again(page: SurgeonPage, name: str) -> None:
    """Press landmark ``name``'s *Pick again* button and wait until the app has made it the
    active one: a click that reaches the server before the button's event is refused ("all
    five landmarks are set"), and the tour would wait for a landmark that never comes."""
    page.press(REPICK_BUTTON[name])
    wait_for(lambda: page.app.landmarks.active == name, STEP_TIMEOUT, f"{name} to be picked again")


def _seconds_to_drawn(page: SurgeonPage, since: float) -> float:
    """Seconds from ``since`` (``time.perf_counter``, the last landmark's click) until the
    page shows the prediction's text and has drawn two frames after it (the 3-D drawing)."""
    _wait_text(page, "Predicted direction")
    page.page.evaluate(
        "() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))"
    )
    return time.perf_counter() - since


def _wait_text(page: SurgeonPage, text: str) -> None:
    """Wait until the page shows ``text``."""
    wait_for(lambda: text in page.text(), 30, f"the page to show {text!r}", poll=0.2)


def _wait_message(page: SurgeonPage, text: str) -> str:
    return wait_for(lambda: text in page.app.message and page.app.message, 30, repr(text))


def _robot_path_error(app: Any, reference: Any) -> float:
    """Largest gap (m) between the robot's drawn path and the policy's mean moved to start at
    the arm's tool, without its settling tail (what the executor runs)."""
    from dkmp.assist.assisted import trim_settling_tail

    tool = app.source.to_scene(app.source.surgery.robot.tool_pose()[0])
    robot_path = app.drawer.drawn["prediction/robot"]
    expected = trim_settling_tail(reference.mean - reference.mean[0] + tool)
    if robot_path.shape != expected.shape:
        return float("inf")
    return float(np.abs(robot_path - expected).max())


def _begin(page: SurgeonPage) -> tuple[dict[str, Any], Callable[[str], None], Callable]:
    """A tour's start: its report, a ``stage(name)`` that records the seconds since now, the
    page's Confirm button, and the page loaded (camera known, notices closed)."""
    report: dict[str, Any] = {"seconds": {}}
    t0 = time.perf_counter()

    def stage(name: str) -> None:
        report["seconds"][name] = round(time.perf_counter() - t0, 2)

    def confirm_button():
        return page.page.get_by_role("button", name="Confirm", exact=True).first

    page.camera()
    page.dismiss_notices(wait=3.0)
    return report, stage, confirm_button


def tour(app: Any, page: SurgeonPage, shots: Path | None = None) -> dict[str, Any]:
    """Drive ``page`` through one retraction and the next step (module docstring).

    Parameters
    ----------
    app : SurgeonApp
        Live (``LiveSource``), loaded (:meth:`SurgeonApp.wait_ready`).
    page : SurgeonPage
        A tab on it that controls.
    shots : Path, optional
        Directory for the screenshots (``gui-*.png``); None takes none.

    Returns
    -------
    dict
        What was measured: ``empty_click`` (the page's message), ``ood`` (verdict, warning
        shown, Confirm enabled), ``validation`` (the message), ``pick_error_mm`` (per
        landmark, from the intended point), ``click_error_mm`` (from the true landmark),
        ``trajectory_error_m`` (drawn minus the policy's mean, max abs), ``robot_path_error_m``,
        ``confirm_enabled``, ``click_to_drawn_s`` (the last click to the prediction on the page,
        drawn) beside ``plan_shown_s`` (the server's part), ``outcome`` (the app's record),
        ``outcome_on_page``,
        ``logged_outcome``, ``cut``, ``next_step`` and ``seconds`` per stage.
    """
    from playwright.sync_api import expect

    from dkmp.gui.app import Phase

    report, stage, confirm_button = _begin(page)
    stage("loaded")
    # 1. Empty space.
    page.click_pixel(*_empty_pixel(page))
    report["empty_click"] = _wait_message(page, "Nothing under the cursor")
    # 2. Left and right exchanged: outside the envelope.
    aim = _intended(app)
    swapped = {**aim, "left": aim["right"], "right": aim["left"]}
    for name in LANDMARK_NAMES:
        _click(page, name, swapped[name])
    plan = wait_for(lambda: app.phase is Phase.PLANNED and app.plan, STEP_TIMEOUT, "the plan")
    _wait_text(page, "Outside what the model was trained on")
    wait_for(lambda: app.plan_settled, STEP_TIMEOUT, "the plan job to end")  # armed or not
    report["ood"] = {
        "in_distribution": bool(plan.verdict.in_distribution),
        "failed_checks": list(plan.verdict.failed),
        "warning_shown": "Outside what the model was trained on" in page.text(),
        "confirm_enabled": confirm_button().is_enabled(),
        "armed": app.trigger is not None and app.trigger.armed,
    }
    if shots is not None:
        page.screenshot(shots / "gui-ood.png")
    stage("ood")
    # The override: the box alone arms nothing; its dialog names why, and only its own
    # button arms the robot, for this plan.
    page.page.get_by_text("Override the warning", exact=True).first.click(force=True)
    _wait_text(page, "Arm the robot outside the training envelope?")
    override = {"armed_after_tick": app.armed, "dialog": page.text()}
    page.press("Arm despite the warning")
    wait_for(lambda: app.armed, STEP_TIMEOUT, "the robot to be armed despite the warning")
    _wait_text(page, "Override confirmed")
    override["armed_after_confirm"] = app.armed
    override["confirm_enabled"] = confirm_button().is_enabled()
    report["override"] = override
    stage("override")
    # 3. Pick left again at its place: the press alone withdraws the plan and the override,
    # before any click; the click puts both ends on one point, then right.
    trigger = app.trigger
    clicks = app.landmarks.clicks
    _pick_again(page, "left")
    report["repick"] = {
        "armed": app.armed,
        "trigger_cause": trigger.stop_cause,
        "override_ticked": bool(app.h_override.value),
        "plan": app.plan is not None,
        "clicks": app.landmarks.clicks - clicks,
    }
    expect(confirm_button()).to_be_disabled(timeout=STEP_TIMEOUT * 1e3)
    _click(page, "left", aim["left"])
    report["validation"] = wait_for(
        lambda: app.validation_error, STEP_TIMEOUT, "the validation message"
    )
    _wait_text(page, "These landmarks are not valid")
    _pick_again(page, "right")
    clicked = time.perf_counter()
    _click(page, "right", aim["right"])
    plan = wait_for(
        lambda: app.phase is Phase.PLANNED and app.plan, STEP_TIMEOUT, "the in-distribution plan"
    )
    report["click_to_drawn_s"] = _seconds_to_drawn(page, clicked)
    report["plan_shown_s"] = app.plan_shown_seconds
    expect(confirm_button()).to_be_enabled(timeout=STEP_TIMEOUT * 1e3)
    stage("picked")
    # 4. Where the clicks landed, and what is drawn.
    landmarks = app.landmarks.as_array()
    report["pick_error_mm"] = {
        n: float(np.linalg.norm(landmarks[LANDMARK_INDEX[n]] - aim[n]) * 1e3)
        for n in LANDMARK_NAMES
    }
    report["click_error_mm"] = {
        n: float(np.linalg.norm(landmarks[LANDMARK_INDEX[n]] - app.view.exact[k]) * 1e3)
        for k, n in enumerate(LANDMARK_NAMES)
    }
    reference = app.policy.predict(landmarks)
    drawn = app.drawer.trajectory_points()
    report["in_distribution"] = bool(plan.verdict.in_distribution)
    report["trajectory_error_m"] = float(np.abs(drawn - reference.mean).max())
    report["robot_path_error_m"] = _robot_path_error(app, reference)
    report["confirm_enabled"] = confirm_button().is_enabled()
    report["arrows_drawn"] = sorted(
        k for k in app.drawer.drawn if k.startswith("feature/") and k.count("/") == 1
    )
    if shots is not None:
        page.dismiss_notices()
        page.screenshot(shots / "gui-landmarks.png")
    # 5. Confirm and watch.
    _confirm_and_watch(page, report, stage, None if shots is None else shots / "gui-force.png")
    # 6. Cut, and the next step.
    page.press("Cut at the next dissection point")
    wait_for(
        lambda: app.phase is Phase.PICKING and app.view.step == 1, STEP_TIMEOUT, "the next step"
    )
    report["cut"] = app.last_cut
    report["next_step"] = {
        "step": app.view.step,
        "landmarks_cleared": not any(app.landmarks.get(n) is not None for n in LANDMARK_NAMES),
    }
    stage("next step")
    return report


#: The "Pick again" button of each landmark (the first word of its title).
REPICK_BUTTON = {
    "start": "Lowest",
    "left": "Left",
    "right": "Right",
    "next": "Next",
    "grasp": "Grasping",
}


def prefill_tour(
    app: Any,
    page: SurgeonPage,
    shots: Path | None = None,
    correct: str | None = None,
    next_step: bool = True,
) -> dict[str, Any]:
    """Drive ``page`` through one retraction with pre-filled landmarks (module docstring).

    Parameters
    ----------
    app : SurgeonApp
        Live, with ``propose=True``, loaded.
    page : SurgeonPage
        A tab on it that controls.
    shots : Path, optional
        Directory for ``gui-prefill.png`` and ``gui-prefill-force.png``; None takes none.
    correct : str, optional
        A landmark to re-pick (at the cloud point nearest to its true position) once the
        prediction is shown: the surgeon's correction.
    next_step : bool
        Cut afterwards and check the next step's pre-fill.

    Returns
    -------
    dict
        ``prefilled``, ``left_open``, ``clicks_before_plan`` (landmark clicks when the first
        prediction showed), ``marked_on_page`` (the list says "proposed (confidence ...)"),
        ``proposal_error_mm`` (pre-filled landmarks from the true ones), ``in_distribution``,
        ``confirm_enabled``, ``trajectory_error_m``, ``robot_path_error_m``, ``corrections``
        and ``corrections_on_page``, ``outcome``, ``outcome_on_page``, ``logged`` (the log's
        ``proposal``, ``corrections`` and ``clicks`` of the retraction), ``next_step`` (its
        step, pre-filled landmarks and the start's source) and ``seconds`` per stage.
    """
    from playwright.sync_api import expect

    from dkmp.gui.app import Phase

    report, stage, confirm_button = _begin(page)
    marks = app.landmarks
    wait_for(lambda: marks.proposal or app.proposal_error, STEP_TIMEOUT, "the proposal")
    if app.proposal_error:
        raise RuntimeError(f"the proposal failed: {app.proposal_error}")
    report["prefilled"], report["left_open"] = marks.prefilled, marks.left_open
    exact = app.view.exact
    report["proposal_error_mm"] = {
        n: float(np.linalg.norm(marks.get(n) - exact[LANDMARK_INDEX[n]]) * 1e3)
        for n in report["prefilled"]
    }
    _wait_text(page, "Pre-filled from the proposal")
    report["marked_on_page"] = "proposed (confidence" in page.text()
    stage("proposed")
    aim = _intended(app)
    for name in report["left_open"]:
        _click(page, name, aim[name])
    plan = wait_for(lambda: app.phase is Phase.PLANNED and app.plan, STEP_TIMEOUT, "the plan")
    report["clicks_before_plan"] = marks.clicks
    wait_for(lambda: app.plan_settled, STEP_TIMEOUT, "the plan job to end")
    # Pre-filled: shown, but not armed until the surgeon accepts the landmarks.
    report["armed_before_accept"] = app.armed or app.trigger is not None
    report["confirm_enabled_before_accept"] = confirm_button().is_enabled()
    report["accept_shown"] = page.button_enabled("Accept the landmarks")
    report["in_distribution"] = bool(plan.verdict.in_distribution)
    if shots is not None:
        page.dismiss_notices()
        page.screenshot(shots / "gui-prefill.png")
    stage("planned")
    if correct is not None:
        _pick_again(page, correct)
        _click(page, correct, aim[correct])
        plan = wait_for(
            lambda: app.phase is Phase.PLANNED and app.plan, STEP_TIMEOUT, "the corrected plan"
        )
        _wait_text(page, f"Corrections: {marks.corrections}")
        stage("corrected")
    page.press("Accept the landmarks")
    expect(confirm_button()).to_be_enabled(timeout=STEP_TIMEOUT * 1e3)
    stage("accepted")
    report["corrections"] = marks.corrections
    report["corrections_on_page"] = f"Corrections: {marks.corrections}" in page.text()
    landmarks = marks.as_array()
    reference = app.policy.predict(landmarks)
    report["trajectory_error_m"] = float(
        np.abs(app.drawer.trajectory_points() - reference.mean).max()
    )
    report["robot_path_error_m"] = _robot_path_error(app, reference)
    report["confirm_enabled"] = confirm_button().is_enabled()
    entry = _confirm_and_watch(
        page, report, stage, None if shots is None else shots / "gui-prefill-force.png"
    )
    report["logged"] = {k: entry.get(k) for k in ("proposal", "corrections", "clicks")}
    if next_step:
        page.press("Cut at the next dissection point")
        wait_for(
            lambda: app.phase in (Phase.PICKING, Phase.PLANNED) and app.view.step == 1,
            STEP_TIMEOUT,
            "the next step",
        )
        wait_for(lambda: marks.proposal, STEP_TIMEOUT, "the next step's proposal")
        report["next_step"] = {
            "step": app.view.step,
            "prefilled": marks.prefilled,
            "left_open": marks.left_open,
            "start_source": marks.proposal["start"].source,
            "corrections": marks.corrections,
        }
        stage("next step")
    return report


def main(argv: list[str] | None = None) -> int:
    """``python -m dkmp.gui.tour``: the tour on a model, writing the screenshots."""
    from dkmp.gui.app import SurgeonApp
    from dkmp.gui.sources import LiveSource

    parser = argparse.ArgumentParser(
        prog="python -m dkmp.gui.tour", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", type=Path, required=True, help="directory for gui-*.png")
    parser.add_argument("--model", type=Path, default=None, help="default: the default model")
    parser.add_argument("--scenario", choices=("phantom", "ex-vivo"), default="phantom")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--propose",
        action="store_true",
        help="the pre-filled tour (prefill_tour): landmarks from the proposal, one corrected",
    )
    parser.add_argument(
        "--correct",
        choices=LANDMARK_NAMES,
        default="grasp",
        help="with --propose: the landmark re-picked as the surgeon's correction (grasp)",
    )
    args = parser.parse_args(argv)

    def load():
        from dkmp.model.policy import DKMPPolicy

        if args.model is not None:
            return DKMPPolicy.load(args.model)
        from dkmp.assist.default_model import default_model

        return default_model(args.scenario)

    label = str(args.model) if args.model else "default model"
    source = LiveSource(args.scenario, args.seed, steps=3)
    with SurgeonApp(source, load, label, port=0, log_path=None, propose=args.propose) as app:
        if not app.wait_ready(timeout=900):
            print(f"the page did not load: {app.model_error or app.message}", file=sys.stderr)
            return 1
        with Browser() as browser:
            page = browser.open(app)
            if args.propose:
                report = prefill_tour(app, page, shots=args.out, correct=args.correct)
            else:
                report = tour(app, page, shots=args.out)
    keys = (
        ("prefilled", "left_open", "proposal_error_mm", "clicks_before_plan", "corrections")
        if args.propose
        else ("pick_error_mm",)
    )
    for key in (*keys, "trajectory_error_m", "seconds"):
        print(f"{key}: {report[key]}")
    print(f"outcome: {report['outcome']['stop_reason']}: {report['outcome']['message']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
