"""The oracle reference: the endpoint regressed on the simulator's *hidden* scene parameters.

No method sees these parameters: DKMP and the feature references see the clicked landmarks,
DeepMP the image.  A regression on them (plus the true grasp point) estimates what is left
when everything about the scene is known — the demonstrator's own variation from one
retraction to the next (its drawn speed, path, target tension, tremor), which nobody can
predict.  Its error is the floor the landmark-based methods are measured against (an estimate
of it: a regression on 198 training scenes is not the Bayes optimum).

What the oracle sees, for every demonstration (:data:`ORACLE_PARAMETERS` names the keys of
``Demonstration.extra`` the simulator stores, :func:`dkmp.sim.surgery._hidden_state`):

* ``progress`` (dissection progress 0..1), ``next_s`` (the next dissection point along the
  line, 0..1), ``line_rows`` (the attachment line's row in each column of the membrane: its
  shape), ``grasp_u``, ``grasp_v`` (the grasped vertex across and along the gallbladder),
  ``grasp_rows_from_line`` (its distance from the line in rows);
* ``material`` (every number of the tissue preset: Young's modulus, Poisson ratio, thickness,
  damping, mass, attachment stiffness and damping, friction; its name one-hot);
* ``operator`` (every number of the demonstrator's profile — the *ranges* its draws come
  from, e.g. pull strength, speed, lateral pull, cranial share, bend length — and its name);
* ``specimen_offset`` (the specimen's shift on the table) and ``specimen_appearance``
  (which phantom or liver, one-hot);
* for the toy source (:mod:`dkmp.data.synthetic`) the ones it stores: ``progress``,
  ``next_fraction``, ``specimen_shift``;

and always the class of the next dissection point (one-hot) and the true grasp point (the
first demonstrated position, 3 numbers).  It does **not** see the retraction's own drawn
plan (``extra["retraction"]``, ``target_force``), anything measured during or after the
retraction (forces, corrections, attempts, the cut), the lighting or the bookkeeping indices.

Model: kernel ridge regression of the endpoint displacement (endpoint minus grasp point) on
the standardised parameters, the kernel (linear, Gaussian, or their sum), its length scale and
the penalty chosen by the mean endpoint error (Eq. 3) on the validation split.  The trajectory
is the ProMP conditioned on the grasp point and the predicted endpoint, exactly as DKMP
conditions its own (the same :class:`~dkmp.model.policy.DKMPConfig` settings, learned on the
training trajectories relative to their grasp point).

The oracle exists for the evaluation only: it has no ``save``/``load`` (a model of hidden
simulator state is of no use on a robot).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.data import CLASSES, Demonstration
from dkmp.errors import InputError
from dkmp.experiments.baselines._common import check_demos, check_fit_data, check_n_steps, phases
from dkmp.model.endpoint import Standardizer
from dkmp.model.policy import DKMPConfig

#: Keys of ``Demonstration.extra`` the oracle may read, in this order (those present in the
#: training demonstrations are used; see the module docstring).
ORACLE_PARAMETERS: tuple[str, ...] = (
    # dkmp.sim
    "progress",
    "next_s",
    "line_rows",
    "grasp_u",
    "grasp_v",
    "grasp_rows_from_line",
    "material",
    "operator",
    "specimen_offset",
    "specimen_appearance",
    # dkmp.data.synthetic (progress above)
    "next_fraction",
    "specimen_shift",
)
#: Kernels tried: linear, Gaussian (RBF), and their sum.
KERNELS: tuple[str, ...] = ("linear", "rbf", "linear+rbf")
#: Gaussian kernel widths tried, as ``γ · F`` for F standardised inputs (``exp(-γ |x - x'|²)``).
GAMMAS_TIMES_F: tuple[float, ...] = (0.03, 0.1, 0.3, 1.0, 3.0)
#: Ridge penalties tried (relative to a kernel whose diagonal is about 1).
ALPHAS: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: Phases of the two conditions (start, end), as in DKMP.
_ENDS = np.array([0.0, 1.0])


def _flatten(value: Any, name: str, where: str) -> list[tuple[str, float | str]]:
    """``(feature name, number or category)`` pairs of one parameter value, depth first."""
    if isinstance(value, bool | np.bool_):
        return [(name, float(value))]
    if isinstance(value, int | float | np.integer | np.floating):
        v = float(value)
        if not math.isfinite(v):
            raise InputError(f"{where}: hidden parameter '{name}' is not finite ({value!r})")
        return [(name, v)]
    if isinstance(value, str):
        return [(name, value)]
    if isinstance(value, Mapping):
        out: list[tuple[str, float | str]] = []
        for key in sorted(value):
            out += _flatten(value[key], f"{name}.{key}", where)
        return out
    if isinstance(value, list | tuple | np.ndarray):
        out = []
        for k, item in enumerate(value):
            out += _flatten(item, f"{name}[{k}]", where)
        return out
    raise InputError(
        f"{where}: hidden parameter '{name}' has an unusable type {type(value).__name__}; "
        "expected numbers, text, lists or dicts of them"
    )


def _raw_parameters(
    demos: Sequence[Demonstration], keys: Sequence[str], what: str
) -> list[dict[str, float | str]]:
    """Flattened hidden parameters of each demonstration, ``{feature name: value}``."""
    rows = []
    for i, d in enumerate(demos):
        where = f"{what}[{i}]"
        row: dict[str, float | str] = {}
        for key in keys:
            if key not in d.extra:
                raise InputError(
                    f"{where}.extra: the hidden parameter '{key}' is missing (the oracle was "
                    "given it for the training demonstrations)"
                )
            row.update(_flatten(d.extra[key], key, where))
        row["next_class"] = d.next_class
        start = np.asarray(d.positions, float)[0]
        for axis, v in zip("xyz", start):
            row[f"grasp_start.{axis}"] = float(v)
        rows.append(row)
    return rows


@dataclass(frozen=True)
class _Encoding:
    """How flattened parameters become a numeric matrix: numeric columns and one-hot groups."""

    numeric: tuple[str, ...]
    categories: tuple[tuple[str, tuple[str, ...]], ...]

    @classmethod
    def fit(cls, rows: list[dict[str, float | str]]) -> _Encoding:
        names = list(rows[0])
        numeric, categories = [], []
        for name in names:
            values = [r.get(name) for r in rows]
            if all(isinstance(v, float) for v in values):
                numeric.append(name)
            elif all(isinstance(v, str) for v in values):
                levels = tuple(sorted(set(values)))
                if name == "next_class":
                    levels = CLASSES
                categories.append((name, levels))
            else:
                raise InputError(
                    f"train: hidden parameter '{name}' is a number in some demonstrations and "
                    "text (or missing) in others"
                )
        return cls(tuple(numeric), tuple(categories))

    @property
    def names(self) -> list[str]:
        out = list(self.numeric)
        for name, levels in self.categories:
            out += [f"{name}={level}" for level in levels]
        return out

    def transform(self, rows: list[dict[str, float | str]], what: str) -> np.ndarray:
        """(N, F) matrix; a category not seen in training is all zeros in its group."""
        x = np.zeros((len(rows), len(self.names)))
        for i, r in enumerate(rows):
            for j, name in enumerate(self.numeric):
                v = r.get(name)
                if not isinstance(v, float):
                    raise InputError(
                        f"{what}[{i}]: hidden parameter '{name}' is missing or not a number "
                        f"({v!r}); the training demonstrations had it as a number"
                    )
                x[i, j] = v
            col = len(self.numeric)
            for name, levels in self.categories:
                v = r.get(name)
                if v in levels:
                    x[i, col + levels.index(v)] = 1.0
                col += len(levels)
        return x


def _kernel(kind: str, gamma: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Kernel matrix (Na, Nb) of standardised inputs ``a`` (Na, F) and ``b`` (Nb, F)."""
    f = a.shape[1]
    k = np.zeros((a.shape[0], b.shape[0]))
    if "linear" in kind:
        k += a @ b.T / f
    if "rbf" in kind:
        sq = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
        k += np.exp(-gamma * np.maximum(sq, 0.0))
    return k


class OracleBaseline:
    """Endpoint from the hidden scene parameters (kernel ridge), trajectory by ProMP
    conditioning as in DKMP.  See the module docstring for exactly what it sees.

    Parameters
    ----------
    parameters : sequence of str, optional
        Keys of ``Demonstration.extra`` to use; default: those of :data:`ORACLE_PARAMETERS`
        present in the first training demonstration (each must then be in every one).
    dkmp : DKMPConfig, optional
        ProMP settings and the start/end conditioning, shared with DKMP.

    Attributes
    ----------
    parameters_ : tuple of str
        The keys used.
    feature_names_ : list of str
        The numbers the regression sees (flattened, one-hot expanded).
    kernel_, gamma_, alpha_ : str, float, float
        The selected kernel, width and penalty.
    val_error_ : float
        Its mean validation endpoint error (Eq. 3), metres.
    """

    name = "oracle"

    def __init__(
        self, parameters: Sequence[str] | None = None, dkmp: DKMPConfig | None = None
    ) -> None:
        if parameters is not None:
            if isinstance(parameters, str) or not all(isinstance(p, str) for p in parameters):
                raise InputError(f"parameters: expected a list of key names, got {parameters!r}")
            if not parameters:
                raise InputError("parameters: expected at least one key name")
        self.parameters = None if parameters is None else tuple(parameters)
        self.dkmp = dkmp or DKMPConfig()

    def fit(self, train: list[Demonstration], val: list[Demonstration]) -> OracleBaseline:
        """Fit the ProMP and the kernel ridge map; choose kernel, width and penalty on ``val``.

        Parameters
        ----------
        train : list of Demonstration
            At least two, each with the hidden parameters in ``extra``.
        val : list of Demonstration
            At least one.

        Returns
        -------
        self
        """
        train, val = check_fit_data(train, val)
        keys = self.parameters
        if keys is None:
            keys = tuple(k for k in ORACLE_PARAMETERS if k in train[0].extra)
            if not keys:
                raise InputError(
                    "train[0].extra: holds none of the hidden scene parameters the oracle "
                    f"reads ({', '.join(ORACLE_PARAMETERS)}); it needs simulated (or toy) data"
                )
        self.parameters_ = keys
        rows = _raw_parameters(train, keys, "train")
        self.encoding_ = _Encoding.fit(rows)
        self.feature_names_ = self.encoding_.names
        raw = self.encoding_.transform(rows, "train")
        self.scaler_ = Standardizer.fit(raw)
        x = self.scaler_.transform(raw)
        start = np.stack([np.asarray(d.positions, float)[0] for d in train])
        y = np.stack([np.asarray(d.positions, float)[-1] for d in train]) - start
        self.y_mean_ = y.mean(axis=0)
        x_val = self._inputs(val, "val")
        start_val = np.stack([np.asarray(d.positions, float)[0] for d in val])
        end_val = np.stack([np.asarray(d.positions, float)[-1] for d in val])
        best = None
        for kind in KERNELS:
            gammas = GAMMAS_TIMES_F if "rbf" in kind else (0.0,)
            k_train = {g: _kernel(kind, g / x.shape[1], x, x) for g in gammas}
            k_val = {g: _kernel(kind, g / x.shape[1], x_val, x) for g in gammas}
            for g, alpha in itertools.product(gammas, ALPHAS):
                dual = np.linalg.solve(k_train[g] + alpha * np.eye(len(x)), y - self.y_mean_)
                pred = start_val + self.y_mean_ + k_val[g] @ dual
                err = float(np.linalg.norm(pred - end_val, axis=1).mean())
                if best is None or err < best[0]:
                    best = (err, kind, g / x.shape[1], alpha, dual)
        self.val_error_, self.kernel_, self.gamma_, self.alpha_, self.dual_ = best
        self.x_train_ = x
        cfg = self.dkmp
        self.promp_ = cfg.make_promp().fit(
            [np.asarray(d.positions, float) - s for d, s in zip(train, start)],
            [d.time for d in train],
        )
        covs = np.stack([cfg.start_std**2 * np.eye(3), cfg.end_std**2 * np.eye(3)])
        self.conditioner_ = self.promp_.conditioner(_ENDS, covs)
        return self

    def _inputs(self, demos: list[Demonstration], what: str) -> np.ndarray:
        rows = _raw_parameters(demos, self.parameters_, what)
        return self.scaler_.transform(self.encoding_.transform(rows, what))

    def predict_endpoints(self, demos: list[Demonstration]) -> np.ndarray:
        """Predicted endpoints (grasp point plus predicted displacement), shape (N, 3), m."""
        if not hasattr(self, "dual_"):
            raise InputError("this oracle is not fitted yet; call fit()")
        demos = check_demos(demos, "demos")
        x = self._inputs(demos, "demos")
        start = np.stack([np.asarray(d.positions, float)[0] for d in demos])
        return (
            start + self.y_mean_ + _kernel(self.kernel_, self.gamma_, x, self.x_train_) @ self.dual_
        )

    def predict_trajectories(self, demos: list[Demonstration], n_steps: int = 100) -> np.ndarray:
        """Conditioned ProMP means from the grasp point to the predicted endpoint.

        Parameters
        ----------
        demos : list of Demonstration
            Queries: their hidden parameters, class and first position are used.
        n_steps : int

        Returns
        -------
        ndarray, shape (N, n_steps, 3)
            Positions in metres.
        """
        n_steps = check_n_steps(n_steps)
        end = self.predict_endpoints(demos)
        start = np.stack([np.asarray(d.positions, float)[0] for d in demos])
        values = np.stack([np.zeros_like(start), end - start], axis=1)  # (N, 2, 3), grasp frame
        mean = self.conditioner_(values).mean_trajectory(phases(n_steps))
        return mean + start[:, None, :]

    def describe(self) -> dict[str, Any]:
        """What the fitted oracle saw and chose (for reports)."""
        return {
            "parameters": list(self.parameters_),
            "n_features": len(self.feature_names_),
            "kernel": self.kernel_,
            "gamma": self.gamma_,
            "alpha": self.alpha_,
            "val_endpoint_mm": 1000.0 * self.val_error_,
        }


__all__ = ["ORACLE_PARAMETERS", "OracleBaseline"]
