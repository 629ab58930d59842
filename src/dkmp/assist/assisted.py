"""Robotic assistance on the simulated scene: one surgery, one step at a time.

The paper's loop (Sec. III.E): the surgeon selects the five landmarks in the point cloud, DKMP
predicts the retraction, the surgeon confirms with the foot pedal, the robot pulls until the
force limit; the surgeon then dissects at the next point and the next step follows on the same
tissue.  :class:`AssistedSurgery` is that loop on the MuJoCo scene with the simulated Franka
Panda as the assistant (:func:`dkmp.sim.panda_scene.panda_scene`):

1. :meth:`~AssistedSurgery.observe` — the next dissection point is shown (by the surgeon's
   instrument), the camera takes the image and the point cloud;
2. :meth:`~AssistedSurgery.click` — the simulated surgeon clicks the five landmarks in the cloud
   (the click-noise model of the datasets, :mod:`dkmp.sim.recovery`); a GUI gives real clicks;
3. :meth:`~AssistedSurgery.predict` — DKMP predicts (timed) in the scene frame; the trajectory
   goes to the robot's base frame through the camera-to-base transform;
4. :meth:`~AssistedSurgery.execute` — the force-limited executor runs it on the Panda once the
   trigger confirms (an out-of-distribution scene is refused unless allowed);
5. :meth:`~AssistedSurgery.cut` — the surgeon cuts at the next point under the tension;
6. :meth:`~AssistedSurgery.next_step` — the arm eases off and lets go, grasps the free part of
   the gallbladder again, and the next step starts from the tissue as it is.

Frames: landmarks, clouds and predictions are in the ``scene`` frame (the simulator's world);
the robot, the executor and the outcome in ``base``.  The simulated scene knows its exact
``base_from_scene`` transform; a calibration file (:class:`dkmp.frames.RigidTransform`) can
replace it, as it would on a real setup.

Simplifications (stated here and in the README): between two steps the arm is placed at the new
grasp directly (no approach motion is simulated while the tissue is released); the trajectory
is shifted to start where the arm's controller holds the tool (the robot knows where its
grasper holds the tissue better than a click does; the predicted shape and endpoint offset are
kept).  That is the controller's goal, not the measured tip: under the tissue's load the
measured tip sits off the goal, and a first target there is a jump of the goal that the wrist
sensor reads as a force kick (the tool's inertia; docs/performance.md).

The trajectory's settling tail is dropped before execution (:func:`trim_settling_tail`): the
demonstrations end with the tool held still, and the ProMP's Gaussian basis cannot follow that
sudden stop, so the predicted mean overshoots by a few tenths of a millimetre and swings back
over its last phases.  Streamed at the executor's speed, that back-swing is a sharp turn: the
tool's inertia reads as a force jump on the wrist sensor (a ``force_spike`` fault), and the
retraction vector of the continuation (the last two points) points backwards
(docs/performance.md).  Only the back-swing and the slow end of the mean (slower than
:data:`TAIL_SPEED_FRACTION` of its peak per phase; together about 0.5 mm before the endpoint)
are dropped; the executor continues along the retraction vector beyond the end in any case.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.frames import RigidTransform
from dkmp.robot.control.executor import Executor, Guide
from dkmp.robot.control.outcome import Outcome
from dkmp.robot.control.trigger import Trigger
from dkmp.robot.watched import WatchedRobot
from dkmp.scenario import SafetyConfig, check_scenario, safety_config

if TYPE_CHECKING:
    from dkmp.model.policy import DKMPPolicy, Prediction

#: Random stream of the assisted surgeries (apart from every dataset's: no training scene
#: comes back in an assisted surgery).
ASSIST_STREAM = "assist"
#: Steps planned per surgery by default (each class of next point twice).
DEFAULT_STEPS = 6
#: Workspace box around the first grasp (m, scene frame): lateral, cranial and ventral reach
#: of a retraction with room to spare, and not more than 2 cm into the liver's side.
WORKSPACE_BELOW = (0.12, 0.12, 0.02)
WORKSPACE_ABOVE = (0.12, 0.16, 0.16)
#: The trajectory's end is cut where the mean moves slower than this fraction of its peak
#: displacement per phase (see :func:`trim_settling_tail`).
TAIL_SPEED_FRACTION = 0.25


def trim_settling_tail(
    trajectory: np.ndarray, speed_fraction: float = TAIL_SPEED_FRACTION
) -> np.ndarray:
    """The trajectory without its settling tail (see the module docstring).

    Two cuts, the earlier wins: (1) at the first step after the fastest one that points
    backwards (a negative dot product with the direction of the last step that was still
    fast), the start of the overshoot's back-swing; (2) trailing steps shorter than
    ``speed_fraction`` of the longest step are dropped (the slow end, where the direction of
    a step is the basis functions' ringing rather than the retraction's).

    Parameters
    ----------
    trajectory : ndarray, shape (T, 3)
        Points at equally spaced phases (the ProMP mean).
    speed_fraction : float
        Threshold of cut (2), as a fraction of the longest step.

    Returns
    -------
    ndarray, shape (K, 3)
        The first ``K`` points (``2 <= K <= T``); the trajectory itself if it does not move.
    """
    points = np.asarray(trajectory, float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
        raise InputError(f"trajectory: expected shape (T, 3) with T >= 2, got {points.shape}")
    deltas = np.diff(points, axis=0)
    steps = np.linalg.norm(deltas, axis=1)
    peak_index = int(np.argmax(steps))
    peak = float(steps[peak_index])
    if not peak > 0:
        return points.copy()
    fast = steps >= speed_fraction * peak
    # (1) the back-swing: step j goes from point j to j + 1, so the points up to j stay.
    end = len(points) - 1
    reference = deltas[peak_index]
    for j in range(peak_index + 1, len(deltas)):
        if float(deltas[j] @ reference) < 0.0:
            end = j
            break
        if fast[j]:
            reference = deltas[j]
    # (2) the slow end of what is left.
    kept = np.flatnonzero(fast[:end])
    end = min(end, int(kept[-1]) + 1) if kept.size else end
    return points[: max(2, end + 1)].copy()


@dataclass(frozen=True, eq=False)
class Observation:
    """What the camera saw before a retraction (scene frame).

    Attributes
    ----------
    step : int
        Index of the retraction in the surgery, from 0.
    frame : dkmp.sim.camera.Frame
        The rendered image (``frame.rgb``), depth and segmentation.
    cloud : ndarray, shape (P, 6)
        The stereo point cloud: x, y, z (m) and r, g, b (0..1).
    exact : ndarray, shape (5, 3)
        The exact landmarks (what a perfect surgeon would click).
    next_class : str
        Class of the next dissection point (``left``, ``middle``, ``right``).
    next_s : float
        Its position along the dissection line (0..1).
    """

    step: int
    frame: Any
    cloud: np.ndarray
    exact: np.ndarray
    next_class: str
    next_s: float


@dataclass(frozen=True, eq=False)
class Assistance:
    """A prediction ready for the robot.

    Attributes
    ----------
    landmarks : ndarray, shape (5, 3)
        The clicked landmarks (scene frame).
    prediction : Prediction
        DKMP's output for them (scene frame; its mean starts at the clicked grasp).
    trajectory_scene : ndarray, shape (K, 3)
        The mean trajectory shifted to start at the tool, its settling tail dropped
        (:func:`trim_settling_tail`; scene frame).
    trajectory_base : ndarray, shape (K, 3)
        The same in the robot's base frame: what the executor runs.
    predict_seconds : float
        Wall time of the prediction (features, network, ProMP, envelope check).
    shift_m : float
        How far the prediction was moved to start at the tool (m): the distance between the
        clicked grasp and the held tool.  More than the safety's ``max_shift`` is refused.
    """

    landmarks: np.ndarray
    prediction: Prediction
    trajectory_scene: np.ndarray
    trajectory_base: np.ndarray
    predict_seconds: float
    shift_m: float = 0.0

    @property
    def in_distribution(self) -> bool:
        return bool(self.prediction.verdict.in_distribution)

    def to_dict(self) -> dict[str, Any]:
        pred = self.prediction
        return {
            "frame": "scene",
            "landmarks": self.landmarks.tolist(),
            "endpoint": np.asarray(pred.endpoint).tolist(),
            "endpoint_region_radius_m": float(np.asarray(pred.endpoint_radius)),
            "in_distribution": self.in_distribution,
            "verdict": pred.verdict.message(),
            "predict_ms": self.predict_seconds * 1e3,
            "shift_m": self.shift_m,
            "trajectory_scene": self.trajectory_scene.tolist(),
            "trajectory_base": self.trajectory_base.tolist(),
        }


def _workspace(base_from_scene: RigidTransform, grasp: np.ndarray) -> dict[str, tuple]:
    """The workspace box in the base frame: the scene-frame box around the first grasp, its
    corners taken to the base frame, bounded by their axis-aligned box."""
    lo = grasp - np.asarray(WORKSPACE_BELOW)
    hi = grasp + np.asarray(WORKSPACE_ABOVE)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    base = base_from_scene.apply(corners)
    return {
        "workspace_min": tuple(float(v) for v in base.min(axis=0)),
        "workspace_max": tuple(float(v) for v in base.max(axis=0)),
    }


class AssistedSurgery:
    """One simulated surgery with the Panda retracting (see the module docstring).

    Parameters
    ----------
    scenario : str
        ``phantom`` or ``ex-vivo``: the specimen's material and the force limit.
    seed : int
        Draws the surgery (specimen, start of the dissection, grasps, next points, lighting,
        the surgeon's click care), the camera noise and the clicks; never a training scene.
    steps : int
        Retractions planned (each class of next point equally often when a multiple of 3).
    calibration : RigidTransform, optional
        ``base`` ← ``scene`` transform to use instead of the simulator's exact one.
    safety : SafetyConfig, optional
        Defaults to the scenario's, with a workspace box around the first grasp.
    safety_overrides : mapping, optional
        Fields of :class:`~dkmp.scenario.SafetyConfig` set over that (a lab file's force limit
        and workspace: :attr:`dkmp.hardware.lab.LabSetup.safety_overrides`).
    start_progress : float, optional
        Dissection progress at the start (default: drawn).
    specimen : str, optional
        The specimen operated on (default: the drawn surgery's, the scenario's first).
    """

    def __init__(
        self,
        scenario: str,
        seed: int = 0,
        steps: int = DEFAULT_STEPS,
        calibration: RigidTransform | None = None,
        safety: SafetyConfig | None = None,
        start_progress: float | None = None,
        specimen: str | None = None,
        safety_overrides: dict[str, Any] | None = None,
    ) -> None:
        from dataclasses import replace

        from dkmp._validate import check_int
        from dkmp.sim.generate import plan_dataset, scenario_salt
        from dkmp.sim.operators import get_profile
        from dkmp.sim.panda_scene import panda_scene

        check_scenario(scenario)
        seed = check_int("seed", seed, 0, 2**32 - 1)
        steps = check_int("steps", steps, 1, 300)
        n_planned = -(-steps // 3) * 3
        plan = plan_dataset(scenario, n_planned, seed, stream=ASSIST_STREAM)[0]
        # One surgery: the first episode's specimen and start, as many steps as asked for.
        step_plans = list(plan.steps)
        while len(step_plans) < steps:  # longer than an episode: draw more of its kind
            extra = plan_dataset(scenario, 6, seed + len(step_plans), stream=ASSIST_STREAM)
            step_plans += list(extra[0].steps)
        plan = replace(plan, steps=tuple(step_plans[:steps]))
        if start_progress is not None:
            plan = replace(plan, start_progress=float(start_progress))
        if specimen is not None:
            from dkmp.sim.anatomy import get_anatomy

            plan = replace(plan, specimen=get_anatomy(scenario, specimen).name)
        self.plan, self.scenario, self.seed = plan, scenario, seed
        self.click_scale = get_profile(plan.operator).click_scale
        base = [seed, scenario_salt(scenario, ASSIST_STREAM), 1]
        self._camera_rng = np.random.default_rng(base + [2])
        self._click_rng = np.random.default_rng(base + [3])
        self.scene, self.robot = panda_scene(plan.first_scene_spec())
        exact = RigidTransform.from_matrix(
            self.robot.base_from_world, "base", "scene", "the simulated scene (exact)"
        )
        self.base_from_scene = calibration or exact
        if self.base_from_scene.parent != "base" or self.base_from_scene.child != "scene":
            raise InputError(
                "calibration: expected a transform from 'scene' to 'base', got "
                f"'{self.base_from_scene.child}' to '{self.base_from_scene.parent}'"
            )
        self.safety = safety or safety_config(
            scenario, **_workspace(self.base_from_scene, self.scene.grasper_position())
        )
        if safety_overrides:  # a lab file's limits over the scene's own (validated again)
            self.safety = replace(self.safety, **dict(safety_overrides))
        self.step = 0
        self._retraction_start: np.ndarray | None = None
        self._prepare(0)

    # -- the steps ----------------------------------------------------------------------------

    @property
    def steps_planned(self) -> int:
        return len(self.plan.steps)

    @property
    def camera(self):
        return self.scene.camera

    def _prepare(self, k: int) -> None:
        step = self.plan.steps[k]
        self.scene.set_next_point(step.next_s)
        self.scene.set_lighting(step.lighting)

    def set_next_point(self, s: float) -> None:
        """Let the surgeon show another next dissection point, at ``s`` (0..1) along the line."""
        from dkmp._validate import check_real

        self.scene.set_next_point(check_real("s", s, 0.0, 1.0))

    def observe(self) -> Observation:
        """Image and point cloud of the scene as it is now, with the exact landmarks."""
        from dkmp.sim.camera import point_cloud
        from dkmp.sim.surgery import cloud_crop

        frame = self.scene.render()
        cam = self.scene.camera
        cloud, _ = point_cloud(
            frame, cam, self._camera_rng, crop=cloud_crop(self.scene, cam.crop_margin)
        )
        return Observation(
            step=self.step,
            frame=frame,
            cloud=cloud,
            exact=self.scene.landmarks.copy(),
            next_class=self.scene.next_class(),
            next_s=float(self.scene.next_s),
        )

    def click(self, observation: Observation) -> tuple[np.ndarray, bool]:
        """The simulated surgeon's five clicks in ``observation.cloud`` (scene frame, (5, 3)),
        and whether they passed validation (else the exact landmarks are returned)."""
        from dkmp.sim.surgery import click_landmarks

        return click_landmarks(
            observation.cloud,
            observation.exact,
            self.scene.camera,
            self._click_rng,
            self.click_scale,
        )

    def predict(self, policy: DKMPPolicy, landmarks: np.ndarray) -> Assistance:
        """DKMP's retraction for ``landmarks`` (scene frame, (5, 3)), ready for the robot."""
        points = np.asarray(landmarks, float)
        t0 = time.perf_counter()
        prediction = policy.predict(points)
        seconds = time.perf_counter() - t0
        tool_scene = self.base_from_scene.inverse().apply(self.held_position())
        mean = np.asarray(prediction.mean)
        trajectory = trim_settling_tail(mean - mean[0] + tool_scene)
        return Assistance(
            landmarks=points,
            prediction=prediction,
            trajectory_scene=trajectory,
            trajectory_base=self.base_from_scene.apply(trajectory, frame="scene"),
            predict_seconds=seconds,
            shift_m=_exact.norm(tool_scene - mean[0]),
        )

    def held_position(self) -> np.ndarray:
        """Where the arm's controller holds the tool now (base frame, (3,)): its goal, which
        the measured tip follows within micrometres (see the module docstring)."""
        return self.robot.commanded_position()

    def execute(
        self,
        assistance: Assistance,
        trigger: Trigger,
        allow_ood: bool = False,
        confirm_timeout: float | None = None,
        watch: Callable[[], None] | None = None,
    ) -> Outcome:
        """Run ``assistance`` on the Panda once ``trigger`` confirms (see
        :class:`dkmp.robot.control.executor.Executor`).  A scene outside the model's training
        envelope is refused (nothing moves) unless ``allow_ood``.  ``watch`` (optional) is
        called after every control period, in this thread, when the scene may be read (a
        live view; :class:`dkmp.robot.watched.WatchedRobot`)."""
        robot = self.robot if watch is None else WatchedRobot(self.robot, watch)
        executor = Executor(robot, self.safety, trigger, confirm_timeout)
        self._retraction_start = self.scene.grasper_position()
        if not assistance.in_distribution and not allow_ood:
            return executor.refuse(
                assistance.trajectory_base,
                f"the scene lies outside the model's training envelope "
                f"({assistance.prediction.verdict.message()})",
            )
        if assistance.shift_m > self.safety.max_shift:
            return executor.refuse(
                assistance.trajectory_base,
                f"the prediction starts {assistance.shift_m * 1e3:.1f} mm from the tool (at "
                f"most {self.safety.max_shift * 1e3:.0f} mm): is the grasp landmark or the "
                "calibration off?",
            )
        return executor.execute(assistance.trajectory_base)

    def run_guide(
        self, guide: Guide, trigger: Trigger, watch: Callable[[], None] | None = None
    ) -> Outcome:
        """Stream ``guide`` (a teleoperator's, say) on the Panda under the scenario's safety
        configuration (:meth:`dkmp.robot.control.executor.Executor.run`); the retraction then
        counts as this step's for :meth:`next_step`."""
        robot = self.robot if watch is None else WatchedRobot(self.robot, watch)
        self._retraction_start = self.scene.grasper_position()
        return Executor(robot, self.safety, trigger).run(guide)

    def settle(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass with the arm holding (the pause before a
        retry: the held tissue and the arm's controller come to rest as they would while the
        surgeon decides)."""
        from dkmp._validate import check_real

        self.scene.settle(check_real("seconds", seconds, 0.0, 60.0))

    def to_scene(self, points: np.ndarray) -> np.ndarray:
        """Base-frame points (..., 3) in the scene frame."""
        return self.base_from_scene.inverse().apply(points, frame="base")

    def cut(self, s: float | None = None) -> dict[str, Any]:
        """The surgeon cuts at ``s`` (0..1 along the line; default the next dissection point)
        while the tissue is held; returns the force before and after (N), the released
        attachment vertices, the progress after it and the simulation time of the cut (s)."""
        from dkmp._validate import check_real
        from dkmp.sim.surgery import CUT_HOLD_TIME

        where = None if s is None else check_real("s", s, 0.0, 1.0)
        step = self.plan.steps[min(self.step, self.steps_planned - 1)]
        before = float(np.linalg.norm(self.scene.tissue_force()))
        at = self.scene.time
        released = self.scene.cut(where, half_width=step.cut_half_width)
        self.scene.settle(CUT_HOLD_TIME)
        after = float(np.linalg.norm(self.scene.tissue_force()))
        return {
            "time_s": at,
            "s": float(self.scene.next_s if where is None else where),
            "force_before_cut_N": before,
            "force_after_cut_N": after,
            "cut_vertices": [int(v) for v in released],
            "progress": self.scene.progress(),
        }

    @property
    def separated(self) -> bool:
        """Whether the gallbladder has come off the liver bed (nothing left to dissect)."""
        return bool(self.scene.progress() >= 1.0)

    def next_step(self) -> bool:
        """Ease off, let go, grasp again for the next planned step; False when the plan is done
        or the gallbladder is separated (the arm then holds where it let go)."""
        from dkmp.sim.scene import GRASP_SETTLE_TIME
        from dkmp.sim.surgery import RELAX_HEIGHT, RELAX_TIME, relax_and_release

        start = (
            self._retraction_start
            if self._retraction_start is not None
            else self.scene.grasper_position()
        )
        # The arm's controller approaches a distant goal at its own top speed: give the ease
        # back the time it needs (the demonstrators' grasper is faster), and a little more.
        target = start + np.array([0.0, 0.0, RELAX_HEIGHT])
        distance = float(np.linalg.norm(target - self.scene.grasper_position()))
        seconds = max(RELAX_TIME, 1.5 * distance / self.robot.panda.config.max_speed)
        relax_and_release(self.scene, start, seconds)
        self._retraction_start = None
        if self.step + 1 >= self.steps_planned or self.separated:
            return False
        self.step += 1
        step = self.plan.steps[self.step]
        self.scene.grasp(self.scene.grasp_vertex_for(step.grasp_u, step.grasp_fraction))
        self.scene.settle(GRASP_SETTLE_TIME)
        self._prepare(self.step)
        return True

    def state(self) -> dict[str, Any]:
        """The scene parameters behind this step (hidden from the methods; for the record)."""
        from dkmp.sim.surgery import hidden_state

        k = min(self.step, self.steps_planned - 1)
        return hidden_state(self.scene, self.plan, k, self.plan.steps[k])

    def close(self) -> None:
        self.scene.close()

    def __enter__(self) -> AssistedSurgery:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
