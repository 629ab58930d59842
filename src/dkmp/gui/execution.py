"""Arming, confirming, stopping and after the retraction on the surgeon's screen: the one rule
that decides whether the plan may arm the robot (:meth:`Execution._arm_block`), the override
and its dialog, the retraction in the worker, Stop, Retry, Cut, the interruption —
:class:`Execution`, mixed into :class:`dkmp.gui.app.SurgeonApp`."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dkmp.gui.base import (
    MOTION_RATE_HZ,
    RETRY_SETTLE_S,
    Phase,
    guarded,
)
from dkmp.gui.text import (
    markdown_table,
    outcome_rows,
    verdict_reasons,
)
from dkmp.gui.trigger import GuiTrigger
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.robot.control.trigger import STOP_CAUSES, TriggerState


class Execution:
    """Arming, the retraction, and what follows it."""

    def _arm_block(self) -> str | None:
        """Why the plan shown may not arm the robot now, in words (None: it may).  The one
        place that decides it: the arming, Confirm, the banner and the robot's text read it.
        Call under the lock."""
        plan = self.plan
        if plan is None or self.phase is not Phase.PLANNED:
            return "there is no plan shown"
        if not self.source.can_execute:
            return "a recorded scene has no robot"
        if self.refusal:
            return f"the robot refused this plan ({self.refusal})"
        if self.controller is None:
            return "no tab controls the surgery"
        if not plan.verdict.in_distribution and self._override_generation != self._generation:
            return (
                "the scene is outside the training envelope; the robot is armed only after "
                "you tick the override and confirm it in its dialog"
            )
        if self.landmarks.needs_acceptance and self._accepted_generation != self._generation:
            return "the pre-filled landmarks are not accepted yet (press Accept the landmarks)"
        return None

    @property
    def armed(self) -> bool:
        """The robot waits for Confirm with the plan shown: the trigger is armed and nothing
        the plan depends on has changed since.  What every part of the page shows."""
        with self._lock:
            trigger = self.trigger
            return trigger is not None and trigger.armed and self._arm_block() is None

    @guarded
    def _on_override(self, event: Any) -> None:
        """The override box: ticking it disarms what may be armed and asks, in a dialog that
        names why the scene is outside the envelope, for a second confirmation; only that
        arms the robot, for this plan.  Unticking it disarms."""
        if event.client_id is None:  # the server set the box itself (a withdrawn plan)
            return
        if not self._controls(event):
            return
        with self._lock:
            ticked = bool(self.h_override.value)
            plan, generation = self.plan, self._generation
            if self.trigger is not None:
                self.trigger.stop("withdrawn", "the override was changed")
                self.trigger = None
            self._override_generation = -1
            self.override = False
        self.log.event("override", "override ticked" if ticked else "override cleared")
        self._refresh()
        if ticked and plan is not None and self.phase is Phase.PLANNED:
            self._ask_override(event.client, plan, generation)

    def _ask_override(self, client: Any, plan: Any, generation: int) -> None:
        """The second confirmation of an override, on the tab that ticked it."""
        if client is None:
            return
        reasons = verdict_reasons(plan.verdict)
        modal = client.gui.add_modal("Arm the robot outside the training envelope?")
        with modal:
            client.gui.add_markdown(
                "The model was not trained on scenes like this one:\n\n"
                + "\n".join(f"- {r}" for r in reasons)
                + "\n\nIts prediction may be wrong. Arm the robot with **this** plan anyway? "
                "Any change of the landmarks withdraws it."
            )
            arm = client.gui.add_button("Arm despite the warning", color="red")
            cancel = client.gui.add_button("Cancel", color="gray")

        @arm.on_click
        def _(event: Any) -> None:
            modal.close()
            self._confirm_override(event, generation, reasons)

        @cancel.on_click
        def _(event: Any) -> None:
            modal.close()
            with self._lock:
                self.h_override.value = False
            self.log.event("override", "override cancelled in its dialog")
            self._refresh()

    @guarded
    def _confirm_override(self, event: Any, generation: int, reasons: list[str]) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if (
                generation != self._generation
                or self.phase is not Phase.PLANNED
                or not self.h_override.value
            ):
                self.message = "The plan changed since the override was ticked: tick it again."
                stale = True
            else:
                self._override_generation = generation
                self.override = True
                plan, stale = self.plan, False
        if stale:
            self._refresh()
            return
        self.log.event("override", "override confirmed despite: " + "; ".join(reasons))
        self._refresh()
        self._arm(plan, generation)

    def _arm(self, plan: Any, generation: int) -> None:
        with self._lock:
            if self.controller is None or not self.source.can_execute:
                return
            trigger = GuiTrigger(self.controller, on_change=lambda state: self._refresh())
            self.trigger = trigger
        self._submit(self._job_execute, plan, trigger, generation)

    def _job_execute(self, plan: Any, trigger: GuiTrigger, generation: int) -> None:
        with self._lock:
            if generation != self._generation or trigger is not self.trigger:
                return
            allow_ood = self.override
        outcome = self.source.execute(plan, trigger, allow_ood, self._make_watch(trigger))
        held = time.monotonic()
        with self._lock:
            current = generation == self._generation and trigger is self.trigger
            if outcome.stop_cause == "tab_closed" and trigger.stop_cause == "tab_reloaded":
                # The tab came back (a reload) before the executor's record was made.
                outcome = dataclasses.replace(
                    outcome,
                    stop_cause="tab_reloaded",
                    message=outcome.message.replace(
                        STOP_CAUSES["tab_closed"], STOP_CAUSES["tab_reloaded"]
                    ),
                )
            if not outcome.moved:
                if self.trigger is trigger:
                    self.trigger = None
                if current and self.phase is Phase.MOVING:  # confirmed, but nothing moved
                    self.phase = Phase.PLANNED
                # Refused, or a fault at the first reading or target (a stale or future-stamped
                # force, a target too far from the tool): shown and kept, never re-armed by
                # itself, as a refusal.
                held_back = outcome.stop_reason in ("refused", "fault")
                if held_back:
                    why = outcome.message
                    if outcome.stop_reason == "fault":
                        why = f"a {outcome.fault} fault before anything moved: {why}"
                    if current:
                        self.refusal = why
                    self.log.event(outcome.stop_reason, why)
                else:  # withdrawn: landmarks changed, tab gone, override off, control passed
                    self.log.event("not_confirmed", f"{outcome.message} ({outcome.stop_cause})")
                self._refresh()
                if current and not held_back:
                    self._rearm()
                return
            self.outcome = outcome
            self.trigger = None
            self._cut_asked = False
            if self.propose:  # confirmed and executed: the liver bed's lowest point is known
                self._known_start = np.asarray(plan.landmarks[0], float).copy()
            received, self._stop_received = self._stop_received, None
            if received is not None and outcome.stop_reason == "operator_stop":
                latency = {
                    "cause": outcome.stop_cause,
                    "server_to_hold_ms": round((held - received) * 1e3, 1),
                }
                self.stop_latencies.append(latency)
                self.log.event(
                    "stop",
                    f"the robot held {latency['server_to_hold_ms']:.0f} ms after the stop "
                    "reached the server",
                )
            # Logged before the phase changes: whoever sees EXECUTED (a test, the tour, a
            # second tab) finds the retraction's record and its stop latency already there.
            # A log that cannot be written is reported by the job, but the surgery goes on.
            try:
                self._log_plan(outcome)
            finally:
                if outcome.stop_cause == "tab_closed":
                    self._stopped_by_tab = (trigger, outcome, self._entry)
                self.phase = Phase.EXECUTED
        self._show_outcome(outcome)
        try:  # the scene under tension, as the camera sees it now
            self._show_view(self.source.observe(), new_step=False)
        except Exception as exc:  # noqa: BLE001
            self._report_error("observing after the retraction", exc)

    def _rearm(self) -> None:
        """Arm the robot again with the plan shown (after a tab change withdrew it)."""
        with self._lock:
            plan = self.plan
            if self.trigger is not None or self._arm_block() is not None:
                return
            generation = self._generation
        self._arm(plan, generation)

    def _make_watch(self, trigger: GuiTrigger) -> Callable:
        """The executor's watch: after every control period, in the worker thread.  It paces
        the simulated robot to the wall clock in short sleeps and never once the trigger has
        stopped: the executor sees a stop at its next control period."""
        state = {"wall0": None, "robot0": None, "last": 0.0, "path": [], "t": [], "f": []}
        failed = []

        def watch() -> None:
            # The robot ignores a failing view (dkmp.robot.watched): say so once, on the page
            # and in the log, instead of counting silently.
            try:
                update()
            except Exception as exc:
                if not failed:
                    failed.append(exc)
                    self._report_error("the live view (the retraction goes on)", exc)
                raise

        def update() -> None:
            now = time.perf_counter()
            robot_now = self.source.robot_time()
            if state["wall0"] is None:
                state["wall0"], state["robot0"] = now, robot_now
                with self._lock:
                    self.phase = Phase.MOVING
                self._refresh()
            grasper, force, membrane = self.source.motion()
            state["t"].append(robot_now - state["robot0"])
            state["f"].append(force)
            if now - state["last"] >= 1.0 / MOTION_RATE_HZ:
                state["last"] = now
                state["path"].append(grasper)
                with self._lock:
                    self._motion = {"force": force, "grasper": grasper}
                self.drawer.motion(grasper, np.array(state["path"]), membrane)
                self._plot_force(np.array(state["t"]), np.array(state["f"]))
                self.h_robot.content = self._robot_text()
            if self.realtime and trigger.state() is not TriggerState.STOPPED:
                ahead = (robot_now - state["robot0"]) - (now - state["wall0"])
                if ahead > 0:
                    time.sleep(min(ahead, 0.02))

        return watch

    def _plot_force(self, t: np.ndarray, f: np.ndarray) -> None:
        if len(t) < 2:
            return
        step = max(1, len(t) // 600)  # a few hundred points are enough for the page
        t, f = t[::step], f[::step]
        limit = self.source.force_limit
        self.h_force.data = (t, f, np.full_like(t, float(limit)))
        self.h_force.visible = True

    def _show_outcome(self, outcome: Any) -> None:
        forces = np.linalg.norm(outcome.forces, axis=1)
        if len(outcome.times) >= 2:
            t = outcome.times - outcome.times[0]
            step = max(1, len(t) // 600)
            self.h_force.data = (
                t[::step],
                forces[::step],
                np.full_like(t[::step], outcome.force_limit_N),
            )
            self.h_force.visible = True
            executed = self.source.to_scene(outcome.positions)
            grasper, _, membrane = self.source.motion()
            self.drawer.motion(grasper, executed, membrane)
        self.h_outcome.content = "**Outcome record**\n\n" + markdown_table(outcome_rows(outcome))
        self.message = f"Retraction done: {outcome.stop_reason}."
        self._refresh()

    def _log_plan(self, outcome: Any) -> None:
        with self._lock:
            plan, view = self.plan, self.view
            if plan is None:
                return
            exact = None if view is None else view.exact
            entry = {
                "step": self.source.step + 1,  # counted from 1, as the page says
                "attempt": self._attempt,
                "next_class": None if view is None else view.next_class,
                "landmarks": dict(zip(LANDMARK_NAMES, plan.landmarks.tolist())),
                "exact_landmarks": None
                if exact is None
                else dict(zip(LANDMARK_NAMES, exact.tolist())),
                "click_error_mm": None
                if exact is None
                else dict(
                    zip(LANDMARK_NAMES, (np.linalg.norm(plan.landmarks - exact, axis=1) * 1e3))
                ),
                "picking_seconds": self.landmarks.picking_seconds,
                "seconds_per_landmark": dict(self.landmarks.times),
                "plan_shown_seconds": self.plan_shown_seconds,
                "carried_over": self.landmarks.carried,
                "clicks": self.landmarks.clicks,
                "proposal": self.landmarks.proposal_summary(),
                "corrections": self.landmarks.corrections if self.landmarks.proposal else None,
                "prediction": plan.to_dict(),
                "attribution": None if self.attribution is None else self.attribution.to_dict(),
                "allowed_ood": bool(self.override),
                "outcome": None if outcome is None else outcome.to_dict(),
                "cut": None,
            }
        self._entry = self.log.add_retraction(entry)
        self._refresh()

    @guarded
    def _on_confirm(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            trigger = self.trigger
            if not self.armed:
                block = self._arm_block()
                self.message = "Nothing to confirm: the robot is not armed" + (
                    f" ({block})." if block else "."
                )
                armed = False
            else:
                armed = True
        if not armed:
            self._refresh()
            return
        with self._lock:
            if trigger is not self.trigger or not self.armed:  # changed in between
                return
            trigger.confirm(event.client_id)
            # From the confirm on, the landmarks and the plan are fixed (no re-pick, drag,
            # undo or reset can withdraw what the robot is about to run).
            self.phase = Phase.MOVING
            self.drawer.remove("gizmo")
            self.message = "Confirmed: the robot retracts."
        self.log.event("confirm", f"tab {event.client_id} confirmed")
        self._refresh()

    @guarded
    def _on_stop(self, event: Any) -> None:
        with self._lock:
            trigger = self.trigger
        if trigger is None:
            self._say("Nothing to stop.")
            return
        trigger.stop("stop_button")
        with self._lock:
            self._stop_received = time.monotonic()
        self.log.event("stop", f"tab {event.client_id} pressed Stop")
        self._say("Stopped: the robot holds where it is.")

    @guarded
    def _on_retry(self, event: Any) -> None:
        """*Retry from here*: a stopped retraction is planned again from where the tissue is
        now (a new view; the landmarks on the liver and the line carried over to be looked
        at, the grasp picked again where the grasper holds now)."""
        if not self._controls(event):
            return
        with self._lock:
            out = self.outcome
            if self.phase is not Phase.EXECUTED or out is None or out.ok or not out.moved:
                self._say("Nothing to retry: Retry is for a stopped retraction.")
                return
            keep = {n: self.landmarks.get(n) for n in ("start", "left", "right", "next")}
            self.phase = Phase.CUTTING
            self.message = "Observing the scene again..."
            self._attempt += 1
        self.log.event("retry", f"retry {self._attempt} of step {self.source.step + 1}")
        self._refresh()
        self._submit(self._job_retry, keep)

    def _job_retry(self, keep: dict[str, np.ndarray]) -> None:
        # The arm held where the stop left it; the tissue and its controller come to rest in
        # the time a retry takes before the scene is observed again (the simulated robot's
        # hold commands its measured tip, so a retry straight away would start with the
        # arm settling: a force step the executor rightly refuses).
        self.source.settle(RETRY_SETTLE_S)
        self._show_view(self.source.observe(), new_step=True, carry=keep)

    @guarded
    def _on_cut(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if self.phase is not Phase.EXECUTED or self.outcome is None:
                self._say("Nothing to cut: retract first.")
                return
            out = self.outcome
            if not out.ok and not self._cut_asked:
                self._cut_asked = True
                ask = True
            else:
                ask = False
                self.phase = Phase.CUTTING
        if ask:
            self._ask_cut(event.client, out)
            return
        self._refresh()
        self._submit(self._job_cut)

    def _ask_cut(self, client: Any, outcome: Any) -> None:
        """Cut after a stopped retraction: asked once (the tension may not be what the cut
        needs)."""
        if client is None:
            return
        why = outcome.stop_reason.replace("_", " ") + (
            f" ({STOP_CAUSES.get(outcome.stop_cause, outcome.stop_cause)})"
            if outcome.stop_cause
            else f" ({outcome.fault})"
            if outcome.fault
            else ""
        )
        modal = client.gui.add_modal("Cut after a stopped retraction?")
        with modal:
            client.gui.add_markdown(
                f"The retraction ended early: {why}, at {outcome.final_force_N:.2f} N of "
                f"{outcome.force_limit_N} N. The gallbladder may not be under the tension the "
                "cut needs. Cut anyway, or close this and press **Retry from here**."
            )
            cut = client.gui.add_button("Cut anyway", color="orange")
            cancel = client.gui.add_button("Cancel", color="gray")

        @cut.on_click
        def _(event: Any) -> None:
            modal.close()
            self._on_cut(event)

        @cancel.on_click
        def _(event: Any) -> None:
            modal.close()
            with self._lock:
                self._cut_asked = False

    def _job_cut(self) -> None:
        cut = self.source.cut()
        with self._lock:
            self.last_cut = cut
            entry = self._entry
        if entry is not None:
            self.log.update(entry, cut=cut)
        self._say(
            f"Cut: the force went from {cut['force_before_cut_N']:.2f} N to "
            f"{cut['force_after_cut_N']:.2f} N; dissection progress {cut['progress']:.0%}."
        )
        more = self.source.next_step()
        with self._lock:
            self._attempt = 1
        if not more:
            with self._lock:
                self.phase = Phase.DONE
                self.message = "The surgery is over: " + (
                    "the gallbladder is separated."
                    if cut["progress"] >= 1.0
                    else "every planned step is done."
                )
            self.log.event("done", self.message)
            self._refresh()
            return
        self._show_view(self.source.observe(), new_step=True)

    def interrupt(self, timeout: float = 30.0) -> bool:
        """The server is interrupted (Ctrl-C, a stop signal): stop the robot, log it, and wait
        until the retraction's record is made (the arm holds); True when it was in time."""
        with self._lock:
            trigger = self.trigger
            moving = self.phase is Phase.MOVING
        if trigger is not None:
            trigger.stop("interrupted")
        self.log.event(
            "interrupted",
            "the server was interrupted" + ("; the robot holds where it is" if moving else ""),
        )
        if self._closed:
            return True
        done = self._worker.submit(lambda: None)  # after the job that runs the motion
        try:
            done.result(timeout=timeout)
        except concurrent.futures.TimeoutError:
            return False
        return True
