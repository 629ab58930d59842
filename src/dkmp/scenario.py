"""Scenarios and their safety limits: the one place the paper's force limits are defined.

The paper (Sec. III.E) adds a safety force limit to the robot's controller, "4 N for the
phantom surgeries and 2.5 N for the ex vivo surgeries", determined in its reference [24]
(Birkhold et al., arXiv:2409.03535) from the recorded retraction forces.  These limits belong
to the scenario (what is being operated on), not to a tissue model: a real-robot run reads them
from here and needs nothing from :mod:`dkmp.sim`.

The executor's other limits (speed, workspace, fault thresholds) are in :class:`SafetyConfig`.
This module knows nothing of numpy arrays, torch, MuJoCo or files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dkmp.errors import InputError

#: The two scenarios of the paper, in the order of its tables.
SCENARIOS: tuple[str, ...] = ("phantom", "ex-vivo")

#: Safety force limits in newtons (paper, Sec. III.E).
FORCE_LIMITS: dict[str, float] = {"phantom": 4.0, "ex-vivo": 2.5}

#: What a configuration for a real arm may not exceed, whatever it says: the tool's
#: speed (m/s), its travel from where the retraction started (m), the continuation along the
#: retraction vector (m).  A slow pull of soft tissue needs far less; these bound a mistake.
REAL_ROBOT_CAPS: dict[str, float] = {
    "max_speed": 0.05,
    "max_travel": 0.15,
    "max_extra_distance": 0.05,
}


def check_scenario(scenario: str) -> str:
    """Return ``scenario`` unchanged; raise :class:`InputError` unless it is known."""
    if scenario not in SCENARIOS:
        raise InputError(f"scenario: expected one of {', '.join(SCENARIOS)}, got {scenario!r}")
    return scenario


def force_limit(scenario: str) -> float:
    """The safety force limit (N) of ``scenario``."""
    return FORCE_LIMITS[check_scenario(scenario)]


@dataclass(frozen=True)
class SafetyConfig:
    """The limits a retraction is executed under, for one scenario (robot base frame, SI units).

    Force limit from the paper (Sec. III.E); the rest are this implementation's choices for a
    slow, tension-building retraction of soft tissue, each a plain number to change for a lab's
    own setup.

    Attributes
    ----------
    force_limit : float
        Safety force limit (N): the retraction stops when the measured wrist force reaches it.
    approach_fraction : float
        Above this fraction of the limit the executor slows down in proportion to the force
        still left below it, so it stops within one control step of the limit instead of
        overshooting it.
    min_speed_fraction : float
        Slowest speed near the limit, as a fraction of ``max_speed`` (so the limit is reached).
    max_speed : float
        Largest tool speed (m/s) of the time law.
    max_acceleration : float
        Largest tool acceleration (m/s²) of the time law.
    max_extra_distance : float
        How far (m) the executor continues along the retraction vector when the trajectory's
        end is reached below the force limit (paper Sec. III.E), before stopping anyway.
    max_deviation : float
        Largest distance (m) between the commanded and the measured tool position.
    max_start_offset : float
        Largest distance (m) between the trajectory's first point and the tool at the start.
    max_shift : float
        Largest distance (m) between where a prediction starts (the clicked grasp, taken to
        the base frame) and the tool that will run it: the prediction is moved to start at the
        tool, and a larger move means a wrong grasp click or a wrong calibration (refused).
    workspace_min, workspace_max : tuple of 3 float
        Box (m) in the robot base frame that commands and measurements must stay in; ``None``
        entries mean "no bound" (a real setup should always give one).
    stale_after : float
        A force reading older than this (s) is stale: a fault (so is one whose stamp does not
        advance from one control period to the next).
    stamp_tolerance : float
        A force reading stamped more than this (s) after the robot's clock is a fault: the
        sensor stamps with another clock, or it is broken (a stamp in the future would pass
        every staleness test).
    max_travel : float or None
        Largest distance (m) of the tool from where the retraction started; beyond it the arm
        holds (a runaway continuation, a wrong frame).  Required on a real arm.
    rise_after, min_rise : float or None
        After ``rise_after`` (m) of commanded path the force along the pull (against the
        motion) must have risen by ``min_rise`` (N) from its value at the start, else the arm
        holds: a frozen sensor, a lost grasp, a force in the wrong frame.  ``None`` switches
        the check off (the simulated demonstrators' own pulls, whose first centimetres may be
        slack, are not retractions of the assistance).
    frozen_after : float or None
        A force vector that stays identical to the last bit over this much commanded path (m)
        while its stamps advance is a frozen sensor, a fault.  A real wrist sensor's noise and
        the arm's estimate change the last bits every sample, and along a pull the force
        changes too (in the simulated demonstrations by at least 0.23 N over the first 15 mm,
        docs/robot.md), so 2 mm of bit-identical readings is no sensor at work.  This catches
        a value that freezes mid-pull, which the rise check (checked once, at ``rise_after``)
        cannot.  ``None`` switches it
        off (a sensor that quantizes coarsely, e.g. a bare ADC at rest).
    max_bias : float
        Largest sensor bias (N) a tare may find with the tool free (the tool's weight and the
        sensor's drift); more refuses to start (a broken or mis-mounted sensor).
    max_disagreement : float
        On a real arm with an external wrist sensor: largest difference (N) between the sensor
        and the arm's own estimate of the external force (a second channel); more is a fault.
    max_force_step : float
        Largest change (N) of the force between two control steps; more is a spike (a sensor
        glitch or a collision), a fault.
    max_force : float
        Readings above this (N) are implausible for the sensor: a fault (not a limit stop).
    """

    force_limit: float
    approach_fraction: float = 0.8
    min_speed_fraction: float = 0.1
    max_speed: float = 0.025
    max_acceleration: float = 0.1
    max_extra_distance: float = 0.03
    max_deviation: float = 0.005
    max_start_offset: float = 0.005
    max_shift: float = 0.02
    workspace_min: tuple[float | None, float | None, float | None] = (None, None, None)
    workspace_max: tuple[float | None, float | None, float | None] = (None, None, None)
    stale_after: float = 0.05
    max_force_step: float = 1.0
    max_force: float = 50.0
    stamp_tolerance: float = 0.005
    max_travel: float | None = None
    rise_after: float | None = 0.015
    min_rise: float = 0.1
    frozen_after: float | None = 0.002
    max_bias: float = 10.0
    max_disagreement: float = 5.0

    def __post_init__(self) -> None:
        from dkmp._validate import check_real

        check_real("force_limit", self.force_limit, 0.0, 100.0, low_inclusive=False)
        check_real("approach_fraction", self.approach_fraction, 0.0, 1.0, low_inclusive=False)
        check_real("min_speed_fraction", self.min_speed_fraction, 0.0, 1.0, low_inclusive=False)
        for name, high in (
            ("max_speed", 0.5),
            ("max_acceleration", 5.0),
            ("max_extra_distance", 0.5),
            ("max_deviation", 0.1),
            ("max_start_offset", 0.1),
            ("max_shift", 0.1),
            ("stale_after", 10.0),
            ("max_force_step", 1000.0),
            ("stamp_tolerance", 1.0),
            ("min_rise", 10.0),
            ("max_bias", 100.0),
            ("max_disagreement", 100.0),
        ):
            check_real(name, getattr(self, name), 0.0, high, low_inclusive=False)
        for name in ("max_travel", "rise_after", "frozen_after"):
            if getattr(self, name) is not None:
                check_real(name, getattr(self, name), 0.0, 1.0, low_inclusive=False)
        check_real("max_force", self.max_force, self.force_limit, 1e4, low_inclusive=False)
        for name in ("workspace_min", "workspace_max"):
            bounds = getattr(self, name)
            if len(bounds) != 3 or not all(b is None or math.isfinite(b) for b in bounds):
                raise InputError(f"{name}: expected three finite numbers or None, got {bounds!r}")
        for lo, hi in zip(self.workspace_min, self.workspace_max):
            if lo is not None and hi is not None and not lo < hi:
                raise InputError(
                    f"workspace: expected workspace_min < workspace_max, got "
                    f"{self.workspace_min} and {self.workspace_max}"
                )

    def check_real_robot(self) -> None:
        """Raise :class:`InputError` unless this configuration may drive a real arm: a
        workspace box bounded on every side, a largest travel, and nothing beyond
        :data:`REAL_ROBOT_CAPS` (no configuration can raise them)."""
        unbounded = [
            f"{side}[{axis}]"
            for side in ("workspace_min", "workspace_max")
            for axis, v in zip("xyz", getattr(self, side))
            if v is None
        ]
        if unbounded:
            raise InputError(
                f"safety: a real arm needs a workspace box bounded on every side; "
                f"{', '.join(unbounded)} is not set"
            )
        if self.max_travel is None:
            raise InputError(
                "safety: a real arm needs max_travel, the largest distance of the tool from "
                f"where the retraction starts (at most {REAL_ROBOT_CAPS['max_travel']} m)"
            )
        for name, cap in REAL_ROBOT_CAPS.items():
            value = getattr(self, name)
            if value > cap:
                raise InputError(f"safety: {name} = {value} exceeds the real-arm cap {cap}")
        if self.rise_after is None:
            raise InputError("safety: a real arm needs the force-rise check (rise_after)")
        if self.frozen_after is None:
            raise InputError("safety: a real arm needs the frozen-sensor check (frozen_after)")

    def in_workspace(self, point: tuple[float, float, float]) -> bool:
        """Whether a point (base frame, m) lies inside the workspace box."""
        for v, lo, hi in zip(point, self.workspace_min, self.workspace_max):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                return False
        return True


def safety_config(scenario: str, **overrides: object) -> SafetyConfig:
    """The :class:`SafetyConfig` of ``scenario`` with its paper force limit, plus overrides
    (e.g. the workspace box of a setup)."""
    return SafetyConfig(force_limit=force_limit(scenario), **overrides)
