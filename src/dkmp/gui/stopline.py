"""A line from each tab to the server that does not go through the page's 3-D machinery: the
stop keys, and which tab is which across a reload.

Every tab of the surgeon's screen gets a small script (:meth:`StopLine.script_html`, placed
in its own panel) that

* sends a stop the moment **Space** or **Esc** is pressed anywhere on the page (outside a text
  field), by ``navigator.sendBeacon`` to an HTTP endpoint of its own
  (:class:`StopLine`, a thread serving ``POST /stop``): the server stops the trigger in that
  thread, without waiting for viser's message queue or callback pool;
* says hello when it loads (``POST /hello``) with the token of the page it replaced in the
  same tab (``sessionStorage`` survives a reload, not a new tab) and the browser's own word
  for how the page was loaded (``reload``, ``navigate``): a reloaded controlling tab keeps
  control, and a retraction its reload stopped is recorded as ``tab_reloaded``, not closed;
* says goodbye when the page is hidden for good (``POST /bye``).

The script runs on the page's main thread like any key handler: while the browser is busy
drawing (software WebGL takes up to a second a frame) a key press waits for it, as a click
does.  What the line takes out of the path is everything after the event: the stop acts on
the server within one control period of reaching it.  Each message carries the time the key
event was made (the browser's clock; on loopback the same as the server's), so the log
states both delays.

A request is accepted only with a token the server made for one of its tabs and, when the
browser sends one, an ``Origin`` that is the page's own: another web page open in the same
browser cannot stop — nor, as there is nothing else here, do anything.
"""

from __future__ import annotations

import json
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from dkmp.errors import InputError

#: What a message body may be at most (bytes): a token, a cause and two numbers.
MAX_BODY = 2048
#: The stop causes a tab's script may send (a subset of :data:`STOP_CAUSES`).
PAGE_STOP_CAUSES = ("stop_key",)


@dataclass(frozen=True)
class PageMessage:
    """One message from a tab's script.

    Attributes
    ----------
    kind : str
        ``stop``, ``hello`` or ``bye``.
    client_id : int
        The viser client (tab) whose token it carried.
    received : float
        ``time.time()`` when the server read it (s).
    event_time : float or None
        When the browser made the key event (its ``performance.timeOrigin + timeStamp``, s
        since the epoch), for a stop.
    fields : dict
        The rest: ``cause`` and ``key`` of a stop; ``previous`` (client id of the page this
        one replaced in the same tab, or None) and ``navigation`` of a hello.
    """

    kind: str
    client_id: int
    received: float
    event_time: float | None
    fields: dict[str, Any]

    @property
    def delay_s(self) -> float | None:
        """From the key event to the server (s), when the browser said when it was."""
        return None if self.event_time is None else self.received - self.event_time


class StopLine:
    """The HTTP endpoint of the tabs' scripts (module docstring).

    Parameters
    ----------
    on_message : callable
        Called with each accepted :class:`PageMessage`, in the endpoint's thread (a stop must
        be acted on there, at once).
    host : str
        Address to serve on: the page's own host.
    """

    def __init__(self, on_message: Callable[[PageMessage], None], host: str = "127.0.0.1") -> None:
        self._on_message = on_message
        self._tokens: dict[str, int] = {}
        self._lock = threading.Lock()
        self.page_origins: set[str] = set()
        line = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (the stdlib's name)
                status = line._handle(self)
                self.send_response(status)
                origin = self.headers.get("Origin")
                if origin and origin in line.page_origins:
                    self.send_header("Access-Control-Allow-Origin", origin)
                self.send_header("Content-Length", "0")
                self.end_headers()

            def log_message(self, *args: object) -> None:  # the terminal stays quiet
                return

        try:
            self._server = ThreadingHTTPServer((host, 0), Handler)
        except OSError as exc:
            raise InputError(f"gui: cannot serve the stop line on {host} ({exc})") from None
        self._server.daemon_threads = True
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="dkmp-gui-stopline", daemon=True
        )
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self._server.server_address[1])

    def url(self, page_host: str) -> str:
        """The endpoint as the page reaches it (``page_host``: the host the page was loaded
        from, so that a page served beyond loopback reaches it too)."""
        host = f"[{page_host}]" if ":" in page_host else page_host
        return f"http://{host}:{self.port}"

    def register(self, client_id: int) -> str:
        """A new token for tab ``client_id`` (its script sends it with every message; it is
        kept after the tab goes, so that the page reloaded in its place can name it)."""
        token = secrets.token_urlsafe(16)
        with self._lock:
            self._tokens[token] = int(client_id)
        return token

    def client_of(self, token: object) -> int | None:
        with self._lock:
            return self._tokens.get(token) if isinstance(token, str) else None

    def _handle(self, request: BaseHTTPRequestHandler) -> int:
        received = time.time()
        kind = request.path.strip("/")
        if kind not in ("stop", "hello", "bye"):
            return 404
        origin = request.headers.get("Origin")
        if origin is not None and origin not in self.page_origins:
            return 403
        try:
            length = int(request.headers.get("Content-Length") or 0)
        except ValueError:
            return 400
        if not 0 < length <= MAX_BODY:
            return 400
        try:
            body = json.loads(request.rfile.read(length))
        except ValueError:
            return 400
        if not isinstance(body, dict):
            return 400
        client = self.client_of(body.get("token"))
        if client is None:
            return 403
        fields: dict[str, Any] = {}
        event_time = None
        if kind == "stop":
            cause = body.get("cause")
            if cause not in PAGE_STOP_CAUSES:
                return 400
            fields = {"cause": cause, "key": str(body.get("key", ""))[:20]}
            at = body.get("at")
            if isinstance(at, int | float) and at > 0:
                event_time = float(at) / 1e3
        elif kind == "hello":
            previous = self.client_of(body.get("previous"))
            fields = {"previous": previous, "navigation": str(body.get("navigation", ""))[:20]}
        self._on_message(PageMessage(kind, client, received, event_time, fields))
        return 204

    def script_html(self, token: str, url: str) -> str:
        """The tab's script, as an HTML element for its panel (the page runs an inline
        handler of an element it inserts; a ``<script>`` it would not)."""
        code = _SCRIPT.replace("__TOKEN__", token).replace("__URL__", url)
        code = " ".join(line.strip() for line in code.splitlines() if line.strip())
        return f'<img alt="" src="data:image/gif;base64," style="display:none" onerror="{code}">'

    def close(self) -> None:
        if self._thread.is_alive():
            self._server.shutdown()
            self._server.server_close()
            self._thread.join(timeout=2)


# The tab's script.  No double quotes (it sits in an HTML attribute); one set of listeners
# per page, whatever re-renders the element; the token is the latest one the server gave.
_SCRIPT = """
(function () {
  var w = window, token = '__TOKEN__', url = '__URL__';
  if (w.__dkmpLine && w.__dkmpLine.token === token) { return; }
  var first = !w.__dkmpLine;
  var send = function (path, body) {
    body.token = w.__dkmpLine.token;
    try { navigator.sendBeacon(w.__dkmpLine.url + path, JSON.stringify(body)); } catch (e) {}
  };
  w.__dkmpLine = {token: token, url: url, send: send};
  if (first) {
    w.addEventListener('keydown', function (e) {
      if (e.repeat || (e.code !== 'Space' && e.key !== 'Escape')) { return; }
      var tag = (e.target && e.target.tagName) || '';
      if (tag === 'INPUT' || tag === 'TEXTAREA' || tag === 'SELECT') { return; }
      e.preventDefault(); e.stopPropagation();
      w.__dkmpLine.send('/stop', {cause: 'stop_key', key: e.key,
        at: performance.timeOrigin + e.timeStamp});
    }, true);
    w.addEventListener('pagehide', function () { w.__dkmpLine.send('/bye', {}); });
  }
  var previous = null;
  try { previous = sessionStorage.getItem('dkmp-tab'); sessionStorage.setItem('dkmp-tab', token); }
  catch (e) {}
  var nav = ((performance.getEntriesByType('navigation') || [])[0] || {}).type || '';
  send('/hello', {previous: previous, navigation: nav});
})();
"""
