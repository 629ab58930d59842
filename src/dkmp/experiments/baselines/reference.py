"""Simple reference baselines on the 21 interpretable features of Eq. 1.

They show how much the endpoint network of DKMP (and DeepMP's image network) adds over
elementary predictors that see the same landmarks:

* :class:`NearestNeighbourBaseline` — the training demonstration whose features are closest,
  moved so that it starts at the query's grasping point;
* :class:`RidgeBaseline` — a linear (ridge) map from the features to the endpoint displacement
  ``p_end - p_grasp``, turned into a trajectory by conditioning the ProMP on the grasping point
  (phase 0) and the predicted endpoint (phase 1), as DKMP does (paper Sec. II.B);
* :class:`ProMPMeanBaseline` — the unconditioned ProMP mean movement, moved so that it starts
  at the grasping point (no use of the scene except the grasping point).

Features are the (7, 3) matrix of Eq. 1 flattened to 21 numbers and standardised with training
statistics.  All three implement the common baseline interface: ``fit(train, val)``,
``predict_trajectories(demos, n_steps)``, ``save(directory, force)`` and ``load(directory)``.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np

from dkmp.data import Demonstration
from dkmp.errors import InputError, ModelFileError
from dkmp.experiments.baselines._common import (
    check_demos,
    check_fit_data,
    check_n_steps,
    check_times,
    flat_features,
    grasp_points,
    phases,
    trajectory_lists,
)
from dkmp.model.endpoint import Standardizer
from dkmp.model.persist import load_model_dir, require_arrays, require_keys, save_model_dir
from dkmp.model.promp import ProMP, phase_from_time

#: Number of numbers in the flattened feature matrix of Eq. 1 (7 vectors of 3).
N_FEATURES = 21
#: Paper's ProMP: 10 normalized Gaussian basis functions per dimension (Sec. II.B).
PAPER_N_BASIS = 10
#: Ridge penalties tried on the validation split (features are standardised, so the grid is
#: relative to N; it spans "almost least squares" to "almost the mean").
DEFAULT_ALPHAS: tuple[float, ...] = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
#: Variance (m²) of the start and end conditions of the ProMP: (0.1 mm)², effectively exact.
CONDITION_VARIANCE = 1e-8
#: Phases of the two conditions: start (grasping point) and end (predicted endpoint).
_CONDITION_PHASES = np.array([0.0, 1.0])
#: Version 2: the stored ProMP has priors relative to the data (``prior_weight_scale``).
_FORMAT_VERSION = 2


def _not_fitted(name: str) -> InputError:
    return InputError(f"this {name} baseline is not fitted yet; call fit() or load()")


def _promp_arrays(promp: ProMP) -> dict[str, np.ndarray]:
    return {f"promp.{k}": v for k, v in promp.get_state().items()}


def _promp_from(meta: dict, arrays: dict[str, np.ndarray], what: str) -> ProMP:
    state = {k.removeprefix("promp."): v for k, v in arrays.items() if k.startswith("promp.")}
    try:
        return ProMP.from_state(meta["promp"], state)
    except (InputError, KeyError, TypeError) as exc:
        raise ModelFileError(f"{what}: the stored ProMP is invalid ({exc})") from None


def _promp_shapes(meta: dict, arrays: dict[str, np.ndarray], what: str) -> dict[str, tuple]:
    """Expected shapes of the ProMP arrays from the stored parameters."""
    try:
        k = int(meta["promp"]["n_dims"]) * int(meta["promp"]["n_basis"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{what}: the stored ProMP parameters are invalid ({exc})") from None
    n_obj = arrays.get("promp.objective", np.zeros(0)).shape
    return {
        "promp.mean": (k,),
        "promp.cov": (k, k),
        "promp.noise_var": (1,),
        "promp.data_var": (1,),
        "promp.objective": n_obj,
    }


# ---------------------------------------------------------------------------------------------
# Nearest neighbour


class NearestNeighbourBaseline:
    """The closest training demonstration in standardised feature space (Eq. 1), shifted.

    For a query the prediction is the demonstrated trajectory ``τ_j`` of the training
    demonstration ``j`` with the smallest Euclidean distance between standardised features,
    translated by ``p_grasp(query) - τ_j(0)`` so that it starts at the query's grasping point.
    Ties go to the earliest training demonstration.

    Attributes
    ----------
    standardizer_ : Standardizer
    train_features_ : ndarray, shape (N_train, 21)
        Standardised training features.
    """

    name = "nearest-neighbour"
    _format = "dkmp-baseline-nearest-neighbour"

    def fit(
        self, train: list[Demonstration], val: list[Demonstration] | None = None
    ) -> NearestNeighbourBaseline:
        """Store the training demonstrations; ``val`` is not used (accepted for the interface).

        Parameters
        ----------
        train : list of Demonstration
        val : list of Demonstration, optional

        Returns
        -------
        self
        """
        train = check_demos(train, "train")
        check_times(train, "train")
        feats = flat_features(train, "train")
        self.standardizer_ = Standardizer.fit(feats)
        self.train_features_ = self.standardizer_.transform(feats)
        # Raw trajectories on their own phase axes, so that a prediction at any n_steps is the
        # demonstration resampled exactly as dkmp.model.promp.resample does.
        self._phases = [phase_from_time(d.time) for d in train]
        self._positions = [np.array(d.positions, dtype=float) for d in train]
        return self

    def neighbours(self, demos: list[Demonstration]) -> np.ndarray:
        """Index into the training set of each query's nearest neighbour, shape (N,)."""
        if not hasattr(self, "train_features_"):
            raise _not_fitted(self.name)
        demos = check_demos(demos, "demos")
        q = self.standardizer_.transform(flat_features(demos, "demos"))
        dist = np.linalg.norm(q[:, None, :] - self.train_features_[None, :, :], axis=-1)
        return np.argmin(dist, axis=1)

    def predict_trajectories(self, demos: list[Demonstration], n_steps: int = 100) -> np.ndarray:
        """Nearest training trajectories, shifted to start at each query's grasping point.

        Parameters
        ----------
        demos : list of Demonstration
            Queries; only their landmarks are used.
        n_steps : int
            Samples at phases ``linspace(0, 1, n_steps)``.

        Returns
        -------
        ndarray, shape (N, n_steps, 3)
            Positions in metres.
        """
        n_steps = check_n_steps(n_steps)
        idx = self.neighbours(demos)
        grid = phases(n_steps)
        out = np.empty((len(idx), n_steps, 3))
        for i, j in enumerate(idx):
            z, y = self._phases[j], self._positions[j]
            out[i] = np.stack([np.interp(grid, z, y[:, d]) for d in range(3)], axis=1)
        return out - out[:, :1] + grasp_points(demos)[:, None, :]

    def save(self, directory: str | os.PathLike, force: bool = False) -> None:
        """Save as ``model.json`` + ``weights.safetensors`` (see :mod:`dkmp.model.persist`)."""
        if not hasattr(self, "train_features_"):
            raise _not_fitted(self.name)
        lengths = np.array([z.size for z in self._phases], dtype=np.int64)
        arrays = {
            "feature_mean": self.standardizer_.mean,
            "feature_scale": self.standardizer_.std,
            "train_features": self.train_features_,
            "phases": np.concatenate(self._phases),
            "positions": np.concatenate(self._positions),
            "lengths": lengths,
        }
        save_model_dir(
            directory, self._format, _FORMAT_VERSION, {"name": self.name}, arrays, force=force
        )

    @classmethod
    def load(cls, directory: str | os.PathLike) -> NearestNeighbourBaseline:
        """Load a model saved by :meth:`save`.

        Raises
        ------
        ModelFileError
            Missing, truncated or foreign directory.
        """
        meta, arrays = load_model_dir(directory, cls._format, _FORMAT_VERSION)
        what = f"{cls._format} model directory {directory}"
        lengths = arrays.get("lengths", np.zeros(0, dtype=np.int64))
        n, total = lengths.size, int(lengths.sum())
        require_arrays(
            arrays,
            {
                "feature_mean": (N_FEATURES,),
                "feature_scale": (N_FEATURES,),
                "train_features": (n, N_FEATURES),
                "phases": (total,),
                "positions": (total, 3),
                "lengths": (n,),
            },
            what,
            exact=True,
        )
        if n == 0 or (lengths < 2).any():
            raise ModelFileError(f"{what}: stored trajectories are empty or shorter than 2")
        model = cls()
        model.standardizer_ = Standardizer(arrays["feature_mean"], arrays["feature_scale"])
        model.train_features_ = arrays["train_features"]
        cuts = np.cumsum(lengths)[:-1]
        model._phases = np.split(arrays["phases"], cuts)
        model._positions = np.split(arrays["positions"], cuts)
        return model


# ---------------------------------------------------------------------------------------------
# Ridge regression + ProMP conditioning


@dataclass(frozen=True)
class RidgeConfig:
    """Settings of :class:`RidgeBaseline`.

    Parameters
    ----------
    alphas : tuple of float
        Ridge penalties tried; the one with the lowest mean endpoint error (Eq. 3) on the
        validation split is kept.
    n_basis : int
        ProMP basis functions per dimension (paper: 10).
    condition_variance : float
        Variance in m² of the start and end conditions of the ProMP.
    """

    alphas: tuple[float, ...] = DEFAULT_ALPHAS
    n_basis: int = PAPER_N_BASIS
    condition_variance: float = CONDITION_VARIANCE

    def __post_init__(self) -> None:
        alphas = tuple(self.alphas)
        if not alphas or not all(np.isfinite(a) and a > 0 for a in alphas):
            raise InputError(f"alphas: expected one or more positive numbers, got {self.alphas!r}")
        object.__setattr__(self, "alphas", tuple(float(a) for a in alphas))
        if isinstance(self.n_basis, bool) or not isinstance(self.n_basis, int) or self.n_basis < 2:
            raise InputError(f"n_basis: expected an integer >= 2, got {self.n_basis!r}")
        if not (np.isfinite(self.condition_variance) and self.condition_variance > 0):
            raise InputError(
                f"condition_variance: expected a positive number, got {self.condition_variance!r}"
            )


def _ridge_solve(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Ridge regression with an unpenalised intercept: returns (coef (F, D), intercept (D,))."""
    x_mean, y_mean = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - x_mean, y - y_mean
    coef = np.linalg.solve(xc.T @ xc + alpha * np.eye(x.shape[1]), xc.T @ yc)
    return coef, y_mean - x_mean @ coef


class RidgeBaseline:
    """Linear endpoint prediction from Eq. 1 features, trajectory by ProMP conditioning.

    ``Δ = p_end - p_grasp`` is predicted by ridge regression on the standardised features; the
    penalty is chosen on the validation split.  The ProMP (learned by EM on the training
    trajectories, paper Sec. II.B) is conditioned on ``p_grasp`` at phase 0 and
    ``p_grasp + Δ`` at phase 1; the prediction is the conditioned mean.

    Parameters
    ----------
    config : RidgeConfig, optional

    Attributes
    ----------
    alpha_ : float
        Selected penalty.
    val_errors_ : dict of float to float
        Mean validation endpoint error (Eq. 3, metres) of each penalty tried.
    coef_ : ndarray, shape (21, 3)
    intercept_ : ndarray, shape (3,)
    promp_ : ProMP
    """

    name = "ridge"
    _format = "dkmp-baseline-ridge"

    def __init__(self, config: RidgeConfig | None = None) -> None:
        if config is not None and not isinstance(config, RidgeConfig):
            raise InputError(f"config: expected a RidgeConfig, got {type(config).__name__}")
        self.config = config or RidgeConfig()

    def fit(self, train: list[Demonstration], val: list[Demonstration]) -> RidgeBaseline:
        """Fit the ProMP and the ridge map; choose the penalty on ``val``.

        Parameters
        ----------
        train : list of Demonstration
            At least two demonstrations (the ProMP needs two).
        val : list of Demonstration
            At least one demonstration.

        Returns
        -------
        self
        """
        train, val = check_fit_data(train, val)
        feats = flat_features(train, "train")
        self.standardizer_ = Standardizer.fit(feats)
        x = self.standardizer_.transform(feats)
        y = np.stack([d.endpoint for d in train]) - grasp_points(train)
        x_val = self.standardizer_.transform(flat_features(val, "val"))
        end_val = np.stack([d.endpoint for d in val])
        grasp_val = grasp_points(val)
        self.val_errors_: dict[float, float] = {}
        best = None
        for alpha in self.config.alphas:
            coef, intercept = _ridge_solve(x, y, alpha)
            pred = grasp_val + x_val @ coef + intercept
            err = float(np.linalg.norm(pred - end_val, axis=1).mean())
            self.val_errors_[alpha] = err
            if best is None or err < best[0]:
                best = (err, alpha, coef, intercept)
        _, self.alpha_, self.coef_, self.intercept_ = best
        positions, times = trajectory_lists(train)
        self.promp_ = ProMP(n_dims=3, n_basis=self.config.n_basis).fit(positions, times)
        return self

    def predict_endpoints(self, demos: list[Demonstration]) -> np.ndarray:
        """Predicted endpoints ``p_grasp + Δ``, shape (N, 3), metres."""
        if not hasattr(self, "coef_"):
            raise _not_fitted(self.name)
        demos = check_demos(demos, "demos")
        x = self.standardizer_.transform(flat_features(demos, "demos"))
        return grasp_points(demos) + x @ self.coef_ + self.intercept_

    def predict_trajectories(self, demos: list[Demonstration], n_steps: int = 100) -> np.ndarray:
        """Conditioned ProMP means from ``p_grasp`` to the predicted endpoint.

        Parameters
        ----------
        demos : list of Demonstration
            Queries; only their landmarks are used.
        n_steps : int

        Returns
        -------
        ndarray, shape (N, n_steps, 3)
        """
        n_steps = check_n_steps(n_steps)
        end = self.predict_endpoints(demos)
        values = np.stack([grasp_points(demos), end], axis=1)  # (N, 2, 3)
        dist = self.promp_.condition(_CONDITION_PHASES, values, self.config.condition_variance)
        return dist.mean_trajectory(phases(n_steps))

    def save(self, directory: str | os.PathLike, force: bool = False) -> None:
        """Save as ``model.json`` + ``weights.safetensors``."""
        if not hasattr(self, "coef_"):
            raise _not_fitted(self.name)
        description = {
            "name": self.name,
            "config": asdict(self.config),
            "alpha": self.alpha_,
            "val_errors": [[a, e] for a, e in self.val_errors_.items()],
            "promp": self.promp_.get_params(),
        }
        arrays = {
            "feature_mean": self.standardizer_.mean,
            "feature_scale": self.standardizer_.std,
            "coef": self.coef_,
            "intercept": self.intercept_,
            **_promp_arrays(self.promp_),
        }
        save_model_dir(directory, self._format, _FORMAT_VERSION, description, arrays, force=force)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> RidgeBaseline:
        """Load a model saved by :meth:`save`; raises :class:`ModelFileError` if unusable."""
        meta, arrays = load_model_dir(directory, cls._format, _FORMAT_VERSION)
        what = f"{cls._format} model directory {directory}"
        require_keys(meta, ("config", "alpha", "val_errors", "promp"), what)
        require_arrays(
            arrays,
            {
                "feature_mean": (N_FEATURES,),
                "feature_scale": (N_FEATURES,),
                "coef": (N_FEATURES, 3),
                "intercept": (3,),
                **_promp_shapes(meta, arrays, what),
            },
            what,
            exact=True,
        )
        try:
            config = RidgeConfig(**{**meta["config"], "alphas": tuple(meta["config"]["alphas"])})
        except (InputError, TypeError, KeyError) as exc:
            raise ModelFileError(f"{what}: invalid configuration ({exc})") from None
        model = cls(config)
        model.standardizer_ = Standardizer(arrays["feature_mean"], arrays["feature_scale"])
        model.coef_, model.intercept_ = arrays["coef"], arrays["intercept"]
        model.alpha_ = float(meta["alpha"])
        model.val_errors_ = {float(a): float(e) for a, e in meta["val_errors"]}
        model.promp_ = _promp_from(meta, arrays, what)
        return model


# ---------------------------------------------------------------------------------------------
# ProMP mean


@dataclass(frozen=True)
class ProMPMeanConfig:
    """Settings of :class:`ProMPMeanBaseline`.

    Parameters
    ----------
    n_basis : int
        ProMP basis functions per dimension (paper: 10).
    """

    n_basis: int = PAPER_N_BASIS

    def __post_init__(self) -> None:
        if isinstance(self.n_basis, bool) or not isinstance(self.n_basis, int) or self.n_basis < 2:
            raise InputError(f"n_basis: expected an integer >= 2, got {self.n_basis!r}")


class ProMPMeanBaseline:
    """The ProMP mean movement (EM on the training trajectories) started at ``p_grasp``.

    The prediction is ``Ψ(z) μ_w - Ψ(0) μ_w + p_grasp``: the same mean shape for every scene,
    translated to the query's grasping point.

    Parameters
    ----------
    config : ProMPMeanConfig, optional
    """

    name = "ProMP mean"
    _format = "dkmp-baseline-promp-mean"

    def __init__(self, config: ProMPMeanConfig | None = None) -> None:
        if config is not None and not isinstance(config, ProMPMeanConfig):
            raise InputError(f"config: expected a ProMPMeanConfig, got {type(config).__name__}")
        self.config = config or ProMPMeanConfig()

    def fit(
        self, train: list[Demonstration], val: list[Demonstration] | None = None
    ) -> ProMPMeanBaseline:
        """Fit the ProMP by EM on ``train``; ``val`` is not used (accepted for the interface)."""
        train = check_demos(train, "train")
        if len(train) < 2:
            raise InputError(f"train: expected at least 2 demonstrations, got {len(train)}")
        check_times(train, "train")
        positions, times = trajectory_lists(train)
        self.promp_ = ProMP(n_dims=3, n_basis=self.config.n_basis).fit(positions, times)
        return self

    def predict_trajectories(self, demos: list[Demonstration], n_steps: int = 100) -> np.ndarray:
        """The mean movement shifted to each query's grasping point, shape (N, n_steps, 3)."""
        if not hasattr(self, "promp_"):
            raise _not_fitted(self.name)
        n_steps = check_n_steps(n_steps)
        demos = check_demos(demos, "demos")
        grasp = grasp_points(demos)
        mean = self.promp_.distribution.mean_trajectory(phases(n_steps))  # (n_steps, 3)
        return (mean - mean[0])[None, :, :] + grasp[:, None, :]

    def save(self, directory: str | os.PathLike, force: bool = False) -> None:
        """Save as ``model.json`` + ``weights.safetensors``."""
        if not hasattr(self, "promp_"):
            raise _not_fitted(self.name)
        description = {
            "name": self.name,
            "config": asdict(self.config),
            "promp": self.promp_.get_params(),
        }
        arrays = _promp_arrays(self.promp_)
        save_model_dir(directory, self._format, _FORMAT_VERSION, description, arrays, force=force)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> ProMPMeanBaseline:
        """Load a model saved by :meth:`save`; raises :class:`ModelFileError` if unusable."""
        meta, arrays = load_model_dir(directory, cls._format, _FORMAT_VERSION)
        what = f"{cls._format} model directory {directory}"
        require_keys(meta, ("config", "promp"), what)
        require_arrays(arrays, _promp_shapes(meta, arrays, what), what, exact=True)
        try:
            config = ProMPMeanConfig(**meta["config"])
        except (InputError, TypeError) as exc:
            raise ModelFileError(f"{what}: invalid configuration ({exc})") from None
        model = cls(config)
        model.promp_ = _promp_from(meta, arrays, what)
        return model


__all__ = [
    "CONDITION_VARIANCE",
    "DEFAULT_ALPHAS",
    "NearestNeighbourBaseline",
    "ProMPMeanBaseline",
    "ProMPMeanConfig",
    "RidgeBaseline",
    "RidgeConfig",
]
