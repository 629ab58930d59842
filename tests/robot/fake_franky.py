"""A fake of exactly the franky calls the adapter makes (no franky test device exists).

As franky behaves, not kinder:

* motions are asynchronous and take time: the flange moves towards the latest target at the
  translation velocity limit (scaled by the relative dynamics), advanced at 1 kHz on a
  simulated clock as the adapter waits;
* the arm's estimate of the external wrench (``state.O_F_ext_hat_K``) has libfranka's sign:
  the force the robot applies on the environment is positive; it reads zeros in a singular
  configuration (``singular = True``);
* ``state.time`` is a Duration (``to_sec()``) of the arm's own clock;
* a reflex (a collision threshold crossed, or one set by a test) leaves ``has_errors`` set and
  the motion stopped, and is raised by the next ``move()``, as libfranka's control exception;
* reactions added to a motion are evaluated on every 1 kHz tick; a reaction's motion (a stop)
  replaces the running one.

The tissue is a spring from where the test grasps (``anchor``) along the pull.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

#: franky's default translation velocity limit of the Panda (m/s).
MAX_TRANSLATION_SPEED = 1.7
TICK = 0.001  # franky's control loop (s)


class ControlException(RuntimeError):
    """What libfranka raises for a reflex (franky passes it through)."""


class Duration:
    def __init__(self, seconds: float) -> None:
        self._s = float(seconds)

    def to_sec(self) -> float:
        return self._s


class Affine:
    def __init__(self, translation=(0.0, 0.0, 0.0), quaternion=(0.0, 0.0, 0.0, 1.0)):
        self.translation = np.asarray(translation, float)
        self.quaternion = np.asarray(quaternion, float)


class Condition:
    def __init__(self, test) -> None:
        self.test = test

    def __or__(self, other: Condition) -> Condition:
        return Condition(lambda f: self.test(f) or other.test(f))


class _Measure:
    """A value of the robot state each tick (here: of the applied force), with franky's
    arithmetic (``-``, ``+``, ``**`` by constants) and comparisons giving a Condition."""

    def __init__(self, value) -> None:
        self.value = value

    def __sub__(self, c: float) -> _Measure:
        return _Measure(lambda f: self.value(f) - c)

    def __add__(self, other) -> _Measure:
        if isinstance(other, _Measure):
            return _Measure(lambda f: self.value(f) + other.value(f))
        return _Measure(lambda f: self.value(f) + other)

    def __pow__(self, c: float) -> _Measure:
        return _Measure(lambda f: self.value(f) ** c)

    def __gt__(self, c: float) -> Condition:
        return Condition(lambda f: self.value(f) > c)

    def __lt__(self, c: float) -> Condition:
        return Condition(lambda f: self.value(f) < c)


Measure = SimpleNamespace(
    FORCE_X=_Measure(lambda f: f[0]),
    FORCE_Y=_Measure(lambda f: f[1]),
    FORCE_Z=_Measure(lambda f: f[2]),
)


class Reaction:
    def __init__(self, condition: Condition, motion) -> None:
        self.condition, self.motion = condition, motion
        self.callbacks: list = []

    def register_callback(self, callback) -> None:
        """franky runs these in a thread after the reaction fired (state, rel_time,
        abs_time); the fake runs them at once."""
        self.callbacks.append(callback)


class CartesianMotion:
    def __init__(self, target: Affine):
        self.target = target
        self.reactions: list[Reaction] = []

    def add_reaction(self, reaction: Reaction) -> None:
        self.reactions.append(reaction)


class CartesianStopMotion:
    reactions: list = []


class SimClock:
    """Monotonic and wall time for the adapter and the fake arm; ``at(t, fn)`` runs ``fn``
    once the clock passes ``t`` (an event in the middle of a motion)."""

    def __init__(self):
        self.t = 0.0
        self.wall_offset = 1.7e9  # time.time() is some 1.7e9 s ahead of time.monotonic()
        self._events: list = []

    def now(self) -> float:
        return self.t

    def wall(self) -> float:
        return self.t + self.wall_offset

    def at(self, t: float, fn) -> None:
        self._events.append((t, fn))

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)
        due = [e for e in self._events if e[0] <= self.t]
        self._events = [e for e in self._events if e[0] > self.t]
        for _, fn in due:
            fn()


class _Limit:
    def __init__(self, value: float) -> None:
        self.value = value

    def set(self, value: float) -> None:
        self.value = float(value)


class FakeArm:
    """franky.Robot: the flange starts at (0.45, 0, 0.30) with the tool axis down and follows
    motions on :data:`clock` (a :class:`SimClock` a test sets before connecting)."""

    instances: list = []
    clock: SimClock | None = None
    #: The next arm connected to has an error (a reflex) pending from before.
    pending_error = False

    def __init__(self, host: str):
        self.host = host
        self.flange = np.array([0.45, 0.0, 0.30])
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])  # 180° about x: tool axis pointing down
        self.anchor = None  # where the tissue is attached (set when the test grasps)
        self.stiffness = 60.0  # N/m along the pull
        # What the arm's estimate adds to the true force (libfranka's sign): the tool's weight
        # when the load is not configured, a model error; never exactly zero on an arm (all
        # zeros is what it reports at a singularity).
        self.estimate_bias = np.array([0.05, -0.03, 0.08])
        self.moves: list = []
        self.stopped = 0
        self.relative_dynamics_factor = 1.0
        self.translation_velocity_limit = _Limit(MAX_TRANSLATION_SPEED)
        self.has_errors = FakeArm.pending_error
        self.reflex: str | None = "a reflex from before" if self.has_errors else None
        self.reactions_fired = 0
        self.creep = 0.0  # a joint speed (rad/s) the arm reports even at rest (a drifting joint)
        self.clock_drift = 0.0  # the arm's clock runs this much fast against the PC's (1e-6: ppm)
        self.singular = False
        self.collision_force: list | None = None
        self.target = self.flange.copy()
        self.reactions: list[Reaction] = []
        self.velocity = np.zeros(3)
        self.q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
        self._t = self._now()
        FakeArm.instances.append(self)

    def _now(self) -> float:
        return 0.0 if FakeArm.clock is None else FakeArm.clock.now()

    def clock_now(self) -> float:
        """The monotonic time, for a test's sensor stamps."""
        return self._now()

    # -- the arm's own loop -------------------------------------------------------------------

    def _applied_force(self) -> np.ndarray:
        """The force the robot applies on the tissue (libfranka's sign)."""
        if self.anchor is None:
            return np.zeros(3)
        return self.stiffness * (self.tip() - self.anchor)

    def _estimated_force(self) -> np.ndarray:
        """What the arm estimates (the O_F_ext_hat_K its reactions and reflexes see)."""
        return self._applied_force() + self.estimate_bias

    def _advance(self) -> None:
        """Run the 1 kHz loop up to the clock's time."""
        now = self._now()
        while self._t + TICK <= now + 1e-12:
            self._t += TICK
            speed = self.translation_velocity_limit.value * self.relative_dynamics_factor
            step = self.target - self.flange
            dist = float(np.linalg.norm(step))
            move = min(dist, speed * TICK)
            self.velocity = np.zeros(3) if dist == 0 else step / dist * (move / TICK)
            if dist > 0:
                self.flange = self.flange + step / dist * move
            force = self._estimated_force()
            for reaction in self.reactions:
                if reaction.condition.test(force):
                    self.reactions_fired += 1
                    for callback in reaction.callbacks:
                        callback(None, 0.0, self._t)
                    self.reactions = []
                    self.target = self.flange.copy()  # the reaction's stop
                    break
            if (
                self.collision_force is not None
                and (np.abs(force) > np.asarray(self.collision_force[:3])).any()
            ):
                self.has_errors = True
                self.reflex = "cartesian_reflex: force threshold crossed"
                self.target = self.flange.copy()

    # -- franky's API -------------------------------------------------------------------------

    def recover_from_errors(self):
        self.has_errors, self.reflex = False, None
        return True

    @property
    def current_cartesian_state(self):
        self._advance()
        pose = SimpleNamespace(end_effector_pose=Affine(self.flange.copy(), self.quat.copy()))
        return SimpleNamespace(pose=pose)

    @property
    def current_joint_state(self):
        self._advance()
        # No inverse kinematics in the fake: the joints stand still, their speed follows the
        # flange's (1 rad/s per m/s) so that a hold can see the arm come to rest.
        speed = float(np.linalg.norm(self.velocity))
        return SimpleNamespace(position=self.q.copy(), velocity=np.full(7, speed + self.creep))

    @property
    def state(self):
        self._advance()
        wrench = np.zeros(6) if self.singular else np.r_[self._estimated_force(), 0.0, 0.0, 0.0]
        return SimpleNamespace(
            O_F_ext_hat_K=wrench, time=Duration(100.0 + self._t * (1.0 + self.clock_drift))
        )

    def tip(self):
        # rotation of quat (1, 0, 0, 0): diag(1, -1, -1); the tool offset is (0, 0, 0.3)
        return self.flange + np.array([0.0, 0.0, -0.3])

    def set_collision_behavior(self, torque_thresholds, force_thresholds):
        self.collision_force = list(force_thresholds)

    def move(self, motion, asynchronous=False):
        self._advance()
        if self.reflex is not None:
            raise ControlException(self.reflex)
        self.moves.append(motion)
        if isinstance(motion, CartesianStopMotion):
            self.stopped += 1
            self.target = self.flange.copy()
            self.reactions = []
            return
        self.target = np.asarray(motion.target.translation, float).copy()
        self.reactions = list(motion.reactions)


module = SimpleNamespace(
    Robot=FakeArm,
    Affine=Affine,
    CartesianMotion=CartesianMotion,
    CartesianStopMotion=CartesianStopMotion,
    Measure=Measure,
    Reaction=Reaction,
    ControlException=ControlException,
)
