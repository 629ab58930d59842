"""DKMP as one object: landmarks → features (Eq. 1) → endpoint (Eq. 2) → conditioned ProMP.

The ProMP is learned by EM on the training trajectories; the endpoint network on the features
and endpoints of the training demonstrations.  A prediction conditions the ProMP on the grasp
point at phase 0 (the trajectory starts where the grasper holds the gallbladder) and on the
predicted endpoint at phase 1, and returns the mean trajectory with its covariance band.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from dkmp._validate import check_int, check_real
from dkmp.errors import DkmpError, InputError, ModelFileError, about
from dkmp.landmarks import (
    FEATURE_NAMES,
    GRASP,
    LANDMARK_NAMES,
    Landmarks,
    check_scenes,
    compute_features,
)
from dkmp.model.attribution import Attribution, integrated_gradients
from dkmp.model.endpoint import (
    EndpointNetConfig,
    FoldedNetwork,
    NumpyEndpointNet,
    Standardizer,
    TrainingConfig,
    TrainingHistory,
)
from dkmp.model.ood import EnvelopeConfig, Judgement, SceneEnvelope, Verdict
from dkmp.model.persist import load_model_dir, require_arrays, save_model_dir
from dkmp.model.promp import ProMP, ProMPConditioner, WeightDistribution
from dkmp.model.uncertainty import ConformalRegion

if TYPE_CHECKING:  # prediction needs numpy only: no h5py (data) and no torch at import
    from dkmp.data import Demonstration
    from dkmp.model.endpoint_train import EndpointNet

#: The constant input of the affine trajectory map for one scene (see ``_prepare``).
_ONE = np.ones(1)
_ONE.setflags(write=False)

#: Phases of the two conditions of a prediction: the grasp point (start) and the endpoint.
_ENDS = np.array([0.0, 1.0])
_ENDS.setflags(write=False)

#: What :meth:`DKMPPolicy._ends` gives a prediction: origin, start and endpoint ([N,] 3), and the
#: endpoint's standard deviation and region radius ((N,) or float).
_Ends = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | float, np.ndarray | float]

#: How the endpoint region is calibrated (stated beside its radius and coverage).
REGION_METHOD = "split-conformal on the validation split (dkmp.model.uncertainty)"
MODEL_KIND = "dkmp-policy"
#: Version 2: the ProMP's priors are relative to the data (``prior_weight_scale``).
MODEL_VERSION = 2


@dataclass(frozen=True)
class DKMPConfig:
    """Everything that defines a DKMP policy besides its learned weights.

    Parameters
    ----------
    n_basis : int
        ProMP basis functions per dimension (paper: 10, so 30 weights).
    basis_width : float or None
        Basis width in phase units (None: the centre spacing).
    em_max_iter, em_tol : int, float
        EM stopping rule (see :class:`dkmp.model.promp.ProMP`).
    prior_weight_scale : float
        Scale of the regularising prior on the weight covariance, relative to the spread of
        the training trajectories (see :class:`dkmp.model.promp.ProMP`; unit-free).
    n_steps : int
        Points of a predicted trajectory, at equally spaced phases.
    start_std, end_std : float
        Standard deviation (m) of the start (grasp point) and end (predicted endpoint) used
        for conditioning; small values pin the trajectory to them.
    frame : {"grasp", "world"}
        Where the learned quantities live.  ``"grasp"`` (default): the network regresses the
        endpoint minus the grasp point and the ProMP is learned on trajectories minus the grasp
        point, so a prediction moves with the scene (all 21 features are differences of
        landmarks and cannot tell where the scene lies in the robot frame).  ``"world"``: the
        absolute endpoint and absolute trajectories, as the paper writes them.
    network : EndpointNetConfig
    training : TrainingConfig
    envelope : EnvelopeConfig
        How the scene envelope (in-distribution score and plausibility checks) is fitted.
    endpoint_coverage : float
        Probability of the calibrated endpoint region (:mod:`dkmp.model.uncertainty`).
    """

    n_basis: int = 10
    basis_width: float | None = None
    em_max_iter: int = 100
    em_tol: float = 1e-4
    prior_weight_scale: float = 2e-3
    n_steps: int = 100
    start_std: float = 1e-4
    end_std: float = 1e-3
    frame: Literal["grasp", "world"] = "grasp"
    network: EndpointNetConfig = field(default_factory=EndpointNetConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    endpoint_coverage: float = 0.9

    def __post_init__(self) -> None:
        if self.frame not in ("grasp", "world"):
            raise InputError(f"frame: expected 'grasp' or 'world', got {self.frame!r}")
        check_int("n_basis", self.n_basis, 2, MAX_BASIS)
        if self.basis_width is not None:
            check_real("basis_width", self.basis_width, 0.0, 10.0, low_inclusive=False)
        check_int("em_max_iter", self.em_max_iter, 1, 100_000)
        check_real("em_tol", self.em_tol, 0.0, 1.0)
        check_real("prior_weight_scale", self.prior_weight_scale, 0.0, 1e3, low_inclusive=False)
        check_int("n_steps", self.n_steps, 2, MAX_STEPS)
        check_real("endpoint_coverage", self.endpoint_coverage, 0.5, 0.999)
        for name in ("start_std", "end_std"):
            check_real(name, getattr(self, name), 0.0, 1.0, low_inclusive=False)
        net = self.network
        if (net.n_inputs, net.n_outputs) != (21, 3):
            raise InputError(
                f"network: DKMP maps the 21 numbers of Eq. 1 to a 3-D endpoint; got n_inputs "
                f"{net.n_inputs} and n_outputs {net.n_outputs}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def make_promp(self) -> ProMP:
        """An unfitted 3-D ProMP with this configuration's basis and EM settings."""
        return ProMP(
            3,
            self.n_basis,
            self.basis_width,
            max_iter=self.em_max_iter,
            tol=self.em_tol,
            prior_weight_scale=self.prior_weight_scale,
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DKMPConfig:
        if not isinstance(d, dict):
            raise ModelFileError(f"model config: expected a JSON object, got {type(d).__name__}")
        d = dict(d)
        try:
            net = EndpointNetConfig(**_mapping(d.pop("network"), "network"))
            training = TrainingConfig(**_mapping(d.pop("training"), "training"))
            envelope = EnvelopeConfig(**_mapping(d.pop("envelope", {}), "envelope"))
            return cls(network=net, training=training, envelope=envelope, **d)
        except (TypeError, KeyError, InputError) as exc:
            raise ModelFileError(f"model config: unexpected content ({exc})") from None


#: Largest accepted number of basis functions per dimension and of trajectory points: far above
#: any sensible use, far below what would exhaust memory.
MAX_BASIS = 100
MAX_STEPS = 100_000


def _mapping(value: object, what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InputError(f"{what}: expected a JSON object, got {type(value).__name__}")
    return value


@dataclass(frozen=True, eq=False)
class Prediction:
    """A predicted retraction.

    The trajectory distribution is the ProMP conditioned on the grasp point (phase 0) and on
    an endpoint ``e ~ N(endpoint, endpoint_std² I)`` (phase 1).  The conditioned mean is affine
    in ``e`` (gain ``J`` per phase), so the trajectory's covariance is exactly
    ``Σ_cond(t) + (endpoint_std² − σ²) J_t J_tᵀ``, where ``Σ_cond`` is that of conditioning with
    the policy's own ``σ = end_std``: an uncertain endpoint widens the band towards the end.

    Attributes
    ----------
    phases : ndarray, shape (T,)
    mean : ndarray, shape (N, T, 3) or (T, 3)
        Mean trajectory, metres; starts at the grasp point, ends at ``endpoint``.
    endpoint : ndarray, shape (N, 3) or (3,)
        Endpoint predicted by the network.
    features : ndarray, shape (N, 7, 3) or (7, 3)
        The Eq. 1 features the network saw.
    origin : ndarray, shape (N, 3) or (3,)
        Origin of the model frame in the world: the grasp point, or zero (``DKMPConfig.frame``).
    start : ndarray, shape (N, 3) or (3,)
        The grasp point in the model frame, where the ProMP was conditioned to start (zero in
        the grasp frame).
    judgement : Judgement
        Whether each scene lies inside the training envelope (:mod:`dkmp.model.ood`):
        in-distribution
        scores, threshold and failed plausibility checks (see :attr:`verdict`).
    endpoint_std : float or ndarray, shape (N,)
        Per-axis standard deviation (m) of the endpoint: calibrated on the validation split
        (the Gaussian with the calibrated region's coverage radius), widened outside the
        envelope (see :meth:`DKMPPolicy.predict`).
    endpoint_radius : float or ndarray, shape (N,)
        Radius (m) of the calibrated region around the endpoint that holds the true endpoint
        with probability ``endpoint_coverage`` for in-distribution scenes
        (:mod:`dkmp.model.uncertainty`).
    endpoint_coverage : float
        That probability (the region's calibration level, e.g. 0.9): split-conformal on the
        validation split.
    conditioner : ProMPConditioner
        The conditioning at phases (0, 1) with the policy's start and end uncertainties.
    conditioned_end_std : float
        The end uncertainty ``σ`` of that conditioning (the policy's ``end_std``).
    """

    phases: np.ndarray
    mean: np.ndarray
    endpoint: np.ndarray
    features: np.ndarray
    origin: np.ndarray
    start: np.ndarray
    judgement: Judgement
    endpoint_std: float | np.ndarray
    endpoint_radius: float | np.ndarray
    endpoint_coverage: float
    conditioner: ProMPConditioner
    conditioned_end_std: float

    @property
    def single(self) -> bool:
        """One scene (arrays without the batch dimension)."""
        return self.endpoint.ndim == 1

    @property
    def verdict(self) -> Verdict | list[Verdict]:
        """The :class:`~dkmp.model.ood.Verdict` of the scene, or one per scene of a batch."""
        if self.single:
            return self.judgement.verdict(0)
        return [self.judgement.verdict(i) for i in range(len(self.judgement))]

    @property
    def in_distribution(self) -> bool | np.ndarray:
        """Inside the training envelope: a bool, or (N,) bools for a batch."""
        inside = self.judgement.in_distribution
        return bool(inside[0]) if self.single else inside

    @property
    def conditioned_on(self) -> np.ndarray:
        """Start and end the ProMP was conditioned on, model frame, shape ([N,] 2, 3)."""
        return np.stack([self.start, self.endpoint - self.origin], axis=-2)

    @property
    def weights(self) -> WeightDistribution:
        """The weight distribution conditioned on the endpoint with the policy's ``end_std``,
        model frame (add ``origin``); the extra endpoint spread is in :attr:`cov`."""
        return self.conditioner(self.conditioned_on)

    def _extra_variance(self) -> np.ndarray:
        """``endpoint_std² − σ²`` per case, shape ([N,]); zero inside the envelope."""
        return np.clip(np.square(self.endpoint_std) - self.conditioned_end_std**2, 0.0, None)

    def _endpoint_gain(self) -> np.ndarray:
        """``J_t``: how the mean at each phase moves with the endpoint, shape (T, 3, 3)."""
        _, gain = self.conditioner.trajectory_map(self.phases)  # (2·3, T·3)
        return gain[3:].reshape(3, -1, 3).transpose(1, 2, 0)  # J_t[a, b] = ∂mean_t[a] / ∂e[b]

    def sample_trajectories(
        self, n_samples: int, random_state: int | np.random.Generator | None
    ) -> np.ndarray:
        """Trajectories drawn from the prediction's distribution, (n_samples, [N,] T, 3)."""
        rng = np.random.default_rng(random_state)
        drawn = self.weights.sample_trajectories(self.phases, n_samples, rng)
        extra = np.sqrt(self._extra_variance())
        if np.any(extra > 0):
            shift = rng.standard_normal((n_samples, *np.shape(self.endpoint))) * extra[..., None]
            drawn = drawn + np.einsum("tab,s...b->s...ta", self._endpoint_gain(), shift)
        return drawn + self.origin[..., None, :]

    @property
    def cov(self) -> np.ndarray:
        """Per-step covariance, shape (T, 3, 3), or (N, T, 3, 3) when the endpoint spreads of
        a batch differ (some scene outside the envelope).  Computed when asked for, so a
        prediction that needs only the mean does not pay for it."""
        base = self.weights.covariance_trajectory(self.phases)
        extra = self._extra_variance()
        if not np.any(extra > 0):
            return base
        j = self._endpoint_gain()
        return base + np.multiply.outer(extra, np.einsum("tab,tcb->tac", j, j))

    @property
    def std(self) -> np.ndarray:
        """Per-axis standard deviation band, shape ([N,] T, 3)."""
        return np.sqrt(np.clip(np.diagonal(self.cov, axis1=-2, axis2=-1), 0.0, None))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view (single prediction or batch)."""
        verdicts = self.verdict if isinstance(self.verdict, list) else [self.verdict]
        judged = [v.to_dict() for v in verdicts]
        std = np.broadcast_to(self.std, self.mean.shape)
        return {
            "phases": self.phases.tolist(),
            "trajectory": self.mean.tolist(),
            "std": std.tolist(),
            "endpoint": self.endpoint.tolist(),
            "endpoint_std": np.asarray(self.endpoint_std).tolist(),
            "endpoint_region_radius": np.asarray(self.endpoint_radius).tolist(),
            # A radius is read with its level and how it was calibrated.
            "endpoint_region_coverage": self.endpoint_coverage,
            "endpoint_region_method": REGION_METHOD,
            "features": {
                name: self.features[..., k, :].tolist() for k, name in enumerate(FEATURE_NAMES)
            },
            "in_distribution": judged if isinstance(self.verdict, list) else judged[0],
            "units": "metres",
        }


def _landmark_array(landmarks: Landmarks | np.ndarray | Sequence) -> np.ndarray:
    """Landmarks as a float array (shape checked later); InputError if they are not numbers."""
    if isinstance(landmarks, Landmarks):
        return landmarks.as_array()
    if isinstance(landmarks, Sequence) and landmarks and isinstance(landmarks[0], Landmarks):
        return np.stack([lm.as_array() for lm in landmarks])
    try:
        return np.asarray(landmarks, dtype=float)
    except (TypeError, ValueError) as exc:  # the message of dkmp.landmarks.validate_landmarks
        raise InputError(
            f"landmarks: expected numbers of shape (5, 3) or (N, 5, 3): {exc}"
        ) from None


class DKMPPolicy:
    """Domain knowledge-informed movement primitive.

    Parameters
    ----------
    config : DKMPConfig

    Examples
    --------
    >>> policy = DKMPPolicy().fit(train_demos, val_demos)        # doctest: +SKIP
    >>> pred = policy.predict(landmarks)                         # (5, 3) → mean (100, 3)
    """

    def __init__(self, config: DKMPConfig | None = None) -> None:
        self.config = config or DKMPConfig()
        self.promp: ProMP | None = None
        self.net: NumpyEndpointNet | None = None
        self.x_scaler: Standardizer | None = None
        self.y_scaler: Standardizer | None = None
        self.envelope: SceneEnvelope | None = None
        self.calibration: ConformalRegion | None = None
        self.history: TrainingHistory | None = None
        self.training_summary: dict[str, Any] = {}

    name = "DKMP"

    # -- training -----------------------------------------------------------------------------

    def _origin(self, pts: np.ndarray) -> np.ndarray:
        """Origin of the model frame for landmarks (..., 5, 3): the grasp point, or zero."""
        grasp = pts[..., GRASP, :]
        return grasp if self.config.frame == "grasp" else np.zeros_like(grasp)

    def fit(self, train: Sequence[Demonstration], val: Sequence[Demonstration]) -> DKMPPolicy:
        """Learn the ProMP (EM on the training trajectories) and the endpoint network.

        Parameters
        ----------
        train, val : sequence of Demonstration
            Training and validation demonstrations (the validation set selects the epoch and
            calibrates the envelope and the endpoint region).

        Returns
        -------
        self
        """
        self._check_sizes(train, val)
        self._fit_promp(train)
        self._fit_network(train, val, start_from=None)
        return self

    def adapt(
        self,
        train: Sequence[Demonstration],
        val: Sequence[Demonstration],
        promp_demos: Sequence[Demonstration] | None = None,
    ) -> DKMPPolicy:
        """A copy of this policy adapted to new demonstrations (e.g. a few on a new tissue).

        The endpoint network is fine-tuned from this policy's weights on ``train`` (its input
        and output standardizers kept, so the weights keep their meaning), with ``val``
        selecting the epoch; the ProMP is re-fitted on ``promp_demos`` when given (for example
        the old and the new demonstrations together), else kept.  The envelope and the endpoint
        region are fitted and calibrated anew on the new demonstrations.

        Returns
        -------
        DKMPPolicy
            A new policy; this one is unchanged.
        """
        self._check_fitted()
        self._check_sizes(train, val)
        adapted = DKMPPolicy(self.config)
        if promp_demos is not None:
            adapted._fit_promp(promp_demos)
        else:
            adapted.promp = ProMP.from_state(self.promp.get_params(), self.promp.get_state())
        adapted.x_scaler, adapted.y_scaler = self.x_scaler, self.y_scaler
        adapted._fit_network(train, val, start_from=self.net)
        adapted.training_summary["adapted_from"] = dict(self.training_summary)
        return adapted

    @staticmethod
    def _check_sizes(train: Sequence[Demonstration], val: Sequence[Demonstration]) -> None:
        if len(train) < 2 or len(val) < 1:
            raise InputError(
                f"train/val: need at least 2 training and 1 validation demonstrations, got "
                f"{len(train)} and {len(val)}"
            )

    def _fit_promp(self, demos: Sequence[Demonstration]) -> None:
        """EM on the demonstrations' trajectories, in the model frame."""
        self.promp = self.config.make_promp()
        origins = self._origin(np.stack([d.landmarks for d in demos]))
        self.promp.fit([d.positions - o for d, o in zip(demos, origins)], [d.time for d in demos])

    def _fit_network(
        self,
        train: Sequence[Demonstration],
        val: Sequence[Demonstration],
        start_from: NumpyEndpointNet | None,
    ) -> None:
        """Train (or, from ``start_from`` and the current scalers, fine-tune) the endpoint
        network; then fit the envelope, check every parameter and calibrate the endpoint."""
        cfg = self.config
        train_pts = np.stack([d.landmarks for d in train])
        val_pts = np.stack([d.landmarks for d in val])
        x_train = compute_features(train_pts).reshape(len(train), -1)
        x_val = compute_features(val_pts).reshape(len(val), -1)
        y_train = np.stack([d.positions[-1] for d in train]) - self._origin(train_pts)
        y_val = np.stack([d.positions[-1] for d in val]) - self._origin(val_pts)
        training = _training_module()
        initial = None
        scalers = None
        if start_from is not None:
            initial = training.EndpointNet.from_numpy(start_from)
            scalers = (self.x_scaler, self.y_scaler)
        net, self.x_scaler, self.y_scaler, self.history = training.train_endpoint_net(
            x_train, y_train, x_val, y_val, cfg.network, cfg.training, initial, scalers
        )
        self.net = net.to_numpy()
        self.envelope = SceneEnvelope.fit(x_train, x_val, cfg.envelope)
        self._check_parameters("training")
        self._prepare()
        # The endpoint's uncertainty, calibrated on the validation scenes (never trained on).
        val_errors = np.linalg.norm(self._fast_net(x_val) - y_val, axis=1)
        self.calibration = ConformalRegion.fit(
            val_errors, self.envelope.scores(x_val), cfg.endpoint_coverage
        )
        self.training_summary = {
            "n_train": len(train),
            "n_val": len(val),
            "em_iterations": int(self.promp.n_iter_),
            "em_converged": bool(self.promp.converged_),
            "em_final_change": float(self.promp.final_change_),
            "em_objective": float(self.promp.objective_[-1]) if self.promp.n_iter_ else None,
            "best_epoch": self.history.best_epoch,
            "best_val_loss": self.history.best_val_loss,
            "epochs_run": len(self.history.train_loss),
            "training_seconds": self.history.seconds,
        }

    # -- prediction ---------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if self.promp is None or self.net is None:
            raise InputError("this DKMP policy is not trained; call fit() or load()")

    def _check_parameters(self, where: str) -> None:
        """Raise naming the parameter if any learned array is not finite (a demonstration with
        absurd values, or an edited model file), so nothing downstream meets a NaN."""
        arrays = {f"promp.{k}": v for k, v in self.promp.get_state().items() if k != "objective"}
        arrays.update({f"net.{k}": v for k, v in self.net.state_dict().items()})
        arrays.update(
            {
                "x_scaler.mean": self.x_scaler.mean,
                "x_scaler.std": self.x_scaler.std,
                "y_scaler.mean": self.y_scaler.mean,
                "y_scaler.std": self.y_scaler.std,
            }
        )
        bad = [name for name, value in arrays.items() if not np.isfinite(value).all()]
        if bad:
            raise DkmpError(
                f"{where}: the parameters {', '.join(bad[:4])} are not finite (NaN or inf); "
                "check the demonstrations for absurd values"
            )
        for name in ("x_scaler.std", "y_scaler.std"):
            if not (arrays[name] > 0).all():
                raise DkmpError(f"{where}: '{name}' has a zero or negative entry")
        if not (np.linalg.eigvalsh(self.promp.cov_) > 0).all() or self.promp.noise_var_ <= 0:
            raise DkmpError(
                f"{where}: the ProMP's covariance is not positive definite or its noise variance "
                "not positive"
            )

    def _prepare(self) -> None:
        """Derive the prediction path from the fitted parameters (after fit and load, the only
        places they change): the conditioning on (grasp point, endpoint) at phases (0, 1), the
        mean trajectory at the default phases as an affine map of those two points, and the
        network with its standardizers folded into the first and last layers."""
        cfg = self.config
        covs = np.stack([cfg.start_std**2 * np.eye(3), cfg.end_std**2 * np.eye(3)])
        self._conditioner = self.promp.conditioner(_ENDS, covs)
        self._default_phases = np.linspace(0.0, 1.0, cfg.n_steps)
        # Every prediction hands this array out as its ``phases``: read-only, so that changing
        # one prediction's phases cannot change the next one's.
        self._default_phases.setflags(write=False)
        # The conditioned mean at the default phases, in the world, is affine in the model-
        # frame endpoint e and the grasp point g:  offset + e G_end + g G_g,  where G_g is the
        # start gain (world frame: the ProMP starts at g) or the tiling that adds the origin g
        # to every point (grasp frame: the ProMP starts at zero).  One (N, 7) @ (7, T·3)
        # product with inputs [e, g, 1] writes the whole trajectory batch once.
        offset, gain = self._conditioner.trajectory_map(self._default_phases)
        if cfg.frame == "grasp":
            grasp_gain = np.tile(np.eye(3), cfg.n_steps)  # (3, T·3): adds g to every point
        else:
            grasp_gain = gain[:3]
        self._mean_map = np.vstack([gain[3:], grasp_gain, offset])
        self._mean_map.setflags(write=False)
        # A finite mean needs no test of its T·3 numbers per scene: |mean_j| <= |u|₂ c with
        # c = max_j Σ_k |M_kj|, so |u|₂² <= (1e300 / c)² for the inputs u = [e, g, 1] bounds
        # every point far below the largest float (NaN and inf fail the comparison).  A map
        # that is not finite itself gets a bound nothing passes: every mean is then tested.
        c = float(np.abs(self._mean_map).sum(axis=0).max())
        self._finite_inputs = min(1e300 / c, 1e150) ** 2 if math.isfinite(c) and c > 0 else -1.0
        self._fast_net = FoldedNetwork.build(self.net, self.x_scaler, self.y_scaler)

    def predict_endpoint(self, landmarks: Landmarks | np.ndarray) -> np.ndarray:
        """Endpoint ``p_end = g_θ(f)`` for (5, 3) or (N, 5, 3) landmarks → (3,) or (N, 3)."""
        self._check_fitted()
        pts = _landmark_array(landmarks)
        return self._network_endpoint(compute_features(pts)) + self._origin(pts)

    def _network_endpoint(self, feats: np.ndarray) -> np.ndarray:
        """``g_θ(f)`` in the model frame: (7, 3) → (3,) or (N, 7, 3) → (N, 3)."""
        x = feats.reshape(-1, feats.shape[-2] * feats.shape[-1])
        out = self._fast_net(x)
        return out[0] if feats.ndim == 2 else out

    def predict(self, landmarks: Landmarks | np.ndarray, n_steps: int | None = None) -> Prediction:
        """Predict the retraction trajectory for one scene or a batch.

        Every prediction is judged against the training envelope (:mod:`dkmp.model.ood`): its
        ``verdict`` holds the in-distribution score, the threshold and the failed plausibility
        checks.  Outside the envelope the endpoint is not trusted, and the band says so: the
        endpoint's standard deviation grows by the predicted displacement ``|p_end − p_grasp|``
        for every threshold-width the score lies beyond the envelope (and by at least one
        displacement when a plausibility check fails), so a far-off scene never gets a
        ±1 mm band.  Refusing such a prediction is the caller's decision (``dkmp predict``,
        the executor and the GUI refuse it unless overridden).

        Parameters
        ----------
        landmarks : Landmarks, sequence of Landmarks, or array_like of shape (5, 3) / (N, 5, 3)
        n_steps : int, optional
            Trajectory points (default ``config.n_steps``).

        Returns
        -------
        Prediction

        Raises
        ------
        InputError
            Invalid landmarks (named), or a prediction that is not finite.
        """
        self._check_fitted()
        scenes = check_scenes(_landmark_array(landmarks))
        if n_steps is not None:
            n_steps = check_int("n_steps", n_steps, 2, MAX_STEPS)
        default_steps = n_steps is None or n_steps == self.config.n_steps
        single = scenes.points.ndim == 2
        x = scenes.features.reshape(-1, 21)  # a view, rows of the check's product
        judgement = self.envelope.judge(x)
        if single and default_steps and judgement.all_inside:
            return self._predict_one(scenes.features, scenes.grasp, judgement)
        grasp = scenes.grasp.reshape(-1, 3)  # a new array, not the caller's landmarks
        # u = [e, g, 1] per scene, the input of the affine mean map (``_prepare``): the network
        # writes the endpoint e (model frame) straight into its first three columns.
        inputs = np.empty((x.shape[0], 7))
        end = self._fast_net(x, out=inputs[:, :3])
        inputs[:, 3:6] = grasp
        inputs[:, 6] = 1.0
        # Everything that reads the batch's small arrays comes before the mean trajectories,
        # whose 2.4 MB (a thousand scenes) push them out of the cache.
        ends = self._ends(end, grasp, judgement, judgement.scores)
        if default_steps:
            z = self._default_phases
            mean = self._affine_mean(inputs).reshape(-1, z.size, 3)
        else:
            origin, start = ends[:2]
            z = np.linspace(0.0, 1.0, n_steps)
            self._check_finite(end)  # before the conditioning refuses it with its own words
            mean = self._conditioner(np.stack([start, end], axis=1)).mean_trajectory(z)
            mean += origin[:, None, :]
            self._check_finite(mean)
        if single:  # the batch of one without its batch dimension
            mean, ends = mean[0], tuple(v[0] for v in ends)
        return self._prediction(z, mean, scenes.features, judgement, ends)

    def _predict_one(
        self, features: np.ndarray, grasp: np.ndarray, judgement: Judgement
    ) -> Prediction:
        """:meth:`predict` for one scene inside the envelope at the default phases: the same
        numbers, with fewer numpy calls and plain floats where numpy's per-call cost would
        dominate (the network's one-scene path, no batch dimension, the score as a float).

        Parameters
        ----------
        features : ndarray, shape (7, 3)
        grasp : ndarray, shape (3,)
        judgement : Judgement
            Of the scene, inside the envelope.
        """
        # u = [e, g, 1], the input of the affine mean map, with the network's float32 endpoint
        # (model frame) widened exactly to float64.
        u = np.concatenate((self._fast_net.one(features.reshape(-1)), grasp, _ONE))
        mean = self._affine_mean(u[None]).reshape(-1, 3)
        ends = self._ends(u[:3], u[3:6], judgement, judgement.scores.item())
        return self._prediction(self._default_phases, mean, features, judgement, ends)

    def _ends(
        self,
        end: np.ndarray,
        grasp: np.ndarray,
        judgement: Judgement,
        scores: np.ndarray | float,
    ) -> _Ends:
        """Where predictions start and end, and how far their endpoints are trusted: for one
        scene or a batch, the one place these formulas are written.

        The model frame's origin is the grasp point or zero (``DKMPConfig.frame``).  The
        endpoint's spread is the calibrated one (:mod:`dkmp.model.uncertainty`), never below
        ``end_std``; outside the envelope it grows by the predicted displacement
        ``|p_end − p_grasp|`` per threshold-width beyond it, at least one for a failed
        plausibility check (see :meth:`predict`).

        Parameters
        ----------
        end : ndarray, shape (N, 3) or (3,)
            The network's endpoints, model frame.
        grasp : ndarray, shape (N, 3) or (3,)
            The grasp points, world frame.
        judgement : Judgement
            Of the scenes; one scene (shape (3,)) must be inside the envelope.
        scores : ndarray, shape (N,), or float
            ``judgement.scores``; a float for one scene, whose arithmetic then needs no
            arrays (the same numbers, fewer numpy calls).

        Returns
        -------
        origin, start, endpoint : ndarray, shape (N, 3) or (3,)
            The model frame's origin (world), the start in the model frame, and the endpoint
            in the world.
        endpoint_std, endpoint_radius : ndarray, shape (N,), or float
        """
        if self.config.frame == "grasp":  # the model frame's origin; grasp − grasp is zero
            origin, start = grasp, np.zeros(grasp.shape)
        else:
            origin = np.zeros(grasp.shape)
            start = grasp - origin
        calibration = self.calibration
        radius = calibration.radius(scores)
        end_std = np.maximum(self.config.end_std, calibration.gaussian_std_of_radius(radius))
        if not judgement.all_inside:
            # Thresholds beyond the envelope, at least one for a failed check: zero inside it
            # (a score within the threshold has no excess), so only the outside is widened.
            widen = np.maximum(judgement.excess, judgement.failed.any(axis=1))
            step = end - start
            end_std = end_std + widen * np.sqrt(np.einsum("nk,nk->n", step, step))
        return origin, start, end + origin, end_std, radius

    def _prediction(
        self,
        phases: np.ndarray,
        mean: np.ndarray,
        features: np.ndarray,
        judgement: Judgement,
        ends: _Ends,
    ) -> Prediction:
        """The :class:`Prediction` of one scene (arrays without the batch dimension, the
        spreads as floats) or of a batch, from :meth:`_ends` and the mean trajectories."""
        origin, start, endpoint, end_std, radius = ends
        single = endpoint.ndim == 1
        return Prediction(
            phases=phases,
            mean=mean,
            endpoint=endpoint,
            features=features,
            origin=origin,
            start=start,
            judgement=judgement,
            endpoint_std=float(end_std) if single else end_std,
            endpoint_radius=float(radius) if single else radius,
            endpoint_coverage=float(self.calibration.coverage),
            conditioner=self._conditioner,
            conditioned_end_std=self.config.end_std,
        )

    def _affine_mean(self, inputs: np.ndarray) -> np.ndarray:
        """Mean trajectories at the default phases for inputs ``[e, g, 1]`` (N, 7) → (N, T·3),
        tested to be finite.

        A product with only seven terms per number is bound by memory: BLAS first zeroes the
        output, then adds into it, so a batch goes in blocks of :data:`_MEAN_CHUNK` scenes
        whose output stays in the cache between the two passes."""
        # Inputs within the bound of ``_prepare`` give a finite mean; others are tested, a
        # NaN or inf endpoint before the product (which would warn about it first).
        unbounded = not np.vdot(inputs, inputs) <= self._finite_inputs
        if unbounded:
            self._check_finite(inputs)
        n = inputs.shape[0]
        if n <= _MEAN_CHUNK:
            mean = inputs @ self._mean_map
        else:
            mean = np.empty((n, self._mean_map.shape[1]))
            for i in range(0, n, _MEAN_CHUNK):
                block = slice(i, i + _MEAN_CHUNK)
                np.matmul(inputs[block], self._mean_map, out=mean[block])
        if unbounded:
            self._check_finite(mean)
        return mean

    @staticmethod
    def _check_finite(values: np.ndarray) -> None:
        """Raise the InputError of a prediction that is not finite (endpoints or means)."""
        # The mean is affine in the endpoint: a NaN or inf there shows in every point of it.
        if not np.isfinite(values).all():
            raise InputError(
                "prediction: the network's endpoint or the trajectory is not finite for these "
                "landmarks (values far outside anything the model was trained on?)"
            )

    def explain(self, landmarks: Landmarks | np.ndarray) -> Attribution:
        """Why the network predicts this endpoint: exact integrated gradients of each feature
        vector from the mean training scene (see :mod:`dkmp.model.attribution`).

        Parameters
        ----------
        landmarks : Landmarks or array_like, shape (5, 3)

        Returns
        -------
        Attribution
            Contributions in the model frame (metres), summing to the endpoint minus the mean
            scene's endpoint; ``sentence()`` says it in words.
        """
        self._check_fitted()
        pts = _landmark_array(landmarks)
        if pts.ndim != 2:
            raise InputError(f"landmarks: explain() takes one scene (5, 3), got {pts.shape}")
        x = compute_features(pts).reshape(-1)
        return integrated_gradients(self.net, self.x_scaler, self.y_scaler, x, self.envelope.mean)

    def predict_trajectories(
        self, demos: Sequence[Demonstration], n_steps: int = 100
    ) -> np.ndarray:
        """Mean trajectories for the scenes of ``demos``, shape (N, n_steps, 3)."""
        pts = np.stack([d.landmarks for d in demos])
        return self.predict(pts, n_steps).mean

    # -- persistence --------------------------------------------------------------------------

    def save(self, directory: str | os.PathLike, force: bool = False) -> None:
        """Write the policy as ``model.json`` + ``weights.safetensors`` (+ training curve)."""
        self._check_fitted()
        arrays = {f"promp.{k}": v for k, v in self.promp.get_state().items()}
        arrays.update({f"net.{k}": v for k, v in self.net.state_dict().items()})
        arrays.update(
            {
                "x_scaler.mean": self.x_scaler.mean,
                "x_scaler.std": self.x_scaler.std,
                "y_scaler.mean": self.y_scaler.mean,
                "y_scaler.std": self.y_scaler.std,
            }
        )
        envelope_desc, envelope_arrays = self.envelope.get_state()
        arrays.update({f"envelope.{k}": v for k, v in envelope_arrays.items()})
        desc = {
            "config": self.config.to_dict(),
            "promp_params": self.promp.get_params(),
            "envelope": envelope_desc,
            "endpoint_calibration": self.calibration.to_dict(),
            "landmark_names": list(LANDMARK_NAMES),
            "feature_names": list(FEATURE_NAMES),
            "training": self.training_summary,
            "units": "metres",
        }
        extra = {}
        if self.history is not None:
            extra["training_curve.json"] = json.dumps(self.history.to_dict()) + "\n"
        save_model_dir(
            directory,
            MODEL_KIND,
            MODEL_VERSION,
            desc,
            {
                k: np.asarray(v, dtype=np.float32 if k.startswith("net.") else np.float64)
                for k, v in arrays.items()
            },
            extra,
            force=force,
        )

    @classmethod
    def load(cls, directory: str | os.PathLike) -> DKMPPolicy:
        """Load a policy written by :meth:`save`; raises :class:`ModelFileError` if invalid."""
        desc, arrays = load_model_dir(directory, MODEL_KIND, MODEL_VERSION)
        needed = ("config", "promp_params", "envelope", "endpoint_calibration")
        missing = [k for k in needed if k not in desc]
        if missing:
            raise ModelFileError(f"{directory}: model.json lacks {missing}")
        if not isinstance(desc["promp_params"], dict) or not isinstance(desc["envelope"], dict):
            raise ModelFileError(f"{directory}: 'promp_params' and 'envelope' must be objects")
        config = DKMPConfig.from_dict(desc["config"])
        policy = cls(config)
        k = 3 * config.n_basis
        n_in = config.network.n_inputs
        require_arrays(
            arrays,
            {
                "promp.mean": (k,),
                "promp.cov": (k, k),
                "promp.noise_var": (1,),
                "x_scaler.mean": (n_in,),
                "x_scaler.std": (n_in,),
                "y_scaler.mean": (3,),
                "y_scaler.std": (3,),
            },
            str(directory),
        )
        try:
            policy.promp = ProMP.from_state(
                desc["promp_params"],
                {
                    n: arrays[f"promp.{n}"]
                    for n in ("mean", "cov", "noise_var", "data_var", "objective")
                    if f"promp.{n}" in arrays
                },
            )
            policy.net = NumpyEndpointNet.from_state_dict(
                config.network, {k[4:]: v for k, v in arrays.items() if k.startswith("net.")}
            )
        except (TypeError, ValueError, InputError) as exc:
            raise ModelFileError(f"{directory}: bad model description or weights ({exc})") from None
        policy.x_scaler = Standardizer(arrays["x_scaler.mean"], arrays["x_scaler.std"])
        policy.y_scaler = Standardizer(arrays["y_scaler.mean"], arrays["y_scaler.std"])
        policy.envelope = SceneEnvelope.from_state(
            desc["envelope"],
            {k[9:]: v for k, v in arrays.items() if k.startswith("envelope.")},
            str(directory),
        )
        policy.calibration = ConformalRegion.from_dict(desc["endpoint_calibration"], str(directory))
        training = desc.get("training", {})
        policy.training_summary = dict(training) if isinstance(training, dict) else {}
        try:
            policy._check_parameters(str(directory))
        except DkmpError as exc:
            raise ModelFileError(str(exc)) from None
        policy._prepare()
        curve = os.path.join(directory, "training_curve.json")
        if os.path.isfile(curve):
            try:
                with open(curve) as f:
                    policy.history = TrainingHistory(**json.loads(f.read()))
            except (json.JSONDecodeError, TypeError, UnicodeDecodeError) as exc:
                # The curve is only for plots: the model loads, and the file is named once.
                warnings.warn(
                    f"{curve}: not a training curve ({type(exc).__name__}: {exc}); the model "
                    "loads without it",
                    RuntimeWarning,
                    stacklevel=2,
                )
                policy.history = None
        return policy

    def torch_network(self) -> EndpointNet:
        """The endpoint network as a torch module (for attribution or fine-tuning)."""
        self._check_fitted()
        return _training_module().EndpointNet.from_numpy(self.net)


def _training_module():
    """:mod:`dkmp.model.endpoint_train`, which needs torch: an optional extra, so that a robot PC
    can
    install dkmp and predict without it."""
    try:
        from dkmp.model import endpoint_train
    except ImportError as exc:
        raise DkmpError(
            f"training the endpoint network needs torch ({exc}); install it with "
            "pip install 'dkmp[train]'"
        ) from None
    return endpoint_train


#: Scenes per block of the mean map's product (see ``DKMPPolicy._affine_mean``).
_MEAN_CHUNK = 64


def load_policy(path: str | os.PathLike, option: str = "--model") -> DKMPPolicy:
    """The DKMP policy saved at ``path``, for an input named ``option`` (a command's): every
    error, a malformed file's included, is a :class:`ModelFileError` that names both."""
    path = Path(path)
    try:
        with about(option, path):
            return DKMPPolicy.load(path)
    except OSError as exc:
        raise ModelFileError(f"{option} {path}: cannot read it ({exc.strerror or exc})") from exc
    except (
        ValueError,
        TypeError,
        KeyError,
        IndexError,
        AttributeError,
        OverflowError,
        RecursionError,
        MemoryError,
    ) as exc:
        if isinstance(exc, DkmpError):
            raise
        raise ModelFileError(
            f"{option} {path}: not a valid dkmp model ({type(exc).__name__}: {exc})"
        ) from exc
