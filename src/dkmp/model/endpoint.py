"""The endpoint network ``g_θ(f) → p_end`` (paper Sec. II.B, Eq. 2), evaluated in numpy.

Architecture (paper): 8 fully connected layers of 128 neurons with ReLU, in two blocks of four
with a ResNet-style skip connection between the blocks (He et al., paper ref. [25]), then a
linear output layer for the 3-D endpoint.  Trained with Adam (initial learning rate 1e-4), a
step-wise learning-rate reduction, the mean squared error of Eq. 2, and model selection on the
validation split.

Inputs are the 21 numbers of the (7, 3) feature matrix, standardized with training-set
statistics; targets are standardized the same way (an implementation detail that makes the
learning rate independent of the units; predictions are mapped back).

This module needs numpy only, so a robot PC can predict without torch; the torch module and
the training loop are in :mod:`dkmp.model.endpoint_train`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from dkmp._validate import check_bool, check_int, check_real
from dkmp.errors import InputError


@dataclass(frozen=True)
class EndpointNetConfig:
    """Shape of the endpoint network.

    Parameters
    ----------
    n_inputs : int
        Input size (21 = 7 features × 3 coordinates).
    n_outputs : int
        Output size (3 for an endpoint).
    width : int
        Neurons per hidden layer (paper: 128).
    layers_per_block : int
        Hidden layers in each of the two blocks (paper: 4, so 8 in all).
    """

    n_inputs: int = 21
    n_outputs: int = 3
    width: int = 128
    layers_per_block: int = 4

    def __post_init__(self) -> None:
        for name, high in (("n_inputs", 4096), ("n_outputs", 4096), ("width", 4096)):
            check_int(name, getattr(self, name), 1, high)
        check_int("layers_per_block", self.layers_per_block, 1, 64)


@dataclass(frozen=True)
class TrainingConfig:
    """How the endpoint network is trained.

    Parameters
    ----------
    learning_rate : float
        Initial Adam learning rate (paper: 1e-4).
    lr_step_epochs : int
        Multiply the learning rate by ``lr_gamma`` every this many epochs (step schedule).
    lr_gamma : float
    max_epochs : int
    batch_size : int
    patience : int
        Stop when the validation loss has not improved for this many epochs; the weights of
        the best validation epoch are kept either way.
    weight_decay : float
        Adam's L2 penalty (0 in the paper).
    seed : int
        Seeds weight initialisation and batch order.
    progress : bool
        Show a progress bar.
    """

    learning_rate: float = 1e-4
    lr_step_epochs: int = 400
    lr_gamma: float = 0.5
    max_epochs: int = 1200
    batch_size: int = 32
    patience: int = 300
    weight_decay: float = 0.0
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("learning_rate", "lr_gamma"):
            check_real(name, getattr(self, name), 0.0, 1.0, low_inclusive=False)
        for name in ("lr_step_epochs", "max_epochs", "batch_size", "patience"):
            check_int(name, getattr(self, name), 1, 1_000_000)
        check_real("weight_decay", self.weight_decay, 0.0, 1.0)
        check_int("seed", self.seed, 0, 2**32 - 1)
        check_bool("progress", self.progress)


@dataclass(frozen=True, eq=False)
class Standardizer:
    """``(x - mean) / std`` with statistics from the training set.

    Attributes
    ----------
    mean, std : ndarray, shape (F,)
        A spread below ``MIN_STD`` (a constant input) is replaced by 1, so that input is only
        centred and cannot blow up at prediction time.
    """

    mean: np.ndarray
    std: np.ndarray

    #: Smallest spread treated as varying: 1 µm for inputs in metres.
    MIN_STD = 1e-6

    @classmethod
    def fit(cls, x: np.ndarray) -> Standardizer:
        """Statistics of ``x`` of shape (N, F)."""
        x = np.asarray(x, dtype=float)
        std = x.std(axis=0)
        return cls(x.mean(axis=0), np.where(std < cls.MIN_STD, 1.0, std))

    def transform(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.std

    def inverse(self, x: np.ndarray) -> np.ndarray:
        return x * self.std + self.mean


@dataclass
class TrainingHistory:
    """Per-epoch losses (MSE in standardized target units) and the selected epoch."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    learning_rate: list[float] = field(default_factory=list)
    best_epoch: int = -1
    best_val_loss: float = float("inf")
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class NumpyEndpointNet:
    """The endpoint network ``g_θ`` in numpy: the one copy of its weights, and its forward pass.

    ``h1 = B1(x)``, ``h2 = B2(h1) + h1``, ``y = W h2 + b`` with ``B1``, ``B2`` blocks of
    ``layers_per_block`` ReLU layers (paper Sec. II.B).  On arrays this small torch's per-call
    dispatch would cost more than the arithmetic; the same float32 arithmetic in numpy costs a
    fraction of it (docs/performance.md).
    Results equal the torch forward pass (:mod:`dkmp.model.endpoint_train`) to float32 rounding.

    Parameters
    ----------
    config : EndpointNetConfig
    weights : list of ndarray
        ``(out, in)`` weight matrices of the linear layers in forward order (block 1, block 2,
        head), as torch stores them.
    biases : list of ndarray
        ``(out,)`` bias vectors.
    """

    def __init__(
        self, config: EndpointNetConfig, weights: list[np.ndarray], biases: list[np.ndarray]
    ) -> None:
        n_layers = 2 * config.layers_per_block + 1
        if len(weights) != n_layers or len(biases) != n_layers:
            raise InputError(f"weights: expected {n_layers} layers, got {len(weights)}")
        for name, (w, b), shape in zip(layer_names(config), zip(weights, biases), _shapes(config)):
            if np.shape(w) != shape or np.shape(b) != shape[:1]:
                raise InputError(
                    f"weights: layer {name} expected weight {shape} and bias {shape[:1]}, got "
                    f"{np.shape(w)} and {np.shape(b)}"
                )
        self.config = config
        # Stored transposed, (in, out), so a forward pass is ``h @ W``; float32 like torch.
        self.weights_t = [np.ascontiguousarray(np.asarray(w, np.float32).T) for w in weights]
        self.biases = [np.array(b, np.float32) for b in biases]

    def state_dict(self) -> dict[str, np.ndarray]:
        """Weights under torch's names (``block1.0.weight``, ..., ``head.bias``), (out, in)."""
        out = {}
        for name, w, b in zip(layer_names(self.config), self.weights_t, self.biases):
            out[f"{name}.weight"] = np.ascontiguousarray(w.T)
            out[f"{name}.bias"] = b.copy()
        return out

    @classmethod
    def from_state_dict(
        cls, config: EndpointNetConfig, state: dict[str, np.ndarray]
    ) -> NumpyEndpointNet:
        """Inverse of :meth:`state_dict`; raises :class:`InputError` naming a missing array."""
        names = layer_names(config)
        missing = [f"{n}.{p}" for n in names for p in ("weight", "bias") if f"{n}.{p}" not in state]
        if missing:
            raise InputError(f"weights: missing {missing}")
        return cls(
            config, [state[f"{n}.weight"] for n in names], [state[f"{n}.bias"] for n in names]
        )

    def hidden(self, x: np.ndarray) -> np.ndarray:
        """The last hidden layer ``h2`` for standardized inputs (N, n_inputs) → (N, width)."""
        n = self.config.layers_per_block
        h = np.asarray(x, dtype=np.float32)
        for i, (w, b) in enumerate(zip(self.weights_t[:-1], self.biases[:-1])):
            h = h @ w
            h += b
            np.maximum(h, 0.0, out=h)
            if i == n - 1:
                skip = h.copy()
        h += skip
        return h

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(N, n_inputs) standardized features → (N, n_outputs) standardized targets (float64)."""
        out = self.hidden(x) @ self.weights_t[-1]
        out += self.biases[-1]
        return out.astype(np.float64)


def layer_names(config: EndpointNetConfig) -> list[str]:
    """Names of the linear layers in forward order, as in the torch module's state dict
    (a block is a ``Sequential`` of Linear, ReLU, Linear, ReLU, ...)."""
    n = config.layers_per_block
    return [f"block{b}.{2 * i}" for b in (1, 2) for i in range(n)] + ["head"]


def _shapes(config: EndpointNetConfig) -> list[tuple[int, int]]:
    w, n = config.width, config.layers_per_block
    return [(w, config.n_inputs)] + [(w, w)] * (2 * n - 1) + [(config.n_outputs, w)]


# ---------------------------------------------------------------------------------------------
# The network as the prediction path evaluates it

#: Rows of a batch pushed through :class:`FoldedNetwork` at once, so that its activations stay
#: in the cache from layer to layer.
BATCH_ROWS = 512


@dataclass(frozen=True, eq=False)
class FoldedNetwork:
    """The endpoint network rearranged for speed, computing the same function
    ``g(x) = ŷ⁻¹(net(x̂(x)))`` with one matrix product and one ReLU per layer.

    * The standardizers are folded into the first and last layers: ``x̂(x) = (x − m) / s``
      makes the first layer ``x (W₁ᵀ / s) + (b₁ − (m / s) W₁ᵀ)``, and ``ŷ⁻¹(y) = y s' + m'``
      the head ``h (W_hᵀ s') + (b_h s' + m')``.
    * The biases ride in the products: the input gets a constant 1 appended, every layer an
      extra unit that copies it (weight 1 from the constant, 0 from the rest; ReLU(1) = 1),
      and each layer's bias becomes the row of weights from that unit.  After the skip
      connection the constant unit holds 2, so the head's bias row is halved (exact in binary).

    For one scene this halves the number of numpy operations, which are most of its cost.  A
    batch is bound by the products instead (``N × 129 × 128`` multiply-adds per layer): it goes
    through in blocks of :data:`BATCH_ROWS` rows, each layer writing its 128 units into the first
    columns of a buffer whose last column holds the constant (an output width that is a multiple
    of the sgemm kernel's width, 128, runs faster than 129: docs/performance.md), and the buffers
    are reused from block to block and layer to layer so the activations stay in the cache.

    Built by :meth:`build` from the network and its standardizers; the policy
    (:class:`dkmp.model.policy.DKMPPolicy`) keeps one for its prediction path.

    Attributes
    ----------
    layers : tuple of ndarray, float32
        ``(n_inputs + 1, width + 1)``, then ``(width + 1, width + 1)``: each layer's weights
        with its bias as the last row and the constant unit as the last column.
    head : ndarray, shape (width + 1, n_outputs), float32
        The output layer with the target standardizer folded in, its bias row halved.
    skip_after : int
        Index of the layer whose output the skip connection adds.
    """

    layers: tuple[np.ndarray, ...]
    head: np.ndarray
    skip_after: int

    def __post_init__(self) -> None:
        # The same weights without the constant unit's column, as views, for the batches.
        object.__setattr__(self, "_narrow", tuple(w[:, :-1] for w in self.layers))
        object.__setattr__(self, "_block1", self.layers[: self.skip_after + 1])
        object.__setattr__(self, "_block2", self.layers[self.skip_after + 1 :])
        # ReLU's bound for one scene as an array: numpy's maximum of two arrays is faster than
        # against a scalar (docs/performance.md; only ever read).
        zeros = np.zeros(self.head.shape[0], dtype=np.float32)
        zeros.setflags(write=False)
        object.__setattr__(self, "_zeros", zeros)

    @classmethod
    def build(
        cls, net: NumpyEndpointNet, x_scaler: Standardizer, y_scaler: Standardizer
    ) -> FoldedNetwork:
        w1 = net.weights_t[0].astype(np.float64) / np.asarray(x_scaler.std)[:, None]
        b1 = net.biases[0] - np.asarray(x_scaler.mean) @ w1
        weights = [w1] + [w.astype(np.float64) for w in net.weights_t[1:-1]]
        biases = [b1] + [b.astype(np.float64) for b in net.biases[1:-1]]
        layers = []
        for w, b in zip(weights, biases):
            aug = np.zeros((w.shape[0] + 1, w.shape[1] + 1))
            aug[:-1, :-1], aug[-1, :-1], aug[-1, -1] = w, b, 1.0
            aug = aug.astype(np.float32)
            aug.setflags(write=False)
            layers.append(aug)
        y_std = np.asarray(y_scaler.std, dtype=np.float64)
        head = np.vstack(
            [
                net.weights_t[-1].astype(np.float64) * y_std,
                0.5 * (net.biases[-1].astype(np.float64) * y_std + np.asarray(y_scaler.mean)),
            ]
        ).astype(np.float32)
        head.setflags(write=False)
        return cls(tuple(layers), head, net.config.layers_per_block - 1)

    def __call__(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Features (N, n_inputs) → endpoints in the model frame (N, n_outputs), float64.

        Parameters
        ----------
        x : ndarray, shape (N, n_inputs)
        out : ndarray, shape (N, n_outputs), float64, optional
            Where to write the endpoints (may be a view with rows of any stride).

        Returns
        -------
        ndarray, shape (N, n_outputs)
            ``out`` when given.
        """
        n = x.shape[0]
        if out is None:
            out = np.empty((n, self.head.shape[1]))
        if n == 1:
            out[0] = self.one(x[0])
            return out
        x_aug = np.empty((n, x.shape[1] + 1), dtype=np.float32)
        x_aug[:, :-1] = x
        x_aug[:, -1] = 1.0
        rows = max(1, min(n, BATCH_ROWS))
        # Three buffers (C, width + 1) with the constant in the last column: two take turns
        # as input and output, the third keeps the skip connection's block output.  A fourth
        # holds zeros: numpy's maximum of two arrays runs faster than against a scalar
        # (docs/performance.md).
        width = self.head.shape[0]
        buffers = np.empty((4, rows, width), dtype=np.float32)
        buffers[:3, :, -1] = 1.0
        buffers[3] = 0.0
        turns, skip, zeros = (buffers[0], buffers[1]), buffers[2], buffers[3]
        for i in range(0, n, rows):
            h = x_aug[i : i + rows]
            m = h.shape[0]
            for k, w in enumerate(self._narrow):
                o = skip[:m] if k == self.skip_after else turns[k % 2][:m]
                np.matmul(h, w, out=o[:, :-1])
                np.maximum(o, zeros[:m], out=o)
                h = o
            h += skip[:m]  # the constant unit now holds 2, as the head expects
            out[i : i + m] = h @ self.head
            h[:, -1] = 1.0  # that buffer's constant, for the next block
        return out

    def one(self, x: np.ndarray) -> np.ndarray:
        """One scene, features (n_inputs,) → (n_outputs,) float32: vectors, fewest calls."""
        h = np.empty(x.shape[0] + 1, dtype=np.float32)
        h[:-1] = x
        h[-1] = 1.0
        zeros = self._zeros
        for w in self._block1:
            h = np.dot(h, w)
            np.maximum(h, zeros, out=h)
        skip = h
        for w in self._block2:
            h = np.dot(h, w)
            np.maximum(h, zeros, out=h)
        h += skip  # ``skip`` is never written to again: h is a fresh array after the block
        return np.dot(h, self.head)
