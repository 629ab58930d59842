"""The log of a surgery on the surgeon's screen: landmarks, predictions, outcomes and times of
every retraction, saved after every change (atomic JSON) and read back.

File format ``dkmp-surgery-log`` version 1, one JSON object::

    {"format": "dkmp-surgery-log", "format_version": 1,
     "started": "2025-01-01T12:00:00+00:00", "source": {...}, "model": {...},
     "retractions": [{"step": 0, "landmarks": {"start": [x, y, z], ...},
                      "picking_seconds": 31.2, "clicks": 6, "prediction": {...},
                      "outcome": {...} or null, "cut": {...} or null,
                      "proposal": {...} or null, "corrections": 1 or null, ...}, ...],
     "events": [{"seconds": 12.5, "kind": "validation", "message": "..."}, ...]}

With the pre-fill (``dkmp gui --propose``) each retraction's ``proposal`` says which landmarks
were ``prefilled`` from the landmark proposal, which were ``left_open`` for the surgeon, which
were ``corrected`` and how many ``corrections`` (re-picks or moves of a proposed landmark) the
surgeon made, with each landmark's proposed position, confidence, source and reason
(:meth:`dkmp.gui.state.LandmarkSet.proposal_summary`); the events ``proposal`` and
``correction`` note them as they happen.  Without it both fields are null.

Positions are metres in the scene frame, except ``outcome`` (:meth:`Outcome.to_dict`), which is
in the robot's base frame as the executor measured it.  Numbers that are not finite are
written as ``null`` (strict JSON).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES

LOG_FORMAT = "dkmp-surgery-log"
LOG_VERSION = 1
#: A log larger than this is not read (a surgery of a hundred retractions is a few tens of MB).
MAX_LOG_BYTES = 256 << 20


def jsonable(value: Any) -> Any:
    """``value`` with arrays as lists and non-finite floats as None (strict JSON)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


class SurgeryLog:
    """The log of one surgery, written to ``path`` after every change.

    Parameters
    ----------
    path : path-like or None
        Where to save; None keeps it in memory only.
    source : dict
        What is operated on (live simulation: scenario, seed, steps; or a recorded scene).
    model : dict
        The model used (path and training summary), or its load error.
    """

    def __init__(self, path: str | os.PathLike | None, source: dict, model: dict) -> None:
        self.path = None if path is None else Path(path)
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self.data: dict[str, Any] = {
            "format": LOG_FORMAT,
            "format_version": LOG_VERSION,
            "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "source": jsonable(source),
            "model": jsonable(model),
            "retractions": [],
            "events": [],
        }

    @property
    def retractions(self) -> list[dict[str, Any]]:
        return self.data["retractions"]

    def set_model(self, model: dict) -> None:
        with self._lock:
            self.data["model"] = jsonable(model)
        self.save()

    def event(self, kind: str, message: str) -> None:
        """Note something that happened (a refused click, a disconnection...)."""
        with self._lock:
            self.data["events"].append(
                {
                    "seconds": round(time.monotonic() - self._t0, 3),
                    "kind": str(kind),
                    "message": str(message),
                }
            )
        self.save()

    def add_retraction(self, entry: dict[str, Any]) -> int:
        """Append a retraction's record; returns its index (for :meth:`update`)."""
        with self._lock:
            self.retractions.append(jsonable(entry))
            index = len(self.retractions) - 1
        self.save()
        return index

    def update(self, index: int, **fields: Any) -> None:
        """Add or replace fields of retraction ``index`` (its outcome, the cut...)."""
        with self._lock:
            if not 0 <= index < len(self.retractions):
                raise InputError(f"index: no retraction {index} in the log")
            self.retractions[index].update(jsonable(fields))
        self.save()

    def save(self) -> None:
        """Write the log atomically (temporary file, then rename); no-op without a path."""
        if self.path is None:
            return
        from dkmp._io import write_text

        with self._lock:
            text = json.dumps(self.data, indent=1, allow_nan=False) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_text(self.path, text, force=True)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SurgeryLog:
        """Read a saved log back (see :func:`read_log`); saving it again writes to ``path``."""
        data = read_log(path)
        log = cls(None, data["source"], data["model"])
        log.data = data
        log.path = Path(path)
        return log

    def summary(self) -> str:
        """One line per retraction: step, picking time, prediction time, stop reason."""
        lines = []
        for k, r in enumerate(self.retractions):
            outcome = r.get("outcome") or {}
            picking = r.get("picking_seconds")
            predict = (r.get("prediction") or {}).get("predict_ms")
            proposal = r.get("proposal") or {}
            proposed = (
                f" ({len(proposal.get('prefilled', []))} proposed, "
                f"{r.get('corrections') or 0} corrected)"
                if proposal
                else ""
            )
            lines.append(
                f"retraction {k + 1} (step {r.get('step')}): landmarks in "
                f"{'?' if picking is None else f'{picking:.1f}'} s{proposed}, prediction "
                f"{'?' if predict is None else f'{predict:.2f}'} ms, "
                f"{outcome.get('stop_reason', 'not executed')}"
            )
        return "\n".join(lines) or "no retraction"


def read_log(path: str | os.PathLike) -> dict[str, Any]:
    """Read and check a surgery log written by :class:`SurgeryLog`.

    Raises
    ------
    InputError
        Naming the file: unreadable, too large, not JSON, another format or version, or a
        retraction without its landmarks.
    """
    where = str(path)
    try:
        size = os.path.getsize(path)
        if size > MAX_LOG_BYTES:
            raise InputError(f"{where}: larger than {MAX_LOG_BYTES >> 20} MiB; not a surgery log")
        with open(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"))
    except OSError as exc:
        raise InputError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise InputError(f"{where}: not a JSON surgery log ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != LOG_FORMAT:
        raise InputError(f"{where}: not a {LOG_FORMAT} file")
    if data.get("format_version") != LOG_VERSION:
        raise InputError(
            f"{where}: {LOG_FORMAT} version {data.get('format_version')!r}; this dkmp reads "
            f"version {LOG_VERSION}"
        )
    for key, kind in (("retractions", list), ("events", list), ("source", dict)):
        if not isinstance(data.get(key), kind):
            raise InputError(f"{where}: '{key}' is missing or not a {kind.__name__}")
    for k, r in enumerate(data["retractions"]):
        marks = r.get("landmarks") if isinstance(r, dict) else None
        if not isinstance(marks, dict) or set(marks) != set(LANDMARK_NAMES):
            raise InputError(
                f"{where}: retraction {k}: expected landmarks {', '.join(LANDMARK_NAMES)}"
            )
    return data


def outcome_from_dict(record: dict[str, Any]):
    """The :class:`dkmp.robot.control.outcome.Outcome` of a logged retraction (``outcome``
    field), e.g. to plot its force profile again.

    Raises
    ------
    InputError
        A field is missing or has the wrong shape.
    """
    from dkmp.robot.control.outcome import Outcome

    def array(name: str, cols: int | None) -> np.ndarray:
        try:
            a = np.array(record[name], dtype=float)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"outcome: '{name}' is missing or not numbers") from None
        a = a.reshape(-1, cols) if cols else a.reshape(-1)
        return a

    def number(name: str) -> float:
        value = record.get(name)
        return float("nan") if value is None else float(value)

    try:
        return Outcome(
            stop_reason=str(record["stop_reason"]),
            fault=record.get("fault"),
            message=str(record["message"]),
            force_limit_N=number("force_limit_N"),
            final_force_N=number("final_force_N"),
            distance_m=number("distance_m"),
            duration_s=number("duration_s"),
            reached_end=bool(record["reached_end"]),
            moved=bool(record["moved"]),
            wall_seconds=number("wall_seconds"),
            trajectory=array("trajectory", 3),
            times=array("times", None),
            positions=array("positions", 3),
            commanded=array("commanded", 3),
            forces=array("forces", 3),
            progress=array("progress", None),
            frame=str(record.get("frame", "base")),
            stop_cause=record.get("stop_cause"),
        )
    except KeyError as exc:
        raise InputError(f"outcome: field {exc} is missing") from None
