"""The paper's metrics: the endpoint error (Eq. 3), the trajectory error (Eq. 4), the direction
rating, and the confidence interval of a mean over repetitions.

Errors are computed in metres and reported in millimetres.  The tables and plots made of them
are :mod:`dkmp.experiments.plots`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from dkmp.data import CLASSES, Demonstration
from dkmp.errors import InputError
from dkmp.landmarks import GRASP
from dkmp.model.promp import resample

#: Metres to millimetres, for reports.
MM = 1000.0


def _check_pair(pred: np.ndarray, true: np.ndarray, ndim: int, what: str) -> None:
    if pred.shape != true.shape or pred.ndim != ndim or pred.shape[-1] != 3:
        raise InputError(
            f"{what}: predicted and demonstrated arrays must have the same shape "
            f"({'(N, 3)' if ndim == 2 else '(N, T, 3)'}), got {pred.shape} and {true.shape}"
        )


def endpoint_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean endpoint distances of Eq. 3, one per case.

    Parameters
    ----------
    pred, true : ndarray, shape (N, 3)

    Returns
    -------
    ndarray, shape (N,)
        ``|p_end,p,i - p_end,d,i|``; Eq. 3's ``p`` is their mean.
    """
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    _check_pair(pred, true, 2, "endpoints")
    return np.linalg.norm(pred - true, axis=-1)


def trajectory_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean point distances of Eq. 4 for trajectories at the same phases.

    Parameters
    ----------
    pred, true : ndarray, shape (N, T, 3)

    Returns
    -------
    ndarray, shape (N, T)
        Eq. 4's ``τ`` is their mean over all N·T points.
    """
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    _check_pair(pred, true, 3, "trajectories")
    return np.linalg.norm(pred - true, axis=-1)


@dataclass(frozen=True)
class DirectionRule:
    """When a retraction goes the way the paper prescribes (Sec. III.D).

    With ``d`` the retraction's displacement (end point minus grasp point), a retraction
    succeeds when it is

    * cranial: ``d_y >= min_cranial`` (towards the back, tensioning the dissection line),
    * ventral: ``d_z >= min_ventral`` (lifting the gallbladder off the liver bed),
    * lateral in the sense of the class of the next dissection point: a *left* next point
      needs a pull to the right, ``d_x >= lateral``; a *right* one a pull to the left,
      ``d_x <= -lateral``; a *middle* one a pull towards the middle, ``|d_x| < lateral``.

    In the paper a medical expert rated the plotted trajectories; this rule makes that rating
    reproducible.  Thresholds are in metres.
    """

    min_cranial: float = 0.005
    min_ventral: float = 0.005
    lateral: float = 0.010

    def rate(self, grasp: np.ndarray, end: np.ndarray, next_classes: Sequence[str]) -> np.ndarray:
        """Success per case.

        Parameters
        ----------
        grasp, end : ndarray, shape (N, 3)
        next_classes : sequence of str, length N

        Returns
        -------
        ndarray of bool, shape (N,)
        """
        grasp, end = np.asarray(grasp, float), np.asarray(end, float)
        _check_pair(end, grasp, 2, "grasp/end points")
        cranial, ventral, lateral = self.parts(end - grasp, next_classes)
        return cranial & ventral & lateral

    def parts(
        self, displacement: np.ndarray, next_classes: Sequence[str]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rule's three conditions per case: cranial, ventral, lateral.

        Parameters
        ----------
        displacement : ndarray, shape (N, 3)
            End point minus grasp point.
        next_classes : sequence of str, length N

        Returns
        -------
        tuple of three ndarrays of bool, shape (N,)
        """
        d = np.asarray(displacement, float)
        classes = np.asarray(next_classes)
        if classes.shape != (d.shape[0],) or not np.isin(classes, CLASSES).all():
            raise InputError(
                f"next_classes: expected {d.shape[0]} values from {', '.join(CLASSES)}"
            )
        lateral_ok = np.where(
            classes == "left",
            d[:, 0] >= self.lateral,
            np.where(classes == "right", d[:, 0] <= -self.lateral, np.abs(d[:, 0]) < self.lateral),
        )
        return d[:, 1] >= self.min_cranial, d[:, 2] >= self.min_ventral, lateral_ok


#: The numbers of :class:`Metrics` besides ``n``, in table order.
METRIC_COLUMNS: tuple[str, ...] = (
    "endpoint_mm",
    "endpoint_std_mm",
    "trajectory_mm",
    "trajectory_std_mm",
    "success_rate",
    "demo_success_rate",
)


@dataclass(frozen=True)
class Metrics:
    """Table-I metrics of one method in one setting (millimetres, rate in 0..1)."""

    n: int
    endpoint_mm: float
    endpoint_std_mm: float
    trajectory_mm: float
    trajectory_std_mm: float
    success_rate: float
    demo_success_rate: float

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    def cell(self) -> str:
        """``p ± σ_p / τ ± σ_τ`` as in Table I."""
        return (
            f"{self.endpoint_mm:.1f} ± {self.endpoint_std_mm:.1f} / "
            f"{self.trajectory_mm:.1f} ± {self.trajectory_std_mm:.1f}"
        )


def demonstrated_trajectories(demos: Sequence[Demonstration], n_steps: int) -> np.ndarray:
    """Demonstrations resampled at ``n_steps`` equally spaced phases, shape (N, n_steps, 3)."""
    return np.stack([resample(d.time, d.positions, n_steps) for d in demos])


def evaluate_trajectories(
    pred: np.ndarray, demos: Sequence[Demonstration], rule: DirectionRule = DirectionRule()
) -> Metrics:
    """Compare predicted trajectories with the demonstrations of the same scenes.

    Parameters
    ----------
    pred : ndarray, shape (N, T, 3)
        Predicted positions at phases ``linspace(0, 1, T)``.
    demos : sequence of Demonstration, length N

    Returns
    -------
    Metrics
        Eq. 3 (endpoint: mean and std over cases), Eq. 4 (trajectory: mean and std over all
        points), the direction success rate of the predictions, and — as a check of the data —
        that of the demonstrations themselves.
    """
    pred = np.asarray(pred, float)
    if pred.ndim != 3 or pred.shape[0] != len(demos):
        raise InputError(f"pred: expected shape ({len(demos)}, T, 3), got {pred.shape}")
    true = demonstrated_trajectories(demos, pred.shape[1])
    e_end = endpoint_errors(pred[:, -1], true[:, -1])
    e_traj = trajectory_errors(pred, true)
    grasp = np.stack([d.landmarks[GRASP] for d in demos])
    classes = [d.next_class for d in demos]
    ok = rule.rate(grasp, pred[:, -1], classes)
    demo_ok = rule.rate(grasp, true[:, -1], classes)
    return Metrics(
        n=len(demos),
        endpoint_mm=float(e_end.mean() * MM),
        endpoint_std_mm=float(e_end.std() * MM),
        trajectory_mm=float(e_traj.mean() * MM),
        trajectory_std_mm=float(e_traj.std() * MM),
        success_rate=float(ok.mean()),
        demo_success_rate=float(demo_ok.mean()),
    )


def t_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean and half-width of the Student-t confidence interval of the mean.

    ``mean ± t_{(1+level)/2, n-1} · s / √n`` with ``s`` the sample standard deviation (ddof 1)
    of the ``n`` values — e.g. one number per seed of a repeated experiment.

    Parameters
    ----------
    values : sequence of float, length n >= 1
    level : float
        Confidence level in (0, 1).

    Returns
    -------
    mean : float
    half_width : float
        NaN for a single value (no spread to estimate).
    """
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size == 0 or not np.isfinite(arr).all():
        raise InputError(f"values: expected one or more finite numbers, got {values!r}")
    if not (isinstance(level, int | float) and 0 < level < 1):
        raise InputError(f"level: expected a confidence level in (0, 1), got {level!r}")
    if arr.size < 2:
        return float(arr[0]), float("nan")
    from scipy.stats import t

    half = t.ppf(0.5 + level / 2, arr.size - 1) * arr.std(ddof=1) / np.sqrt(arr.size)
    return float(arr.mean()), float(half)
