"""DKMP as one object: landmarks → features (Eq. 1) → endpoint (Eq. 2) → conditioned ProMP.

The ProMP is learned by EM on the training trajectories; the endpoint network on the features
and endpoints of the training demonstrations.  A prediction conditions the ProMP on the grasp
point at phase 0 (the trajectory starts where the grasper holds the gallbladder) and on the
predicted endpoint at phase 1, and returns the mean trajectory with its covariance band.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from dkmp.data import Demonstration
from dkmp.endpoint import (
    EndpointNet,
    EndpointNetConfig,
    NumpyEndpointNet,
    Standardizer,
    TrainingConfig,
    TrainingHistory,
    train_endpoint_net,
)
from dkmp.errors import InputError, ModelFileError
from dkmp.landmarks import FEATURE_NAMES, LANDMARK_NAMES, Landmarks, compute_features
from dkmp.persist import load_model_dir, require_arrays, save_model_dir
from dkmp.promp import ProMP, WeightDistribution

MODEL_KIND = "dkmp-policy"
MODEL_VERSION = 1
GRASP = LANDMARK_NAMES.index("grasp")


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
        EM stopping rule (see :class:`dkmp.promp.ProMP`).
    prior_weight_var : float
        Scale of the regularising prior on the weight covariance, m².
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
    """

    n_basis: int = 10
    basis_width: float | None = None
    em_max_iter: int = 100
    em_tol: float = 1e-4
    prior_weight_var: float = 1e-6
    n_steps: int = 100
    start_std: float = 1e-4
    end_std: float = 1e-3
    frame: Literal["grasp", "world"] = "grasp"
    network: EndpointNetConfig = field(default_factory=EndpointNetConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)

    def __post_init__(self) -> None:
        if self.frame not in ("grasp", "world"):
            raise InputError(f"frame: expected 'grasp' or 'world', got {self.frame!r}")
        if not isinstance(self.n_steps, int) or self.n_steps < 2:
            raise InputError(f"n_steps: expected an integer >= 2, got {self.n_steps!r}")
        for name in ("start_std", "end_std"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive number, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DKMPConfig:
        d = dict(d)
        try:
            net = EndpointNetConfig(**d.pop("network"))
            training = TrainingConfig(**d.pop("training"))
            return cls(network=net, training=training, **d)
        except (TypeError, KeyError, InputError) as exc:
            raise ModelFileError(f"model config: unexpected content ({exc})") from None


@dataclass(frozen=True, eq=False)
class Prediction:
    """A predicted retraction.

    Attributes
    ----------
    phases : ndarray, shape (T,)
    mean : ndarray, shape (N, T, 3) or (T, 3)
        Mean trajectory, metres; starts at the grasp point, ends at ``endpoint``.
    endpoint : ndarray, shape (N, 3) or (3,)
        Endpoint predicted by the network.
    features : ndarray, shape (N, 7, 3) or (7, 3)
        The Eq. 1 features the network saw.
    weights : WeightDistribution
        The conditioned weight distribution, in the model frame (add ``origin``).
    origin : ndarray, shape (N, 3) or (3,)
        Origin of the model frame in the world: the grasp point, or zero (``DKMPConfig.frame``).
    """

    phases: np.ndarray
    mean: np.ndarray
    endpoint: np.ndarray
    features: np.ndarray
    weights: WeightDistribution
    origin: np.ndarray

    def sample_trajectories(
        self, n_samples: int, random_state: int | np.random.Generator | None
    ) -> np.ndarray:
        """Trajectories drawn from the conditioned ProMP, shape (n_samples, [N,] T, 3)."""
        drawn = self.weights.sample_trajectories(self.phases, n_samples, random_state)
        return drawn + self.origin[..., None, :]

    @property
    def cov(self) -> np.ndarray:
        """Per-step covariance of the conditioned ProMP, shape (T, 3, 3).

        The same for every case of a batch, since the conditioning uncertainties are fixed;
        computed when asked for, so a prediction that needs only the mean does not pay for it.
        """
        return self.weights.covariance_trajectory(self.phases)

    @property
    def std(self) -> np.ndarray:
        """Per-axis standard deviation band, shape (T, 3)."""
        return np.sqrt(np.clip(np.diagonal(self.cov, axis1=-2, axis2=-1), 0.0, None))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready view (single prediction or batch)."""
        return {
            "phases": self.phases.tolist(),
            "trajectory": self.mean.tolist(),
            "std": self.std.tolist(),
            "endpoint": self.endpoint.tolist(),
            "features": {
                name: self.features[..., k, :].tolist() for k, name in enumerate(FEATURE_NAMES)
            },
            "units": "metres",
        }


def _landmark_array(landmarks: Landmarks | np.ndarray | Sequence) -> np.ndarray:
    if isinstance(landmarks, Landmarks):
        return landmarks.as_array()
    if isinstance(landmarks, Sequence) and landmarks and isinstance(landmarks[0], Landmarks):
        return np.stack([lm.as_array() for lm in landmarks])
    return np.asarray(landmarks, dtype=float)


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
            Training and validation demonstrations (the validation set selects the epoch).

        Returns
        -------
        self
        """
        if len(train) < 2 or len(val) < 1:
            raise InputError(
                f"train/val: need at least 2 training and 1 validation demonstrations, got "
                f"{len(train)} and {len(val)}"
            )
        cfg = self.config
        self.promp = ProMP(
            3,
            cfg.n_basis,
            cfg.basis_width,
            max_iter=cfg.em_max_iter,
            tol=cfg.em_tol,
            prior_weight_var=cfg.prior_weight_var,
        )
        train_pts = np.stack([d.landmarks for d in train])
        val_pts = np.stack([d.landmarks for d in val])
        origins = self._origin(train_pts)
        self.promp.fit([d.positions - o for d, o in zip(train, origins)], [d.time for d in train])
        x_train = compute_features(train_pts).reshape(len(train), -1)
        x_val = compute_features(val_pts).reshape(len(val), -1)
        y_train = np.stack([d.positions[-1] for d in train]) - origins
        y_val = np.stack([d.positions[-1] for d in val]) - self._origin(val_pts)
        net, self.x_scaler, self.y_scaler, self.history = train_endpoint_net(
            x_train, y_train, x_val, y_val, cfg.network, cfg.training
        )
        self.net = NumpyEndpointNet.from_torch(net)
        self._torch_state = {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}
        self._prepare()
        self.training_summary = {
            "n_train": len(train),
            "n_val": len(val),
            "em_iterations": int(self.promp.n_iter_),
            "em_objective": float(self.promp.objective_[-1]),
            "best_epoch": self.history.best_epoch,
            "best_val_loss": self.history.best_val_loss,
            "epochs_run": len(self.history.train_loss),
            "training_seconds": self.history.seconds,
        }
        return self

    # -- prediction ---------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if self.promp is None or self.net is None:
            raise InputError("this DKMP policy is not trained; call fit() or load()")

    def _prepare(self) -> None:
        """Precompute the conditioning on (grasp point, endpoint) at phases (0, 1).

        Gain and conditioned covariance depend only on the fitted ProMP and the fixed start
        and end uncertainties, never on the landmarks; computing them once here (after fit
        and load, the only places the ProMP changes) leaves one matrix product per prediction.
        """
        cfg = self.config
        covs = np.stack([cfg.start_std**2 * np.eye(3), cfg.end_std**2 * np.eye(3)])
        self._conditioner = self.promp.conditioner(np.array([0.0, 1.0]), covs)
        # The mean trajectory at the default phases is affine in (grasp point, endpoint):
        # one matrix product per prediction instead of evaluating the basis each time.
        self._default_phases = np.linspace(0.0, 1.0, cfg.n_steps)
        self._traj_offset, self._traj_gain = self._conditioner.trajectory_map(self._default_phases)

    def predict_endpoint(self, landmarks: Landmarks | np.ndarray) -> np.ndarray:
        """Endpoint ``p_end = g_θ(f)`` for (5, 3) or (N, 5, 3) landmarks → (3,) or (N, 3)."""
        self._check_fitted()
        pts = _landmark_array(landmarks)
        feats = compute_features(pts)
        return self._network_endpoint(feats) + self._origin(pts)

    def _network_endpoint(self, feats: np.ndarray) -> np.ndarray:
        """``g_θ(f)`` in the model frame: (7, 3) → (3,) or (N, 7, 3) → (N, 3)."""
        x = feats.reshape(*feats.shape[:-2], -1)
        single = x.ndim == 1
        out = self.y_scaler.inverse(self.net(self.x_scaler.transform(x.reshape(-1, x.shape[-1]))))
        return out[0] if single else out

    def predict(self, landmarks: Landmarks | np.ndarray, n_steps: int | None = None) -> Prediction:
        """Predict the retraction trajectory for one scene or a batch.

        Parameters
        ----------
        landmarks : Landmarks, sequence of Landmarks, or array_like of shape (5, 3) / (N, 5, 3)
        n_steps : int, optional
            Trajectory points (default ``config.n_steps``).

        Returns
        -------
        Prediction
        """
        self._check_fitted()
        pts = _landmark_array(landmarks)
        feats = compute_features(pts)
        n_steps = self.config.n_steps if n_steps is None else int(n_steps)
        if n_steps < 2:
            raise InputError(f"n_steps: expected an integer >= 2, got {n_steps}")
        origin = self._origin(pts)
        end = self._network_endpoint(feats)  # model frame
        values = np.stack([pts[..., GRASP, :] - origin, end], axis=-2)  # (..., 2, 3)
        dist = self._conditioner(values)
        if n_steps == self.config.n_steps:
            z = self._default_phases
            flat = values.reshape(*values.shape[:-2], -1) @ self._traj_gain + self._traj_offset
            mean = flat.reshape(*flat.shape[:-1], n_steps, 3)
        else:
            z = np.linspace(0.0, 1.0, n_steps)
            mean = dist.mean_trajectory(z)
        mean += origin[..., None, :]  # in place: a fresh array either way
        return Prediction(
            phases=z,
            mean=mean,
            endpoint=end + origin,
            features=feats,
            weights=dist,
            origin=origin,
        )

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
        arrays.update({f"net.{k}": v for k, v in self._torch_state.items()})
        arrays.update(
            {
                "x_scaler.mean": self.x_scaler.mean,
                "x_scaler.std": self.x_scaler.std,
                "y_scaler.mean": self.y_scaler.mean,
                "y_scaler.std": self.y_scaler.std,
            }
        )
        desc = {
            "config": self.config.to_dict(),
            "promp_params": self.promp.get_params(),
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
                k: np.asarray(
                    v, dtype=np.float64 if k.startswith(("promp", "x_", "y_")) else np.float32
                )
                for k, v in arrays.items()
            },
            extra,
            force=force,
        )

    @classmethod
    def load(cls, directory: str | os.PathLike) -> DKMPPolicy:
        """Load a policy written by :meth:`save`; raises :class:`ModelFileError` if invalid."""
        desc, arrays = load_model_dir(directory, MODEL_KIND, MODEL_VERSION)
        if "config" not in desc or "promp_params" not in desc:
            raise ModelFileError(f"{directory}: model.json lacks 'config' or 'promp_params'")
        config = DKMPConfig.from_dict(desc["config"])
        policy = cls(config)
        k = 3 * config.n_basis
        require_arrays(
            arrays,
            {
                "promp.mean": (k,),
                "promp.cov": (k, k),
                "promp.noise_var": (1,),
                "x_scaler.mean": (21,),
                "x_scaler.std": (21,),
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
                    for n in ("mean", "cov", "noise_var", "objective")
                    if f"promp.{n}" in arrays
                },
            )
        except (TypeError, InputError) as exc:
            raise ModelFileError(f"{directory}: bad ProMP description ({exc})") from None
        net = EndpointNet(config.network)
        state = {k[4:]: v for k, v in arrays.items() if k.startswith("net.")}
        expected = net.state_dict()
        require_arrays(state, {k: tuple(v.shape) for k, v in expected.items()}, str(directory))
        import torch

        net.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in state.items()})
        net.eval()
        policy._torch_state = state
        policy.net = NumpyEndpointNet.from_torch(net)
        policy.x_scaler = Standardizer(arrays["x_scaler.mean"], arrays["x_scaler.std"])
        policy.y_scaler = Standardizer(arrays["y_scaler.mean"], arrays["y_scaler.std"])
        policy.training_summary = dict(desc.get("training", {}))
        policy._prepare()
        curve = os.path.join(directory, "training_curve.json")
        if os.path.isfile(curve):
            try:
                policy.history = TrainingHistory(**json.loads(open(curve).read()))
            except (json.JSONDecodeError, TypeError):
                policy.history = None
        return policy

    def torch_network(self) -> EndpointNet:
        """The endpoint network as a torch module (for attribution or fine-tuning)."""
        self._check_fitted()
        import torch

        net = EndpointNet(self.config.network)
        net.load_state_dict(
            {k: torch.from_numpy(np.array(v)) for k, v in self._torch_state.items()}
        )
        return net.eval()
