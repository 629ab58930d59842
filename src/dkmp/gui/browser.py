"""Driving the surgeon's screen in a real headless browser (for its end-to-end test and the
README's screenshots).

Debian's ``chromium`` through Python Playwright (``executable_path``; Playwright's own browser
download is not needed), with a fresh profile per launch.  :class:`SurgeonPage` clicks where a
scene point is drawn: it reads the tab's camera as the browser reports it to the server
(:class:`dkmp.gui.picking.ViewCamera`) and projects the point to the canvas, so a click lands
on the pixel of that point exactly.

Needs ``playwright`` (the ``gui-test`` extra) and a Chromium executable (``chromium`` on the
``PATH`` or ``$DKMP_CHROMIUM``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.gui.picking import ViewCamera

#: The flags headless Chromium needs in a container (no GPU, no sandbox, nothing fetched).
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
VIEWPORT = {"width": 1280, "height": 800}


def find_chromium() -> str | None:
    """The Chromium executable: ``$DKMP_CHROMIUM``, else ``chromium`` or
    ``chromium-browser`` on the ``PATH``; None when there is none."""
    given = os.environ.get("DKMP_CHROMIUM")
    if given:
        return given if Path(given).exists() else None
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return None


def wait_for(predicate: Callable[[], Any], timeout: float, what: str, poll: float = 0.05) -> Any:
    """Poll ``predicate`` until it returns something truthy (an array: not None); returns it.

    Raises
    ------
    TimeoutError
        Naming ``what`` when ``timeout`` seconds pass first.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if (value is not None) if isinstance(value, np.ndarray) else bool(value):
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {timeout:.0f} s for {what}")
        time.sleep(poll)


class Browser:
    """Headless Chromium with a fresh profile (a context manager).

    Parameters
    ----------
    executable : str, optional
        Default: :func:`find_chromium`.
    viewport : dict, optional
        ``{"width": ..., "height": ...}`` in CSS pixels.
    """

    def __init__(self, executable: str | None = None, viewport: dict | None = None) -> None:
        from playwright.sync_api import sync_playwright

        path = executable or find_chromium()
        if path is None:
            raise InputError("chromium: no Chromium executable (install Debian's 'chromium')")
        self._profile = tempfile.mkdtemp(prefix="dkmp-chromium-")
        self._playwright = sync_playwright().start()
        try:
            self.context = self._playwright.chromium.launch_persistent_context(
                self._profile,
                executable_path=path,
                args=list(CHROMIUM_FLAGS),
                headless=True,
                viewport=viewport or VIEWPORT,
            )
        except Exception:
            self._playwright.stop()
            shutil.rmtree(self._profile, ignore_errors=True)
            raise

    def open(self, app: Any, timeout: float = 30.0) -> SurgeonPage:
        """A new tab on ``app``'s page; returns once the app sees it connected."""
        before = set(app.server.get_clients())
        page = self.context.new_page()
        page.goto(app.url)

        def connected() -> tuple[int] | None:
            new = set(app.server.get_clients()) - before
            return (min(new),) if new else None

        (client_id,) = wait_for(connected, timeout, "the tab to connect")
        return SurgeonPage(page, app, int(client_id))

    def close(self) -> None:
        try:
            self.context.close()
        finally:
            self._playwright.stop()
            shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SurgeonPage:
    """One tab of the surgeon's screen.

    Parameters
    ----------
    page : playwright.sync_api.Page
    app : dkmp.gui.app.SurgeonApp
    client_id : int
        The app's id of this tab.
    """

    def __init__(self, page: Any, app: Any, client_id: int) -> None:
        self.page, self.app, self.client_id = page, app, client_id
        self._canvas: dict | None = None

    @property
    def client(self) -> Any:
        return self.app.server.get_clients()[self.client_id]

    def dismiss_notices(self, wait: float = 0.0) -> int:
        """Close the notifications over the view (the software-WebGL notice swallows clicks
        in the view's top-left corner), waiting up to ``wait`` s for one to appear; returns
        how many were closed."""
        closed = 0
        notices = self.page.locator(".mantine-Notification-root button")
        if wait > 0:
            try:
                notices.first.wait_for(state="visible", timeout=wait * 1e3)
            except Exception:  # noqa: BLE001 (none came: nothing to close)
                return 0
        for button in notices.all():
            try:
                button.click(timeout=1000, force=True)
                closed += 1
            except Exception:  # noqa: BLE001 (one that closed itself meanwhile)
                pass
        if closed:
            try:  # until it has slid out of the view
                notices.first.wait_for(state="detached", timeout=5000)
            except Exception:  # noqa: BLE001
                pass
        return closed

    def camera(self, timeout: float = 20.0) -> ViewCamera:
        """The tab's camera once it shows the app's view of the current scene."""
        position, target = wait_for(lambda: self.app.view_pose, timeout, "the scene to load")

        def settled() -> ViewCamera | None:
            cam = self.client.camera
            if cam.image_height <= 0:
                return None
            if np.linalg.norm(np.asarray(cam.look_at) - target) > 1e-4:
                return None
            if np.linalg.norm(np.asarray(cam.position) - position) > 1e-4:
                return None
            return ViewCamera.of_client(cam)

        return wait_for(settled, timeout, "the tab's camera to take the scene's view")

    def pixel_of(self, point: np.ndarray) -> tuple[float, float]:
        """Where scene point (3,) is drawn, in the page's CSS pixels."""
        cam = self.camera()
        (u, v), depth = cam.project(np.asarray(point, float))
        if depth <= 0:
            raise InputError(f"point {np.round(point, 4).tolist()} is behind the camera")
        if self._canvas is None:  # fixed; asking the busy page again costs up to seconds
            self._canvas = self.page.locator("canvas").first.bounding_box()
        box = self._canvas
        return (
            box["x"] + u * box["width"] / cam.width,
            box["y"] + v * box["height"] / cam.height,
        )

    def click_point(self, point: np.ndarray) -> tuple[float, float]:
        """Click where scene point (3,) is drawn; returns the pixel clicked."""
        x, y = self.pixel_of(point)
        self.page.mouse.click(x, y)
        return x, y

    def click_pixel(self, x: float, y: float) -> None:
        self.page.mouse.click(x, y)

    def press(self, name: str, timeout: float = 30.0) -> None:
        """Click the panel's button ``name`` (exact label).

        Without Playwright's wait for the button to be "stable": under software WebGL the
        page draws a frame every second or so, and that wait takes as long (the button is
        waited for to be visible and enabled all the same)."""
        from playwright.sync_api import expect

        button = self.page.get_by_role("button", name=name, exact=True).first
        expect(button).to_be_enabled(timeout=timeout * 1e3)  # visible and enabled
        button.click(timeout=timeout * 1e3, force=True)

    def button_enabled(self, name: str) -> bool:
        return self.page.get_by_role("button", name=name, exact=True).first.is_enabled()

    def text(self) -> str:
        """The page's visible text."""
        return self.page.inner_text("body")

    def screenshot(self, path: str | os.PathLike) -> Path:
        """A PNG of the tab (written atomically)."""
        from dkmp._io import atomic_path

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path, force=True) as tmp:
            self.page.screenshot(path=str(tmp), type="png")
        return path

    def close(self) -> None:
        self.page.close()
