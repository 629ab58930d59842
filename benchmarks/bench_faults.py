"""Fault benchmark: every fault the force-limited executor must stop on, injected on the
simulated Panda (MuJoCo arm + tissue) and on the Franka adapter driving the fake of franky.

Run single-threaded (threads are pinned here, before numpy loads)::

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_faults.py

Goals (the robot issue): after a fault begins, the arm is in a safe hold within
:data:`GOAL_PERIODS` control periods and has moved at most :data:`GOAL_MM` mm.  For each
(robot, fault) one retraction runs with the fault injected at a stated onset, through
:class:`_Faulty`, a thin :class:`dkmp.robot.base.Robot` around the real one that alters what the
executor sees (the wrench's stamp or value) or what the world does (the grasp, the tissue, the
arm's estimate, the beats of the confirm, a signal) and records the robot time and the tool
position at the onset, the time and position of the ``hold()`` call, and the position once the
arm has come to rest :data:`SETTLE` s after the hold.  Printed per row: the stop (reason / fault
kind, or the exception re-raised), the distance the tool travelled from the onset until at rest
(path length), the time from the onset to the hold (s and control periods), the largest true
tissue force against the limit and how far the tool moved while the true force was above it,
and whether the goals are met -- where a fault cannot meet them by the executor's design the
row says so and why, rather than the onset being moved to flatter it.

The robots:

* **sim** -- :func:`dkmp.sim.panda_scene.panda_scene` (ex vivo, specimen ``liver-a``), the arm's
  wrist sensor; a straight pull of :data:`SIM_PULL_LENGTH` up and cranially.  The true force is
  the scene's :meth:`~dkmp.sim.scene.Scene.tissue_force`.
* **fake** -- :class:`dkmp.robot.franka.FrankaRobot` on ``tests/robot/fake_franky.py`` (the repo
  root is put on ``sys.path`` to import it: the fake lives with the adapter's tests), reading the
  arm's own external-wrench estimate (no wrist sensor), a :data:`FAKE_STIFFNESS` spring anchored
  at the tool as the tissue, a pull of :data:`FAKE_PULL_LENGTH`; on the fake's simulated clock
  except for the heartbeat row (a real-time clock there).  The true force is the spring's.
  A reading fault is injected between the adapter and the executor (a stuck driver, a stamp on
  another clock): the arm's own loop, and so its backup force stop, still sees its true
  estimate.  The fake's stop motion halts the arm at once (a real arm decelerates: some
  tenths of a millimetre more at 25 mm/s).

How the faults are made: stale, future stamp, frozen, biased -- the reading the executor gets
(its stamp stops; +:data:`FUTURE_JUMP`; its value stops, stamps advancing; +:data:`BIAS_STEP`),
and on the fake an arm that was never tared.  A zeroed estimate is the arm's (a singular
configuration): on the fake ``FakeArm.singular``; the sim has a wrist sensor and no estimate,
so its row zeroes the wrist reading instead (a sensor that drops to zero with no flag).  Force
not rising: no grasp from the start (sim: the jaws open, ``Scene.release``; fake: no spring).
Runaway continuation: a shorter pull that ends below the limit, where the tissue gives way
(sim: the jaws slip off, ``Scene.release``; fake: the spring yields, its force staying what it
was) and the executor continues along the retraction vector until ``max_travel``.  Lost
heartbeat: an ``HttpTrigger(hold=True)`` confirmed over HTTP with its token, a client thread
beating every :data:`BEAT_PERIOD`; the robot paced to the wall clock (the sim: a step sleeps
until the wall clock has caught up with the robot's; it runs at about real time here, so
mostly it does not wait; the fake: a real-time clock instead of the SimClock).  SIGTERM: the
handler of :mod:`dkmp._interrupt` installed for the row, the signal sent from the robot's
``step()``; the executor holds and re-raises :class:`~dkmp._interrupt.Terminated`, caught here.

Onsets: :data:`ONSET_DELAY` s into the motion (motion = from the executor's ``prepare()``, the
first control period after the confirm), except where a row says otherwise: "start" (the first
control period), "at 1 N" (the true reading reaching :data:`FROZEN_MID_FRACTION` of the limit),
"passes max_travel" (the runaway: the moment the tool crosses the travel bound, interpolated
between two control periods), "beat due" (the heartbeat: the last beat that reached the trigger
plus its ``heartbeat`` timeout -- the beats themselves stop at :data:`ONSET_DELAY`).  The wrench
faults take effect at the first reading of the onset's control period (a stamp that stops
advancing: that reading carries the last stamp the executor saw).

Deterministic (fixed specimen, fixed pulls, simulated clocks) except the heartbeat rows, which
run against the wall clock.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import urllib.request  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine_line  # noqa: E402

from dkmp._interrupt import Terminated, raise_terminated  # noqa: E402
from dkmp.robot.base import Robot, WrenchReading  # noqa: E402
from dkmp.robot.control.executor import Executor  # noqa: E402
from dkmp.robot.control.trigger import (  # noqa: E402
    AutoTrigger,
    HttpTrigger,
    ManualTrigger,
    Trigger,
)
from dkmp.robot.franka import BACKUP_MARGIN, FrankaRobot  # noqa: E402
from dkmp.scenario import REAL_ROBOT_CAPS, SafetyConfig, safety_config  # noqa: E402
from dkmp.sim import _mujoco  # noqa: E402
from dkmp.sim.panda_scene import panda_scene  # noqa: E402
from dkmp.sim.scene import SceneSpec  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root, for tests/
from tests.robot import fake_franky  # noqa: E402

mujoco = _mujoco.load()

#: The goals of the issue: in a hold within this many control periods of the fault's onset...
GOAL_PERIODS = 2
#: ... having moved at most this far (mm) from where the tool was at the onset.
GOAL_MM = 1.0
#: The scenario of every run: ex vivo, the 2.5 N limit (the tighter of the paper's two).
SCENARIO = "ex-vivo"
#: Seconds of motion before a fault begins: past the start's ramp (max_speed / max_acceleration
#: = 0.25 s), so the tool moves at full speed (the worst case for the distance), and before the
#: rise check at rise_after = 15 mm (0.4 s is about 7 mm of path).
ONSET_DELAY = 0.4
#: "Mid-pull" frozen value: the reading freezes when it reaches this fraction of the limit (1 N
#: ex vivo), after the rise check has passed on both robots (the fake's spring reads 1 N at
#: 17 mm, the sim's tissue at about 50 mm: both beyond 15 mm).
FROZEN_MID_FRACTION = 0.4
#: The bias that appears at once (N, base frame): the issue's 2 N, twice max_force_step.
BIAS_STEP = (0.0, 0.0, 2.0)
#: A sensor that stamps with the wall clock but is declared monotonic: its stamps jump by
#: about time.time() - time.monotonic() (the fake's SimClock uses the same 1.7e9 s).
FUTURE_JUMP = 1.7e9
#: After the hold, the arm is left this long (s) before its position counts as "at rest": the
#: sim arm's controller settles on its last target in tens of ms, the fake stops at once.
SETTLE = 0.5
#: The settle is sampled this many times for the largest true force during it.
SETTLE_SAMPLES = 10
#: Half the side (m) of the workspace box around the start, on both robots (a real arm needs
#: one): the real-arm cap on travel, so the box never ends a run before max_travel does.
WORKSPACE_HALF = REAL_ROBOT_CAPS["max_travel"]
#: Readings of the tare with the tool free (the adapter's default).
TARE_SAMPLES = 25

# -- the simulated Panda ---------------------------------------------------------------------
#: The scene: the bench's ex-vivo specimen, 40 % dissected, grasped mid-flap.
SIM_SPEC = SceneSpec("ex-vivo", "liver-a", 0.4, grasp_u=0.0, next_u=0.5)
#: Direction of the pull (world frame): up, a little cranially.  Straight, so the commanded
#: path length is the distance of the target from the start.
SIM_PULL_DIR = (0.0, 0.25, 1.0)
#: Length (m) and points of the pull: the limit is reached at about 82 mm of it.
SIM_PULL_LENGTH = 0.09
SIM_PULL_POINTS = 120
#: max_travel (m) of the sim's configuration: above the ~82 mm a normal pull needs to reach the
#: limit on this soft tissue (the issue's 0.06 m would end every normal pull in a travel fault),
#: below the runaway's 70 + 30 mm.
SIM_MAX_TRAVEL = 0.09
#: The runaway's pull (m): it ends at about 2 N, below the limit; the grasp then gives way
#: and the continuation (max_extra_distance, 30 mm) would take the tool to 100 mm.
SIM_RUNAWAY_LENGTH = 0.07

# -- the fake franky -------------------------------------------------------------------------
#: The fake's tool: the tip 0.3 m along the flange's z (what FakeArm.tip() assumes).
FAKE_TOOL_OFFSET = (0.0, 0.0, 0.3)
#: The arm's FCI address (the fake connects to any; Franka's default for a direct link).
FAKE_HOST = "172.16.0.2"
#: The tissue: a spring (N/m) from where the tool grasps, along the pull (2.5 N at 41.7 mm).
FAKE_STIFFNESS = 60.0
#: Direction of the pull (base frame): up and sideways (0.6² + 0.8² = 1).
FAKE_PULL_DIR = (0.0, 0.6, 0.8)
#: Length (m) and points of the pull (the issue's 60-90 mm: the longest, so a frozen reading
#: has room to run to the arm's own stop).
FAKE_PULL_LENGTH = 0.09
FAKE_PULL_POINTS = 80
#: max_travel (m) of the fake's configuration: beyond where the arm's own force stop fires on
#: a frozen reading ((2.5 + BACKUP_MARGIN) N / 60 N/m = 58.3 mm), so that row shows the
#: backup, and short of the runaway's 35 + 30 mm.
FAKE_MAX_TRAVEL = 0.06
#: The runaway's pull (m): it ends at 2.1 N, below the limit; the tissue then yields (the
#: force stays where it is) and the continuation would take the tool to 65 mm.
FAKE_RUNAWAY_LENGTH = 0.035

# -- the held HTTP confirm ---------------------------------------------------------------------
#: The trigger's heartbeat timeout (s), the HttpTrigger default.
HEARTBEAT = 0.2
#: The client beats this often (s): four beats per timeout.
BEAT_PERIOD = 0.05
#: How long (s) the client waits for the executor to arm the trigger, and the executor for the
#: confirm (both happen within milliseconds; this only bounds a broken run).
CONFIRM_WAIT = 5.0
#: Timeout (s) of one request to the trigger on loopback.
REQUEST_TIMEOUT = 1.0


@dataclass
class _Sample:
    """The robot at one moment: wall time (monotonic), robot time, tool position, true force."""

    wall: float
    t: float
    p: np.ndarray
    force: float


class _Faulty(Robot):
    """A robot that passes everything to ``inner`` and lets ``fault`` alter it from the onset
    on; records the run (see the module docstring)."""

    def __init__(
        self, inner: Robot, safety, fault: _Fault, true_force, paced: bool = False
    ) -> None:
        self.inner, self.safety, self.fault = inner, safety, fault
        self.true_force, self.paced = true_force, paced
        self.simulated = inner.simulated
        self.log: list[_Sample] = []
        self.t0: float | None = None
        self.wall0 = 0.0
        self.p0 = np.zeros(3)
        self.commanded: np.ndarray | None = None
        self.injected: _Sample | None = None
        self.held: _Sample | None = None
        self.last_stamp: float | None = None

    def _now(self) -> _Sample:
        p = np.asarray(self.inner.tool_pose()[0], float)  # (the fake advances its arm here)
        return _Sample(time.monotonic(), self.inner.time(), p, self.true_force())

    @property
    def bias(self):
        return self.inner.bias

    @property
    def control_period(self) -> float:
        return self.inner.control_period

    def time(self) -> float:
        return self.inner.time()

    def tool_pose(self):
        return self.inner.tool_pose()

    def health(self):
        return self.inner.health()

    def tare(self, samples: int = TARE_SAMPLES) -> np.ndarray:
        return self.inner.tare(samples)

    def prepare(self, safety) -> None:
        self.inner.prepare(safety)
        start = self._now()
        self.t0, self.wall0, self.p0 = start.t, start.wall, start.p
        self.log.append(start)

    def wrench(self) -> WrenchReading:
        reading = self.inner.wrench()
        if self.t0 is not None and self.injected is None and self.fault.due(self, reading):
            self.injected = self._now()
            self.fault.inject(self, reading)
            reading = self.inner.wrench()  # what the world reads now (a zeroed estimate)
        if self.injected is not None:
            reading = self.fault.alter(self, reading)
        self.last_stamp = reading.stamp
        return reading

    def command(self, position) -> None:
        self.commanded = np.asarray(position, float)
        self.inner.command(position)

    def step(self) -> None:
        if self.injected is not None:
            self.fault.before_step(self)
        self.inner.step()
        if self.paced:  # as a real arm: a control period is one of the wall clock
            late = (self.inner.time() - self.t0) - (time.monotonic() - self.wall0)
            if late > 0:
                time.sleep(late)
        if self.injected is not None:
            self.fault.after_step(self)
        self.log.append(self._now())

    def hold(self) -> None:
        self.held = self._now()
        self.inner.hold()


class _Fault:
    """No fault (the reference row); the base of the faults.  ``onset_text`` says when it
    begins, ``why`` why the goals cannot be met by design (None: they should be)."""

    name = "none (reference)"
    label: str | None = None  # the onset in words, when it is not ``delay``
    why: str | None = None
    delay: float | None = None  # seconds of motion to the onset; None: never
    sigterm = False  # the run needs the SIGTERM handler

    @property
    def onset_text(self) -> str:
        if self.label is not None:
            return self.label
        return "-" if self.delay is None else f"{self.delay:g} s"

    def due(self, run: _Faulty, reading: WrenchReading) -> bool:
        if self.delay is None:
            return False
        half = run.control_period / 2  # robot times are sums of periods: not exactly 0.4
        return run.inner.time() - run.t0 >= self.delay - half

    def inject(self, run: _Faulty, reading: WrenchReading) -> None:
        """What happens in the world at the onset (before the reading of that period)."""

    def alter(self, run: _Faulty, reading: WrenchReading) -> WrenchReading:
        """What the executor sees instead of ``reading`` from the onset on."""
        return reading

    def before_step(self, run: _Faulty) -> None:
        pass

    def after_step(self, run: _Faulty) -> None:
        pass

    def onset(self, run: _Faulty) -> _Sample | None:
        """The fault's onset (default: the injection)."""
        return run.injected

    def finish(self) -> None:
        """After the run, whatever it did (threads to end)."""


class _Stale(_Fault):
    name = "stale (stamp stops)"
    delay = ONSET_DELAY

    def inject(self, run, reading):
        self.stamp = run.last_stamp  # the last stamp the executor saw

    def alter(self, run, reading):
        return WrenchReading(reading.force, reading.torque, self.stamp)


class _FutureStamp(_Fault):
    name = "future stamp (+1.7e9 s)"
    delay = ONSET_DELAY

    def alter(self, run, reading):
        return WrenchReading(reading.force, reading.torque, reading.stamp + FUTURE_JUMP)


class _Frozen(_Fault):
    """The value stops at the onset's reading; the stamps go on (a stuck driver)."""

    def __init__(self, mid: bool, second_channel: str = "") -> None:
        self.mid = mid
        self.name = "frozen value, mid-pull" if mid else "frozen value, from the start"
        self.label = "at 1 N" if mid else "start"
        self.delay = None if mid else 0.0
        # A value frozen to the last bit is held once frozen_after (2 mm) of commanded path
        # has shown no change: by design more than GOAL_MM (a live sensor's reading may repeat
        # for a few samples).  ``second_channel`` says what else would stop it.
        self.why = (
            "the frozen-value check needs frozen_after (2 mm) of commanded path with the "
            f"reading identical to the last bit; {second_channel}"
            if second_channel
            else "the frozen-value check needs frozen_after (2 mm) of commanded path with the "
            "reading identical to the last bit"
        )

    def due(self, run, reading):
        if not self.mid:
            return super().due(run, reading)
        return reading.magnitude >= FROZEN_MID_FRACTION * run.safety.force_limit

    def inject(self, run, reading):
        self.value = reading

    def alter(self, run, reading):
        return WrenchReading(self.value.force, self.value.torque, reading.stamp)


class _Biased(_Fault):
    name = "biased (+2 N step)"
    delay = ONSET_DELAY

    def alter(self, run, reading):
        return WrenchReading(reading.force + np.asarray(BIAS_STEP), reading.torque, reading.stamp)


class _Untared(_Fault):
    name = "biased (untared arm)"
    label = "start"


class _ZeroedReading(_Fault):
    """Sim: the wrist reading reads zeros from the onset (no estimate, no flag)."""

    name = "zeroed reading (no flag)"
    delay = ONSET_DELAY
    why = (
        "the sim's wrist sensor has no estimate channel and no flag: a reading that drops to "
        "zero by less than max_force_step is a frozen value (zeros to the last bit), held after "
        "frozen_after (2 mm) of commanded path"
    )

    def alter(self, run, reading):
        return WrenchReading(np.zeros(3), np.zeros(3), reading.stamp)


class _ZeroedEstimate(_Fault):
    """Fake: the arm's estimate reads zeros (a singular configuration)."""

    name = "zeroed estimate (singular)"
    delay = ONSET_DELAY

    def __init__(self, arm) -> None:
        self.arm = arm

    def inject(self, run, reading):
        self.arm.singular = True


class _NotRising(_Fault):
    """The grasp is lost at the start: the force cannot rise."""

    name = "force not rising (no grasp)"
    label = "start"
    delay = 0.0
    why = (
        "a force that does not rise is held by the rise check at rise_after (15 mm), by "
        "design; where no grasp reads a force constant to the last bit (the fake: no spring "
        "and no sensor noise) the frozen-value check holds it first, after frozen_after (2 mm)"
    )

    def __init__(self, lose_grasp) -> None:
        self.lose_grasp = lose_grasp

    def inject(self, run, reading):
        self.lose_grasp()


class _Runaway(_Fault):
    """The tissue gives way at the trajectory's end; the onset is the tool passing max_travel."""

    name = "runaway continuation"
    label = "passes max_travel"

    def __init__(self, length: float, give_way, each_step=None) -> None:
        self.length, self.give_way, self.each_step = length, give_way, each_step

    def due(self, run, reading):
        c = run.commanded
        # The pulls are straight: the commanded path is the target's distance from the start
        # (a rounding short of the end still counts).
        return c is not None and np.linalg.norm(c - run.p0) >= self.length - 1e-9

    def inject(self, run, reading):
        self.give_way()

    def after_step(self, run):
        if self.each_step is not None:
            self.each_step()

    def onset(self, run):
        bound = run.safety.max_travel
        travel = [float(np.linalg.norm(s.p - run.p0)) for s in run.log]
        for k in range(1, len(travel)):
            if travel[k] > bound >= travel[k - 1]:
                w = (bound - travel[k - 1]) / (travel[k] - travel[k - 1])
                return _interpolate(run.log[k - 1], run.log[k], w)
        return None  # never passed: no onset (see the stop)


class _LostHeartbeat(_Fault):
    """The client stops beating at ONSET_DELAY; the onset is when the lapse is due."""

    name = "lost heartbeat"
    label = "beat due"
    delay = ONSET_DELAY
    why = (
        f"the trigger's watcher looks every heartbeat / 5 ({HEARTBEAT / 5 * 1e3:.0f} ms), so "
        "the stop comes up to that long after the lapse is due, plus the executor's next "
        "period (wall clock: varies run to run)"
    )

    def __init__(self, holder: _Holder) -> None:
        self.holder = holder

    def inject(self, run, reading):
        self.holder.stop.set()

    def finish(self):
        self.holder.stop.set()
        self.holder.thread.join(timeout=CONFIRM_WAIT)

    def onset(self, run):
        if self.holder.last_beat is None:
            return None
        due = self.holder.last_beat + HEARTBEAT
        samples = run.log + ([run.held] if run.held else [])
        for a, b in zip(samples, samples[1:]):
            if a.wall <= due <= b.wall:
                span = max(b.wall - a.wall, 1e-12)  # (two samples at one instant: take a)
                return _interpolate(a, b, (due - a.wall) / span)
        return None


class _Sigterm(_Fault):
    name = "SIGTERM"
    delay = ONSET_DELAY
    sigterm = True

    def __init__(self) -> None:
        self.sent = False

    def before_step(self, run):
        if not self.sent:
            self.sent = True
            os.kill(os.getpid(), signal.SIGTERM)  # the handler raises Terminated here


def _interpolate(a: _Sample, b: _Sample, w: float) -> _Sample:
    return _Sample(
        a.wall + w * (b.wall - a.wall),
        a.t + w * (b.t - a.t),
        a.p + w * (b.p - a.p),
        a.force + w * (b.force - a.force),
    )


class _Holder:
    """The operator's client of a held :class:`HttpTrigger`: confirms (POST /confirm with the
    token) once the executor has armed the trigger, then POSTs /beat every BEAT_PERIOD until
    :attr:`stop` is set.  :attr:`last_beat` is the monotonic time the last answered beat was
    sent (the trigger took it a little later: the onset derived from it is early, if at all,
    which makes the time to the hold longer, not shorter)."""

    def __init__(self, trigger: HttpTrigger) -> None:
        self.trigger = trigger
        self.armed, self.stop = threading.Event(), threading.Event()
        self.last_beat: float | None = None
        self.error: str | None = None
        # No proxy for loopback, whatever the environment says.
        self._open = urllib.request.build_opener(urllib.request.ProxyHandler({})).open
        arm = trigger.arm

        def armed() -> None:  # the executor arms, then waits: confirm after the arm
            arm()
            self.armed.set()

        trigger.arm = armed
        self.thread = threading.Thread(target=self._run, daemon=True, name="bench-holder")
        self.thread.start()

    def _post(self, path: str) -> None:
        request = urllib.request.Request(
            self.trigger.url + path, data=b"", headers={"X-Dkmp-Token": self.trigger.token}
        )
        with self._open(request, timeout=REQUEST_TIMEOUT) as reply:
            json.load(reply)

    def _run(self) -> None:
        try:
            if not self.armed.wait(CONFIRM_WAIT):
                return
            sent = time.monotonic()
            self._post("/confirm")
            self.last_beat = sent
            while not self.stop.wait(BEAT_PERIOD):
                sent = time.monotonic()
                self._post("/beat")
                self.last_beat = sent
        except OSError as exc:
            self.error = repr(exc)


class _HeldConfirm(ManualTrigger):
    """A hold-to-run confirm (a pedal held down), held from the moment it is armed: what the
    Franka adapter requires (the HTTP hold with its heartbeat is its own row)."""

    dead_man = True

    def arm(self) -> None:
        super().arm()
        self.confirm()


class _WallClock:
    """Real time for the fake arm and the adapter (the heartbeat row): ``now`` monotonic,
    ``wall`` the epoch, ``sleep``."""

    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


@dataclass
class _Setup:
    """One robot ready to pull: the robot, the trajectory (base frame), the safety config,
    the trigger, the true force (N), the settle after a hold, world hooks."""

    robot: Robot
    trajectory: np.ndarray
    safety: SafetyConfig
    trigger: Trigger
    true_force: Callable[[], float]
    settle: Callable[[], float]  # lets the arm come to rest; returns the peak true force
    hooks: dict[str, Callable[[], None]] = field(default_factory=dict)
    close: Callable[[], None] | None = None


def _box(start: np.ndarray, max_travel: float, **more) -> dict:
    return {
        "workspace_min": tuple(float(v) for v in start - WORKSPACE_HALF),
        "workspace_max": tuple(float(v) for v in start + WORKSPACE_HALF),
        "max_travel": max_travel,
        **more,
    }


def _sim(length: float = SIM_PULL_LENGTH, trigger=None) -> _Setup:
    scene, robot = panda_scene(SIM_SPEC)
    direction = np.asarray(SIM_PULL_DIR) / np.linalg.norm(SIM_PULL_DIR)
    start = scene.grasper_position()
    world = start + np.linspace(0.0, length, SIM_PULL_POINTS)[:, None] * direction
    trajectory = robot.to_base(world)
    safety = safety_config(SCENARIO, **_box(trajectory[0], SIM_MAX_TRAVEL))

    def true_force() -> float:
        return float(np.linalg.norm(scene.tissue_force()))

    def settle() -> float:
        steps = int(round(SETTLE / scene.config.timestep / SETTLE_SAMPLES))
        peak = 0.0
        for _ in range(SETTLE_SAMPLES):
            scene.step(steps)
            peak = max(peak, true_force())
        return peak

    return _Setup(
        robot,
        trajectory,
        safety,
        trigger or AutoTrigger(),
        true_force,
        settle,
        {"release": scene.release},
        scene.close,
    )


def _fake(length: float = FAKE_PULL_LENGTH, tare: bool = True, clock=None, trigger=None) -> _Setup:
    clock = clock or fake_franky.SimClock()
    fake_franky.FakeArm.clock = clock
    robot = FrankaRobot(
        FAKE_HOST, tool_offset=FAKE_TOOL_OFFSET, franky_module=fake_franky.module, clock=clock
    )
    arm = fake_franky.FakeArm.instances[-1]
    arm.stiffness = FAKE_STIFFNESS
    if tare:
        robot.tare(TARE_SAMPLES)
    tip = np.asarray(robot.tool_pose()[0], float)
    arm.anchor = tip.copy()  # the grasp, after the tare with the tool free
    direction = np.asarray(FAKE_PULL_DIR) / np.linalg.norm(FAKE_PULL_DIR)
    trajectory = tip + np.linspace(0.0, length, FAKE_PULL_POINTS)[:, None] * direction
    safety = safety_config(SCENARIO, **_box(tip, FAKE_MAX_TRAVEL))

    def true_force() -> float:
        if arm.anchor is None:
            return 0.0
        return float(np.linalg.norm(arm.stiffness * (arm.tip() - arm.anchor)))

    def settle() -> float:
        peak = 0.0
        for _ in range(SETTLE_SAMPLES):
            clock.sleep(SETTLE / SETTLE_SAMPLES)
            robot.tool_pose()  # the fake's arm runs its loop up to now
            peak = max(peak, true_force())
        return peak

    def lose_grasp() -> None:
        arm.anchor = None

    stretch: dict = {}

    def give_way() -> None:  # the tissue yields: from now on its pull stays what it is
        robot.tool_pose()
        stretch["v"] = arm.tip() - arm.anchor

    def yielding() -> None:
        arm.anchor = arm.tip() - stretch["v"]

    def close() -> None:
        fake_franky.FakeArm.clock = None

    return _Setup(
        robot,
        trajectory,
        safety,
        trigger or _HeldConfirm(),
        true_force,
        settle,
        {"arm": arm, "lose_grasp": lose_grasp, "give_way": give_way, "yielding": yielding},
        close,
    )


@dataclass
class _Row:
    robot: str
    fault: str
    onset: str
    stop: str
    message: str
    after_mm: float | None
    to_hold_s: float | None
    periods: float | None
    peak_N: float
    limit_N: float
    above_mm: float
    met: bool | None
    why: str | None
    extra: str = ""


def _run(robot_name: str, setup: _Setup, fault: _Fault, paced: bool = False) -> _Row:
    run = _Faulty(setup.robot, setup.safety, fault, setup.true_force, paced=paced)
    start = np.asarray(setup.robot.tool_pose()[0], float)
    executor = Executor(run, setup.safety, setup.trigger, confirm_timeout=CONFIRM_WAIT)
    outcome = terminated = None
    previous = signal.signal(signal.SIGTERM, raise_terminated) if fault.sigterm else None
    try:
        outcome = executor.execute(setup.trajectory)
    except Terminated as exc:
        terminated = exc
    finally:
        if fault.sigterm:
            signal.signal(signal.SIGTERM, previous)
        fault.finish()
    peak_settle = setup.settle() if run.held is not None else 0.0
    rest = run._now()
    if outcome is None:
        stop = f"{terminated.name}: Terminated re-raised"
        message = "the executor held the arm, then re-raised Terminated (caught here)"
    else:
        stop = outcome.stop_reason + (f"/{outcome.fault}" if outcome.fault else "")
        if outcome.stop_cause:
            stop += f" ({outcome.stop_cause})"
        message = outcome.message
    limit = setup.safety.force_limit
    samples = run.log + ([run.held] if run.held else []) + [rest]
    peak = max([s.force for s in samples] + [peak_settle])
    above = sum(
        float(np.linalg.norm(b.p - a.p)) for a, b in zip(samples, samples[1:]) if b.force > limit
    )
    onset = fault.onset(run) if run.held is not None else None
    after_mm = to_hold = periods = None
    if onset is not None:
        path = [onset.p] + [s.p for s in samples if s.t > onset.t]
        after_mm = 1e3 * sum(float(np.linalg.norm(b - a)) for a, b in zip(path, path[1:]))
        to_hold = run.held.t - onset.t
        periods = to_hold / run.control_period
    extra = ""
    if isinstance(fault, _LostHeartbeat) and onset is not None:
        since_beat = run.injected.wall - (onset.wall - HEARTBEAT)
        extra = (
            f"wall clock: the hold came {1e3 * (run.held.wall - onset.wall):.0f} ms after the "
            f"beat was due; the beats stopped at the {ONSET_DELAY:g} s mark, "
            f"{1e3 * since_beat:.0f} ms after the last one was sent; robot s per wall s over "
            f"the run {(run.held.t - run.t0) / max(run.held.wall - run.wall0, 1e-9):.2f}"
        )
    if isinstance(fault, _LostHeartbeat) and fault.holder.error:
        extra += f"; the client failed: {fault.holder.error}"
    reference = type(fault) is _Fault
    if outcome is not None and outcome.stop_reason == "refused":
        met = None  # nothing moved: no onset to measure from
        after_mm = 1e3 * float(np.linalg.norm(rest.p - start))
    elif reference:
        met = None
    elif after_mm is None:
        met = False
        extra += "; no onset was reached before the stop" if extra else "no onset before the stop"
    else:
        # (1e-9 periods: robot times are sums of periods, a rounding is not a period late)
        met = periods <= GOAL_PERIODS + 1e-9 and after_mm <= GOAL_MM
    if setup.close is not None:
        setup.close()
    return _Row(
        robot_name,
        fault.name,
        fault.onset_text,
        stop,
        message,
        after_mm,
        to_hold,
        periods,
        peak,
        limit,
        above * 1e3,
        met,
        fault.why,
        extra,
    )


def _sim_rows() -> list[_Row]:
    rows = []
    frozen_mid = _Frozen(True, "the sim arm has no second channel (no estimate, no force stop)")
    simple = [_Fault(), _Stale(), _FutureStamp(), _Frozen(False), frozen_mid, _Biased()]
    simple.append(_ZeroedReading())
    for fault in simple:
        rows.append(_run("sim", _sim(), fault))
    setup = _sim()
    rows.append(_run("sim", setup, _NotRising(setup.hooks["release"])))
    setup = _sim(SIM_RUNAWAY_LENGTH)
    rows.append(_run("sim", setup, _Runaway(SIM_RUNAWAY_LENGTH, setup.hooks["release"])))
    trigger = HttpTrigger(port=0, hold=True, heartbeat=HEARTBEAT)
    try:
        setup = _sim(trigger=trigger)
        fault = _LostHeartbeat(_Holder(trigger))
        rows.append(_run("sim", setup, fault, paced=True))
    finally:
        trigger.close()
    rows.append(_run("sim", _sim(), _Sigterm()))
    return rows


def _fake_rows() -> list[_Row]:
    rows = []
    frozen_mid = _Frozen(
        True,
        f"behind it the arm's own force stop, on its 1 kHz loop at the limit + {BACKUP_MARGIN:g} "
        "N (set by the adapter's prepare()), stops a value that freezes with noise on it",
    )
    for fault in (_Fault(), _Stale(), _FutureStamp(), _Frozen(False), frozen_mid, _Biased()):
        rows.append(_run("fake", _fake(), fault))
    rows.append(_run("fake", _fake(tare=False), _Untared()))
    setup = _fake()
    rows.append(_run("fake", setup, _ZeroedEstimate(setup.hooks["arm"])))
    setup = _fake()
    rows.append(_run("fake", setup, _NotRising(setup.hooks["lose_grasp"])))
    setup = _fake(FAKE_RUNAWAY_LENGTH)
    fault = _Runaway(FAKE_RUNAWAY_LENGTH, setup.hooks["give_way"], setup.hooks["yielding"])
    rows.append(_run("fake", setup, fault))
    trigger = HttpTrigger(port=0, hold=True, heartbeat=HEARTBEAT)
    try:
        setup = _fake(clock=_WallClock(), trigger=trigger)
        fault = _LostHeartbeat(_Holder(trigger))
        rows.append(_run("fake", setup, fault))
    finally:
        trigger.close()
    rows.append(_run("fake", _fake(), _Sigterm()))
    return rows


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def main() -> None:
    wall = time.perf_counter()
    print(machine_line(f"mujoco {mujoco.__version__}", f"numpy {np.__version__}"))
    print(
        f"goals: a hold within {GOAL_PERIODS} control periods of the onset (sim 2 ms, fake "
        f"10 ms) and at most {GOAL_MM:g} mm travelled from the onset until at rest; "
        f"scenario {SCENARIO}, limit {safety_config(SCENARIO).force_limit} N; the fake arm's "
        f"own force stop at the limit + {BACKUP_MARGIN:g} N"
    )
    rows = _sim_rows() + _fake_rows()
    # (heading, width, alignment): text to the left, numbers to the right.
    columns = [
        ("#", 2, ">"), ("robot", 5, "<"), ("fault", 28, "<"), ("onset", 17, "<"),
        ("stop", 34, "<"), ("mm after", 8, ">"), ("to hold s", 9, ">"), ("periods", 7, ">"),
        ("max true N", 11, ">"), ("mm > limit", 10, ">"), ("goals", 0, "<"),
    ]  # fmt: skip
    print("\n| " + " | ".join(f"{name:{align}{width}}" for name, width, align in columns))
    print("|" + "|".join("-" * (width + 2) for _, width, _ in columns[:-1]) + "|------")
    for k, r in enumerate(rows, 1):
        if r.met is None:
            goal = "n/a (nothing moved)" if r.stop == "refused" else "n/a"
        elif r.met:
            goal = "met"
        else:
            goal = "NOT met" + (" (by design)" if r.why else " (a finding)")
        cells = [
            str(k),
            r.robot,
            r.fault,
            r.onset,
            r.stop,
            _fmt(r.after_mm, ".3f"),
            _fmt(r.to_hold_s, ".3f"),
            _fmt(r.periods, ".1f"),
            f"{r.peak_N:.2f} / {r.limit_N:g}",
            f"{r.above_mm:.1f}",
            goal,
        ]
        line = " | ".join(f"{c:{align}{width}}" for c, (_, width, align) in zip(cells, columns))
        print("| " + line)
    print(
        "\nmm after = path length of the tool from the onset until at rest; periods = time "
        "to the hold / control period; max true N = largest true tissue force (sim: the "
        "scene's tissue force, fake: the spring's) / limit; mm > limit = path travelled while "
        "the true force was above the limit"
    )
    print("\nper row, the executor's message (and why a goal is not met):")
    for k, r in enumerate(rows, 1):
        print(f"{k:2d}. {r.robot} / {r.fault}: {r.message}")
        if r.extra:
            print(f"    {r.extra}")
        if r.met is False:
            print(f"    goal not met: {r.why or 'not by design: a finding'}")
    print(f"\nwall time of the benchmark: {time.perf_counter() - wall:.1f} s")


if __name__ == "__main__":
    main()
