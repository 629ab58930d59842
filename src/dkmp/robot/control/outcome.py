"""The outcome record of one executed retraction: why it stopped, what it reached, everything
measured on the way.  Saved as JSON (``outcome.json``), plotted against the force limit, and
convertible to a :class:`dkmp.data.Demonstration` so executed retractions load like recorded
ones.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dkmp.robot.base import BASE_FRAME

if TYPE_CHECKING:
    from dkmp.data import Demonstration

#: Why a retraction stopped.  ``force_limit`` and ``extension_end`` are the normal ends.
STOP_REASONS: dict[str, str] = {
    "force_limit": "the measured force reached the safety limit",
    "extension_end": "the trajectory and the continuation beyond it ended below the limit",
    "goal_reached": "a guided run (a demonstrator's plan) reached its goal below the limit",
    "operator_stop": "the confirm was taken back or a stop was given (see 'stop_cause')",
    "not_confirmed": "the surgeon did not confirm; nothing moved",
    "refused": "the trajectory or the robot failed a check before any motion; nothing moved",
    "fault": "a fault stopped the motion (see 'fault')",
}
#: Kinds of faults, each ending in a safe hold.
FAULT_KINDS: dict[str, str] = {
    "stale_force": "the force reading stopped updating",
    "nan_force": "the force reading is not finite",
    "force_spike": "the force jumped between two control steps",
    "implausible_force": "the force exceeds what the sensor can plausibly read",
    "bad_stamp": "the force reading is stamped in the future (a sensor on another clock)",
    "frozen_force": "the force stayed identical to the last bit along the pull (frozen sensor)",
    "force_not_rising": "the force did not rise along the pull (frozen sensor, lost grasp)",
    "deviation": "the tool is too far from where it was commanded",
    "workspace": "a target or the tool left the workspace",
    "travel": "the tool went farther from the retraction's start than max_travel",
    "speed_limit": "a streamed target would move the tool faster than the speed limit",
    "joint_limit": "a joint approached its limit",
    "robot_fault": "the robot reported a fault (singularity, torque limit, ...)",
    "robot_lost": "the robot stopped answering",
    "guide_error": "the guide (a teleoperator's input, a demonstrator's plan) failed",
}


@dataclass(frozen=True, eq=False)
class Outcome:
    """One executed (or refused) retraction.  All positions in the robot base frame.

    Attributes
    ----------
    stop_reason : str
        One of :data:`STOP_REASONS`.
    fault : str or None
        One of :data:`FAULT_KINDS` when ``stop_reason == "fault"``.
    message : str
        The reason in words, with the numbers.
    force_limit_N, final_force_N : float
        The limit, and the force magnitude at the stop (N).
    distance_m : float
        Path length the measured tool travelled (m).
    duration_s : float
        Robot time from the first to the last sample (s).
    reached_end : bool
        Whether the commanded path passed the trajectory's end (and continued beyond it).
    moved : bool
        Whether anything was commanded (false for ``refused`` and ``not_confirmed``).
    wall_seconds : float
        Wall time of the motion (s); a simulated robot may run faster or slower than real time.
    trajectory : ndarray, shape (T, 3)
        The trajectory that was asked for.
    times : ndarray, shape (K,)
    positions, commanded, forces : ndarray, shape (K, 3)
        Measured tool positions, commanded targets (m) and measured forces (N) per control step.
    progress : ndarray, shape (K,)
        Commanded arc length along the (extended) path (m).
    frame : str
        The frame of the positions.
    stop_cause : str or None
        For ``operator_stop`` and ``not_confirmed``: why the confirm was taken back, one of
        :data:`dkmp.robot.control.trigger.STOP_CAUSES` (None otherwise, or not known).
    bias_N : tuple of 3 float or None
        The force sensor's bias its tare measured with the tool free and subtracts from every
        reading (N, base frame); None when it was not tared (a simulated sensor has none).
    """

    stop_reason: str
    fault: str | None
    message: str
    force_limit_N: float
    final_force_N: float
    distance_m: float
    duration_s: float
    reached_end: bool
    moved: bool
    wall_seconds: float
    trajectory: np.ndarray
    times: np.ndarray
    positions: np.ndarray
    commanded: np.ndarray
    forces: np.ndarray
    progress: np.ndarray
    frame: str = BASE_FRAME
    stop_cause: str | None = None
    bias_N: tuple[float, float, float] | None = None

    @property
    def ok(self) -> bool:
        """Ended normally (force limit, continuation end, or a guide's goal)."""
        return self.stop_reason in ("force_limit", "extension_end", "goal_reached")

    @property
    def peak_force_N(self) -> float:
        """The largest finite force magnitude read (N); a non-finite reading is a
        ``nan_force`` fault of its own and counts for nothing here."""
        magnitudes = np.linalg.norm(self.forces, axis=1) if len(self.forces) else np.zeros(0)
        finite = magnitudes[np.isfinite(magnitudes)]
        return float(finite.max()) if len(finite) else 0.0

    @property
    def control_rate_hz(self) -> float:
        """Control steps per robot-time second."""
        return (len(self.times) - 1) / self.duration_s if self.duration_s > 0 else float("nan")

    def summary(self) -> str:
        """One line: the reason, force, distance and time."""
        what = self.stop_reason + (
            f" ({self.fault})" if self.fault else f" ({self.stop_cause})" if self.stop_cause else ""
        )
        return (
            f"{what}: {self.message}; final force {self.final_force_N:.2f} N of "
            f"{self.force_limit_N} N, {self.distance_m * 1e3:.1f} mm in {self.duration_s:.2f} s"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (the arrays as lists)."""
        return {
            "format": "dkmp-outcome",
            "format_version": 1,
            "stop_reason": self.stop_reason,
            "fault": self.fault,
            "stop_cause": self.stop_cause,
            "message": self.message,
            "bias_N": None if self.bias_N is None else list(self.bias_N),
            "ok": self.ok,
            "force_limit_N": self.force_limit_N,
            "final_force_N": self.final_force_N,
            "peak_force_N": self.peak_force_N,
            "distance_m": self.distance_m,
            "duration_s": self.duration_s,
            "reached_end": self.reached_end,
            "moved": self.moved,
            "wall_seconds": self.wall_seconds,
            "frame": self.frame,
            "units": {"position": "m", "force": "N", "time": "s"},
            "trajectory": self.trajectory.tolist(),
            "times": self.times.tolist(),
            "positions": self.positions.tolist(),
            "commanded": self.commanded.tolist(),
            "forces": self.forces.tolist(),
            "progress": self.progress.tolist(),
        }

    def to_demonstration(
        self,
        landmarks: np.ndarray,
        next_class: str,
        scenario: str,
        specimen: str,
        image: np.ndarray | None = None,
        point_cloud: np.ndarray | None = None,
        extra: dict[str, Any] | None = None,
    ) -> Demonstration:
        """The executed retraction as a dataset record (time from 0, measured positions and
        forces), with this outcome's summary in ``extra["outcome"]``.  Positions and
        landmarks must be in one frame (give the landmarks in the robot base frame)."""
        from dkmp.data import Demonstration

        if len(self.times) < 2:
            raise ValueError("outcome: nothing was executed; there is no trajectory to store")
        summary = {k: v for k, v in self.to_dict().items() if not isinstance(v, list)}
        return Demonstration(
            time=self.times - self.times[0],
            positions=self.positions.copy(),
            forces=self.forces.copy(),
            landmarks=np.asarray(landmarks, float),
            next_class=next_class,
            scenario=scenario,
            specimen=specimen,
            image=np.zeros((0, 0, 3), np.uint8) if image is None else image,
            point_cloud=np.zeros((0, 6), np.float32) if point_cloud is None else point_cloud,
            extra={**(extra or {}), "outcome": summary},
        )

    def plot(self, path: str | os.PathLike, title: str = "", force: bool = False) -> None:
        """Force over time against the limit, and the path seen from above (PNG, atomic)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from dkmp._io import atomic_path

        fig, (ax_f, ax_p) = plt.subplots(1, 2, figsize=(9, 3.6), dpi=150)
        magnitude = np.linalg.norm(self.forces, axis=1)
        t = self.times - (self.times[0] if len(self.times) else 0.0)
        ax_f.plot(t, magnitude, color="#1f77b4", lw=1.5, label="measured |F|")
        ax_f.axhline(self.force_limit_N, color="#d62728", ls="--", lw=1, label="force limit")
        ax_f.set_xlabel("time (s)")
        ax_f.set_ylabel("force (N)")
        ax_f.legend(fontsize=7, loc="upper left")
        ax_f.grid(alpha=0.3)
        ax_f.set_title(self.stop_reason + (f" ({self.fault})" if self.fault else ""), fontsize=9)
        mm = 1000.0
        ax_p.plot(
            self.trajectory[:, 0] * mm,
            self.trajectory[:, 1] * mm,
            "--",
            color="0.5",
            lw=1,
            label="predicted",
        )
        if len(self.positions):
            ax_p.plot(
                self.positions[:, 0] * mm,
                self.positions[:, 1] * mm,
                color="#2ca02c",
                lw=1.5,
                label="executed",
            )
            ax_p.plot(*(self.positions[0, :2] * mm), "ko", ms=3)
        ax_p.set_xlabel(f"x ({self.frame} frame, mm)")
        ax_p.set_ylabel(f"y ({self.frame} frame, mm)")
        ax_p.set_aspect("equal", adjustable="datalim")
        ax_p.legend(fontsize=7)
        ax_p.grid(alpha=0.3)
        if title:
            fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        with atomic_path(path, force=force) as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
