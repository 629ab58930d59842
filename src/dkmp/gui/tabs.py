"""The tabs of the surgeon's screen: which one controls, taking control, each tab's line for the
stop keys and its identity across a reload (:mod:`dkmp.gui.stopline`), and its view of the scene
(the camera's pose, Reset View, zoom limits) — :class:`Tabs`, mixed into
:class:`dkmp.gui.app.SurgeonApp`."""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from dkmp.gui.base import (
    RELOAD_WINDOW_S,
    VIEW_ASPECT,
    VIEW_FILL,
    VIEW_SHIFT,
    ZOOM_LIMITS,
    Phase,
    guarded,
)
from dkmp.gui.stopline import PageMessage
from dkmp.gui.text import (
    markdown_table,
    outcome_rows,
)
from dkmp.robot.control.trigger import STOP_CAUSES


class Tabs:
    """The browser tabs: control, the stop line and reloads, the view."""

    def _role_text(self, client_id: int) -> str:
        if self.controller == client_id:
            return "**This tab controls the surgery.**"
        if self.controller is None:
            return "This tab is watching; no tab controls (press Take control)."
        return "This tab is watching; another tab controls the surgery."

    @guarded
    def _on_connect(self, client: Any) -> None:
        with self._lock:
            if self.controller is None:
                self.controller = client.client_id
            handle = client.gui.add_markdown(self._role_text(client.client_id), order=2)
            take = client.gui.add_button("Take control", color="gray", order=3)
            take.visible = self.controller != client.client_id
            self._role_handles[client.client_id] = (handle, take)
            self._aim_camera(client)
            # This tab's line for the stop keys and its identity across a reload.
            token = self.stopline.register(client.client_id)
            client.gui.add_html(
                self.stopline.script_html(token, self.stopline.url(self._page_host())), order=3.5
            )
        take.on_click(lambda event: self._on_take_control(event))
        client.camera.on_update(lambda camera: self._limit_zoom(client))
        self.log.event("tab", f"tab {client.client_id} connected")
        self._update_roles()
        self._rearm()

    @guarded
    def _on_disconnect(self, client: Any) -> None:
        cid = client.client_id
        with self._lock:
            self._role_handles.pop(cid, None)
            if self.trigger is not None and self.trigger.client_gone(cid):
                self._stopped_by_tab = (self.trigger, None, None)
                self.log.event("safety", f"tab {cid} (controlling) disconnected: trigger stopped")
            if self.controller == cid:
                self._gone_controller = (cid, time.monotonic())
                others = sorted(self._role_handles)
                self.controller = others[0] if others else None
        self.log.event("tab", f"tab {cid} disconnected; control: {self.controller}")
        self._update_roles()

    def _update_roles(self) -> None:
        with self._lock:
            for cid, (handle, take) in list(self._role_handles.items()):
                handle.content = self._role_text(cid)
                take.visible = self.controller != cid

    @guarded
    def _on_take_control(self, event: Any) -> None:
        with self._lock:
            if self.phase is Phase.MOVING:
                self._notify(event.client, "Not now", "The robot is moving; stop it first.")
                return
            if self.trigger is not None:
                self.trigger.stop("control_passed", f"to tab {event.client_id}")
            self.controller = event.client_id
        self.log.event("tab", f"tab {event.client_id} took control")
        self._update_roles()
        self._rearm()

    def _controls(self, event: Any) -> bool:
        """Whether the event's tab controls; tells it otherwise."""
        if event.client_id == self.controller:
            return True
        self.log.event("watching", f"tab {event.client_id} is watching: its input is ignored")
        self._notify(
            event.client,
            "Watching",
            "This tab is watching; another tab controls the surgery (or press Take control).",
        )
        return False

    def _on_page_message(self, msg: PageMessage) -> None:
        """A message from a tab's script (:mod:`dkmp.gui.stopline`), in the line's thread."""
        if msg.kind == "stop":
            trigger = self.trigger  # read once, no lock: a stop must not wait for anything
            received = time.monotonic()
            if trigger is not None:
                trigger.stop("stop_key", f"{msg.fields.get('key') or 'a key'} on a tab")
                self._stop_received = received
            delay = msg.delay_s
            self.log.event(
                "stop",
                f"stop key {msg.fields.get('key')!r} from a tab"
                + (
                    ""
                    if delay is None
                    else f"; it reached the server {delay * 1e3:.0f} ms after the press"
                )
                + ("" if trigger is not None else "; nothing to stop"),
            )
            self._say("Stopped: the robot holds where it is." if trigger else "Nothing to stop.")
            return
        if msg.kind == "hello":
            self._on_hello(msg)
        elif msg.kind == "bye":
            self.log.event("tab", f"tab {msg.client_id}: its page is closing or reloading")

    def _on_hello(self, msg: PageMessage) -> None:
        """A page loaded; the page it replaced in the same tab, if any: a reload of the
        controlling tab keeps control, and the stop its reload caused is recorded so."""
        previous = msg.fields.get("previous")
        reloaded = False
        with self._lock:
            gone = self._gone_controller
            if (
                previous is not None
                and gone is not None
                and gone[0] == previous
                and time.monotonic() - gone[1] <= RELOAD_WINDOW_S
                and msg.client_id in self._role_handles
            ):
                self._gone_controller = None
                self.controller = msg.client_id
                reloaded = True
                trigger, outcome, entry = self._stopped_by_tab
                if trigger is not None:
                    trigger.reloaded()
                if outcome is not None and outcome.stop_cause == "tab_closed":
                    self.outcome = dataclasses.replace(
                        outcome,
                        stop_cause="tab_reloaded",
                        message=outcome.message.replace(
                            STOP_CAUSES["tab_closed"], STOP_CAUSES["tab_reloaded"]
                        ),
                    )
                    if entry is not None:
                        self.log.update(entry, outcome=self.outcome.to_dict())
                    self.h_outcome.content = "**Outcome record**\n\n" + markdown_table(
                        outcome_rows(self.outcome)
                    )
        if reloaded:
            self.log.event(
                "tab",
                f"the controlling tab was reloaded (now tab {msg.client_id}): it keeps control",
            )
            self._update_roles()
            self._refresh()
            self._rearm()

    def _notify(self, client: Any, title: str, body: str) -> None:
        if client is None:
            return
        try:
            client.add_notification(title, body, auto_close_seconds=4.0, color="yellow")
        except Exception:  # noqa: BLE001 (the tab may be gone)
            pass

    @property
    def view_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Where a tab's view starts: position and target (3,), scene frame.  From the scene
        camera's direction, near enough that the cloud fills most of the view."""
        view, cloud = self.view, self.cloud
        if view is None or cloud is None:
            return None
        target = np.asarray(view.camera_target, float)
        back = np.asarray(view.camera_position, float) - target
        back /= np.linalg.norm(back)
        xyz = cloud[:, :3]
        radius = float(np.percentile(np.linalg.norm(xyz - xyz.mean(axis=0), axis=1), 98))
        distance = radius / math.tan(0.5 * float(view.fov)) / VIEW_FILL
        # Aim to the right of the scene, so it shows in the view's left part (the panel
        # covers the right of the canvas).
        right = np.cross(-back, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) > 1e-9:
            right /= np.linalg.norm(right)
            half_width = math.tan(0.5 * float(view.fov)) * VIEW_ASPECT * distance
            target = target + VIEW_SHIFT * half_width * right
        return target + distance * back, target

    def _aim_camera(self, client: Any) -> None:
        pose = self.view_pose
        if pose is None:
            return
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.fov = float(self.view.fov)
        client.camera.position = tuple(float(v) for v in pose[0])
        client.camera.look_at = tuple(float(v) for v in pose[1])

    def _set_initial_camera(self) -> None:
        """viser's own *Reset View* goes where :meth:`_aim_camera` does (not to its default,
        from which the scene is a speck)."""
        pose = self.view_pose
        if pose is None:
            return
        self.drawer.set_view(*pose)
        camera = self.server.initial_camera
        camera.up = (0.0, 0.0, 1.0)
        camera.fov = float(self.view.fov)
        camera.position = tuple(float(v) for v in pose[0])
        camera.look_at = tuple(float(v) for v in pose[1])

    @guarded
    def _on_view(self, event: Any) -> None:
        """*View from the camera*: this tab's view back to the scene camera's."""
        if event.client is not None:
            self._aim_camera(event.client)

    def _limit_zoom(self, client: Any) -> None:
        """Keep a tab's view between :data:`ZOOM_LIMITS` of the starting distance: one turn
        of the wheel must not fly into the cloud, nor out to where it is a speck.  Only once
        the tab has taken the scene's view (before, it reports the browser's default camera,
        which the app's aim is about to replace)."""
        pose = self.view_pose
        if pose is None:
            return
        try:
            position = np.asarray(client.camera.position, float)
            target = np.asarray(client.camera.look_at, float)
        except Exception:  # noqa: BLE001 (the tab is gone)
            return
        start = float(np.linalg.norm(pose[0] - pose[1]))
        if client.client_id not in self._in_view:
            if np.linalg.norm(position - pose[0]) > 1e-3 * start:
                return
            self._in_view.add(client.client_id)
        offset = position - target
        distance = float(np.linalg.norm(offset))
        low, high = ZOOM_LIMITS[0] * start, ZOOM_LIMITS[1] * start
        if distance <= 0 or low <= distance <= high:
            return
        clamped = min(max(distance, low), high)
        client.camera.position = tuple(float(v) for v in target + offset * (clamped / distance))
