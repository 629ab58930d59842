"""What the surgeon's screen operates on: a live simulated surgery, or a recorded scene.

* :class:`LiveSource` — one :class:`dkmp.assist.assisted.AssistedSurgery` with the simulated
  Panda holding the gallbladder: the page shows the camera's cloud, the confirm runs the
  force-limited executor, the cut and the next step follow on the same tissue.
* :class:`RecordedSource` — one demonstration of a dataset file (its point cloud and image):
  the landmarks are picked and the prediction is shown beside the demonstrated retraction,
  but there is no robot, so nothing is executed.

Each :class:`View` also carries what a landmark proposer (:mod:`dkmp.perception.proposal`) needs to
pre-fill the landmarks: the segmentation (the live camera's image, or the one the dataset
stored) and the camera that took it (:func:`propose_view`).

Every method that touches the simulation must run in one thread (MuJoCo's renderer is bound to
the thread that made it): the app calls them from its single worker thread.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.landmarks import GRASP


@dataclass(frozen=True, eq=False)
class View:
    """One step's scene as the page shows it (scene frame).

    Attributes
    ----------
    step : int
        Index of the retraction in the surgery (0 for a recorded scene).
    cloud : ndarray, shape (P, 6)
        x, y, z (m), r, g, b (0..1).
    image : ndarray, shape (H, W, 3), uint8, or None
        The camera's RGB image.
    exact : ndarray, shape (5, 3), or None
        The true landmarks where known (simulation), to report how far the clicks landed.
    next_class : str or None
        Class of the next dissection point where known.
    camera_position, camera_target : ndarray, shape (3,)
        Where the page's view starts: the scene camera's pose.
    fov : float
        Its vertical field of view (rad).
    segmentation : ndarray of int, shape (h, w) or (P,), or None
        Object ids (:data:`dkmp.sim.objects.OBJECT_IDS`): a segmentation image taken with
        ``sensor``, or one label per point of ``cloud``; None where the scene has none.
    sensor : object or None
        The camera that measured ``cloud`` (a :class:`dkmp.perception.proposal.Camera`: position,
        width,
        height, project); None where unknown.
    """

    step: int
    cloud: np.ndarray
    image: np.ndarray | None
    exact: np.ndarray | None
    next_class: str | None
    camera_position: np.ndarray
    camera_target: np.ndarray
    fov: float
    segmentation: np.ndarray | None = None
    sensor: Any = None


def propose_view(view: View, proposer: Any = None, known: dict | None = None):
    """The landmark proposal for ``view`` (:class:`dkmp.perception.proposal.Proposal`).

    Parameters
    ----------
    view : View
    proposer : dkmp.perception.proposal.LandmarkProposer, optional
        Default :class:`dkmp.perception.proposal.GeometricProposer`.
    known : dict, optional
        Landmarks known for the scene (e.g. ``{"start": p}``, confirmed earlier in the same
        surgery).

    Raises
    ------
    InputError
        The proposer's complaint about the cloud, the segmentation or the camera.
    """
    from dkmp.perception.proposal import propose_landmarks

    camera = view.sensor
    segmentation = view.segmentation
    if segmentation is not None and np.ndim(segmentation) == 2 and camera is None:
        segmentation = None  # an image cannot be mapped onto the points without its camera
    return propose_landmarks(
        view.cloud, segmentation, camera, proposer=proposer, known=known or None
    )


@dataclass(frozen=True, eq=False)
class Plan:
    """A prediction ready to be shown (and, live, executed).

    Attributes
    ----------
    landmarks : ndarray, shape (5, 3)
    prediction : dkmp.model.policy.Prediction
    predict_seconds : float
        Wall time of the prediction.
    mean : ndarray, shape (T, 3)
        The policy's mean trajectory (from the clicked grasp point).
    cov : ndarray, shape (T, 3, 3)
        Its covariance per step.
    robot_path : ndarray, shape (T, 3), or None
        What the robot would follow: the mean shifted to start at the measured grasper.
    assistance : dkmp.assist.assisted.Assistance or None
        The live prediction as the executor takes it.
    """

    landmarks: np.ndarray
    prediction: Any
    predict_seconds: float
    mean: np.ndarray
    cov: np.ndarray
    robot_path: np.ndarray | None
    assistance: Any = None

    @property
    def verdict(self):
        return self.prediction.verdict

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (scene frame, metres)."""
        from dkmp.gui.text import predicted_direction

        pred = self.prediction
        return {
            "endpoint": np.asarray(pred.endpoint).tolist(),
            "endpoint_region_radius_m": float(np.asarray(pred.endpoint_radius)),
            "trajectory": self.mean.tolist(),
            "std": np.sqrt(np.clip(np.diagonal(self.cov, axis1=1, axis2=2), 0, None)).tolist(),
            "robot_path": None if self.robot_path is None else self.robot_path.tolist(),
            "verdict": pred.verdict.to_dict(),
            "verdict_message": pred.verdict.message(),
            "direction": predicted_direction(self.landmarks[GRASP], np.asarray(pred.endpoint)),
            "predict_ms": self.predict_seconds * 1e3,
        }


def _cov(prediction) -> np.ndarray:
    cov = np.asarray(prediction.cov)
    return cov.reshape(-1, *cov.shape[-3:])[0] if cov.ndim == 4 else cov


def _fov(camera) -> float:
    return math.radians(camera.fovy_deg)


class LiveSource:
    """A simulated surgery with the Panda assisting (see the module docstring).

    Parameters
    ----------
    scenario : str
    seed : int
    steps : int
        Retractions planned.
    """

    kind = "live"
    can_execute = True

    def __init__(self, scenario: str, seed: int = 0, steps: int = 6) -> None:
        from dkmp._validate import check_int
        from dkmp.scenario import check_scenario

        self.scenario = check_scenario(scenario)
        self.seed = check_int("seed", seed, 0, 2**32 - 1)
        self.steps = check_int("steps", steps, 1, 300)
        self.surgery = None

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "scenario": self.scenario,
            "seed": self.seed,
            "steps": self.steps,
        }

    @property
    def title(self) -> str:
        return f"live simulated {self.scenario} surgery (seed {self.seed}, {self.steps} steps)"

    def open(self) -> None:
        """Build the simulated scene and the robot (a few seconds)."""
        from dkmp.assist.assisted import AssistedSurgery

        if self.surgery is None:
            self.surgery = AssistedSurgery(self.scenario, seed=self.seed, steps=self.steps)

    def observe(self) -> View:
        self.open()
        obs = self.surgery.observe()
        cam = self.surgery.camera
        return View(
            step=obs.step,
            cloud=np.asarray(obs.cloud, float),
            image=np.asarray(obs.frame.rgb),
            exact=np.asarray(obs.exact, float),
            next_class=obs.next_class,
            camera_position=np.asarray(cam.position, float),
            camera_target=np.asarray(cam.target, float),
            fov=_fov(cam),
            segmentation=np.asarray(obs.frame.segmentation_full),
            sensor=cam,
        )

    def plan(self, policy, landmarks: np.ndarray) -> Plan:
        a = self.surgery.predict(policy, landmarks)
        return Plan(
            landmarks=np.asarray(landmarks, float),
            prediction=a.prediction,
            predict_seconds=a.predict_seconds,
            mean=np.asarray(a.prediction.mean, float),
            cov=_cov(a.prediction),
            robot_path=np.asarray(a.trajectory_scene, float),
            assistance=a,
        )

    def execute(self, plan: Plan, trigger, allow_ood: bool, watch=None):
        return self.surgery.execute(plan.assistance, trigger, allow_ood=allow_ood, watch=watch)

    def motion(self) -> tuple[np.ndarray, float, tuple[np.ndarray, np.ndarray]]:
        """Now (call between control periods): the grasper (3,), the wrist force magnitude
        (N) and the gallbladder's surface (vertices (V, 3), triangles (E, 3)), scene frame."""
        scene = self.surgery.scene
        force = float(self.surgery.robot.wrench().magnitude)
        return (
            scene.grasper_position(),
            force,
            (scene.vertex_positions(), np.asarray(scene.layout.triangles)),
        )

    def robot_time(self) -> float:
        return float(self.surgery.robot.time())

    def settle(self, seconds: float) -> None:
        """Simulated time passes with the arm holding (before a retry)."""
        self.surgery.settle(seconds)

    @property
    def force_limit(self) -> float:
        """The executor's force limit (N)."""
        return float(self.surgery.safety.force_limit)

    def to_scene(self, points: np.ndarray) -> np.ndarray:
        return self.surgery.to_scene(points)

    def cut(self) -> dict[str, Any]:
        return self.surgery.cut()

    def next_step(self) -> bool:
        return self.surgery.next_step()

    @property
    def step(self) -> int:
        return 0 if self.surgery is None else self.surgery.step

    def close(self) -> None:
        if self.surgery is not None:
            self.surgery.close()
            self.surgery = None


class RecordedSource:
    """One demonstration of a dataset file (see the module docstring).

    Parameters
    ----------
    path : path-like
        The dataset (HDF5, dkmp format) with point clouds.
    demo : int
        Index of the demonstration in the file.
    """

    kind = "recorded"
    can_execute = False

    def __init__(self, path: str | os.PathLike, demo: int = 0) -> None:
        from dkmp._validate import check_int

        self.path = Path(path)
        self.index = check_int("demo", demo, 0, 10**7)
        self.demo = None
        self.scenario: str | None = None
        self.camera: Any = None  # the dataset's camera (metadata), when it records one
        self._opening = threading.Lock()  # the model's loader may need the scenario too

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "scene": str(self.path), "demo": self.index}

    @property
    def title(self) -> str:
        return f"recorded scene {self.path.name}, demonstration {self.index}"

    def open(self) -> None:
        """Read the dataset (checked as :func:`dkmp.data.read_dataset` checks it)."""
        from dkmp.data import read_dataset

        with self._opening:
            if self.demo is None:
                self._read(read_dataset)

    def _read(self, read_dataset) -> None:
        from dkmp.errors import DemonstrationIndexError

        try:  # this scene's heavy fields only
            data = read_dataset(self.path, demos=[self.index])
        except DemonstrationIndexError as exc:
            n = exc.n_demos
            raise InputError(
                f"--demo: {self.path} holds {n} demonstrations (0..{n - 1}), got {self.index}"
            ) from None
        demo = data.demos[self.index]
        if len(demo.point_cloud) == 0:
            raise InputError(f"--scene {self.path}: demonstration {self.index} has no point cloud")
        self.demo, self.scenario = demo, demo.scenario
        try:
            from dkmp.experiments.proposal_eval import camera_from_metadata

            self.camera = camera_from_metadata(data.metadata)
        except Exception:  # noqa: BLE001 (no camera: the proposal leaves every landmark open)
            self.camera = None

    def observe(self) -> View:
        self.open()
        d = self.demo
        cloud = np.asarray(d.point_cloud, float)
        xyz = cloud[:, :3]
        centre = 0.5 * (xyz.min(axis=0) + xyz.max(axis=0))
        extent = float(np.ptp(xyz, axis=0).max())
        # Looking down and forward (cranially) at the cloud, as the scene camera does.
        position = centre + extent * np.array([0.0, -1.3, 1.7])
        image = np.asarray(d.image) if np.asarray(d.image).size else None
        exact = None if d.landmarks_exact is None else np.asarray(d.landmarks_exact, float)
        seg = None if d.segmentation is None else np.asarray(d.segmentation)
        return View(
            step=0,
            cloud=cloud,
            image=image,
            exact=exact,
            next_class=d.next_class,
            camera_position=position,
            camera_target=centre,
            fov=math.radians(50.0),
            segmentation=seg if seg is not None and seg.size else None,
            sensor=self.camera,
        )

    def plan(self, policy, landmarks: np.ndarray) -> Plan:
        points = np.asarray(landmarks, float)
        t0 = time.perf_counter()
        prediction = policy.predict(points)
        seconds = time.perf_counter() - t0
        return Plan(
            landmarks=points,
            prediction=prediction,
            predict_seconds=seconds,
            mean=np.asarray(prediction.mean, float),
            cov=_cov(prediction),
            robot_path=None,
        )

    @property
    def force_limit(self) -> float:
        from dkmp.scenario import force_limit

        return force_limit(self.scenario)

    @property
    def demonstrated(self) -> np.ndarray:
        """The recorded retraction's positions (T, 3)."""
        return np.asarray(self.demo.positions, float)

    @property
    def step(self) -> int:
        return 0

    def close(self) -> None:
        self.demo = None
