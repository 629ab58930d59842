"""What the parts of the surgeon's screen share: its phases, its settings, and the guard that keeps
a callback's error on the page instead of in viser's thread."""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from typing import Any

from dkmp.errors import DkmpError

#: Largest cloud drawn (and picked from); larger clouds are subsampled with a fixed seed.
DEFAULT_MAX_POINTS = 200_000
#: The live view refreshes the robot's motion this often (Hz, wall clock).
MOTION_RATE_HZ = 10.0
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
#: The cloud's radius fills this fraction of half the view's height at the start ...
VIEW_FILL = 0.7
#: ... seen through a canvas of about this aspect, shifted left by this fraction of its width.
VIEW_ASPECT = 1.6
VIEW_SHIFT = 0.3
#: The view may zoom in to this fraction of its starting distance, and out to this multiple.
ZOOM_LIMITS = (0.25, 4.0)
#: Simulated time the held arm and tissue settle before a retry is observed (s).
RETRY_SETTLE_S = 0.5
#: A tab that comes back within this long after the controlling one went (s), naming it as
#: the page it replaced, is that tab reloaded: it keeps control.
RELOAD_WINDOW_S = 60.0


class Phase(enum.Enum):
    LOADING = "loading the scene"
    PICKING = "picking landmarks"
    PLANNED = "prediction shown"
    MOVING = "the robot is retracting"
    EXECUTED = "retraction done"
    CUTTING = "cutting and preparing the next step"
    DONE = "the surgery is over"
    FAILED = "the scene failed to load"


def message_of(exc: BaseException) -> str:
    if isinstance(exc, DkmpError):
        return exc.cli_message()
    return f"{type(exc).__name__}: {exc}"


def guarded(method: Callable) -> Callable:
    """Run a callback so that nothing it raises escapes into viser (or the worker): the
    error is shown on the page and written to stderr."""

    @functools.wraps(method)
    def run(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # noqa: BLE001 (bad input must never crash the server)
            self._report_error(method.__name__, exc)
            return None

    return run
