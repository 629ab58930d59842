"""Changing the landmarks on the surgeon's screen: a click picks, *Pick again*, *Drag*, Undo,
Reset, Accept; every change withdraws the plan first (armed means one plan, looked at) —
:class:`Editing`, mixed into :class:`dkmp.gui.app.SurgeonApp`."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.gui.base import (
    Phase,
    guarded,
)
from dkmp.gui.picking import PICK_RADIUS_PX, ViewCamera, nearest_point, pick
from dkmp.gui.state import LANDMARK_TITLES
from dkmp.landmarks import LANDMARK_NAMES


class Editing:
    """The landmarks' changes: each withdraws the plan before it lands."""

    @guarded
    def _on_scene_click(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if self.cloud is None:
                self._say("The point cloud is still loading; click again in a moment.")
                return
            if self.phase not in (Phase.PICKING, Phase.PLANNED, Phase.EXECUTED):
                self._say(f"Not now: {self.phase.value}.")
                return
            if self.phase is Phase.EXECUTED:
                self._say("The retraction is done: cut at the next dissection point first.")
                return
            if self.landmarks.active is None:
                self._say("All five landmarks are set: press a 'Pick again' button first.")
                return
            camera = ViewCamera.of_client(event.client.camera)
            hit = pick(self.cloud, event.ray_origin, event.ray_direction, camera.focal_px)
            if hit is None:
                self._say(
                    f"Nothing under the cursor (no cloud point within {PICK_RADIUS_PX:.0f} px): "
                    "click on the point cloud."
                )
                return
            name = self.landmarks.place(hit.point)
            self._landmarks_changed(f"Set {LANDMARK_TITLES[name].lower()}.")

    def _landmarks_changed(self, what: str) -> None:
        """After any change of the landmarks: redraw, withdraw a plan, log a correction of a
        proposed landmark, and plan again when all five are set."""
        with self._lock:
            self._generation += 1
            self._changed_at = time.monotonic()
            self._withdraw("the landmarks changed")
            self.drawer.remove("gizmo")
            self._draw_landmarks()
            nxt = self.landmarks.active
            follow = f" Next: click the **{LANDMARK_TITLES[nxt].lower()}**." if nxt else ""
            corrections = self.landmarks.corrections
            corrected = None
            if corrections > self._corrections_logged:
                corrected = self.landmarks.last_changed
                p = self.landmarks.proposal.get(corrected) if corrected else None
                if p is not None:
                    what = (
                        f"Corrected the {LANDMARK_TITLES[corrected].lower()} (proposed with "
                        f"confidence {p.confidence:.2f})."
                    )
            elif corrections < self._corrections_logged:
                corrected = "undo"
            self._corrections_logged = corrections
            self.message = what + follow
            self.phase = Phase.PICKING
        if corrected is not None:
            self.log.event(
                "correction",
                (
                    "a correction undone"
                    if corrected == "undo"
                    else f"{corrected} corrected (proposed; re-picked or moved)"
                )
                + f"; corrections at step {self.source.step + 1}: {corrections}",
            )
        self._refresh()
        self._replan()

    def _withdraw(self, why: str) -> None:
        """Take a shown plan back: clear its drawing, disarm the robot (nothing moved); call
        under the lock.  An override or an acceptance belonged to that plan: gone too."""
        if self.trigger is not None:
            # Armed or not yet (its job still queued): a stopped GuiTrigger never confirms.
            self.trigger.stop("withdrawn", why)
            self.trigger = None
        self.plan = self.attribution = self.refusal = None
        self.validation_error = None
        self.override = False
        self._override_generation = self._accepted_generation = -1
        self.h_override.visible = False
        self.h_override.value = False
        self.h_warning.visible = False
        self.h_accept.visible = False
        self.h_confirm.disabled = True
        self.drawer.remove("prediction")
        self.drawer.remove("feature")
        self.h_prediction.content = "Set the five landmarks first."

    def _change_begins(self, why: str) -> None:
        """Something the plan depends on starts to change (a *Pick again*, a drag): the plan
        is withdrawn and every trigger disarmed now, before the change lands; call under the
        lock."""
        self._generation += 1
        self._changed_at = time.monotonic()
        self._withdraw(why)
        if self.phase is Phase.PLANNED:
            self.phase = Phase.PICKING

    def _landmarks_editable(self) -> bool:
        """Whether a pick, drag, undo or reset may change the landmarks now (call under the
        lock); says why not.  Only while picking or with a plan shown: once confirmed, moving
        or done, the plan the robot runs must not change under it."""
        if self.phase in (Phase.PICKING, Phase.PLANNED):
            return True
        self._say(f"Not now: {self.phase.value}.")
        return False

    def _named_landmark(self, event: Any, what: str) -> str:
        words = {LANDMARK_TITLES[n].split(" ")[0]: n for n in LANDMARK_NAMES}
        name = words.get(event.target.value)
        if name is None:
            raise InputError(f"{what}: unknown landmark {event.target.value!r}")
        return name

    @guarded
    def _on_repick(self, event: Any) -> None:
        """*Pick again*: the plan is withdrawn now, before the new click."""
        if not self._controls(event):
            return
        name = self._named_landmark(event, "pick again")
        with self._lock:
            if not self._landmarks_editable():
                return
            self._change_begins(f"pick again: {name}")
            self.drawer.remove("gizmo")
            self.landmarks.select(name)
            self._draw_landmarks()
            self.message = f"Click the **{LANDMARK_TITLES[name].lower()}** again."
        self._refresh()

    @guarded
    def _on_drag(self, event: Any) -> None:
        """*Drag*: a handle on the landmark; the plan goes when the handle is grabbed."""
        if not self._controls(event):
            return
        name = self._named_landmark(event, "drag")
        with self._lock:
            if not self._landmarks_editable():
                return
            point = self.landmarks.get(name)
            if point is None:
                self.message = f"The {LANDMARK_TITLES[name].lower()} is not set yet: click it."
            else:
                self.drawer.handle_for(
                    name,
                    point,
                    lambda client, where: self._on_handle_released(client, where, name),
                    on_grab=lambda client: self._on_handle_grabbed(client, name),
                )
                self.message = (
                    f"Drag the handle of the **{LANDMARK_TITLES[name].lower()}** to move it."
                )
        self._refresh()

    @guarded
    def _on_handle_grabbed(self, client_id: int, name: str) -> None:
        """The handle of landmark ``name`` was grabbed: the plan goes before the drag lands."""
        if client_id != self.controller:
            return
        self.log.event("drag", f"the handle of {name} was grabbed")
        with self._lock:
            if self._landmarks_editable():
                self._change_begins(f"drag: {name}")
        self._refresh()

    @guarded
    def _on_handle_released(self, client_id: int, position: np.ndarray, name: str) -> None:
        """The handle of landmark ``name`` was dragged to ``position`` (that landmark moves,
        whichever one the sequence has active)."""
        if client_id != self.controller:
            self._say("A watching tab's drag is ignored.")
            return
        where = np.round(position, 4).tolist()
        self.log.event("drag", f"the handle of {name} was let go at {where}")
        self.move_landmark(name, position)

    @guarded
    def _on_undo(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if not self._landmarks_editable():
                return
            name = self.landmarks.undo()
            if name is None:
                self._say("Nothing to undo.")
                return
            self._landmarks_changed(f"Undid the change of the {LANDMARK_TITLES[name].lower()}.")

    @guarded
    def _on_reset(self, event: Any) -> None:
        if not self._controls(event):
            return
        with self._lock:
            if not self._landmarks_editable():
                return
            # The clicks and the picking time so far still count (the log's effort).
            if self.proposal is not None and self.landmarks.proposal:
                self.landmarks.prefill(self.proposal, keep_effort=True)  # back to the proposal
                self._corrections_logged = 0
                self._landmarks_changed("Landmarks reset to the proposal.")
            else:
                self.landmarks.clear()
                self._landmarks_changed("Landmarks reset.")

    @guarded
    def move_landmark(self, name: str, point: Any) -> None:
        """Move landmark ``name`` to the cloud point nearest to ``point`` (3,) (a dragged
        marker; also what a script uses)."""
        with self._lock:
            if self.cloud is None:
                raise InputError("move: the point cloud is not loaded yet")
            if not self._landmarks_editable():
                return
            _, snapped, _ = nearest_point(self.cloud, point)
            self.landmarks.move(name, snapped)
            self._landmarks_changed(f"Moved the {LANDMARK_TITLES[name].lower()}.")

    @guarded
    def _on_accept(self, event: Any) -> None:
        """*Accept the landmarks*: the surgeon has looked at the pre-filled (or carried over)
        landmarks; the plan on them may now arm the robot."""
        if not self._controls(event):
            return
        with self._lock:
            if self.phase is not Phase.PLANNED or self.plan is None:
                self.message = "Nothing to accept yet."
                plan = None
            else:
                self.landmarks.accept()
                self._accepted_generation = self._generation
                plan, generation = self.plan, self._generation
                block = self._arm_block()
                self.message = "Landmarks accepted." + (
                    " Press Confirm to retract." if block is None else ""
                )
        self._refresh()
        if plan is not None:
            self.log.event("accept", "the pre-filled landmarks were accepted")
            if block is None:
                self._arm(plan, generation)
