"""The endpoint network ``g_θ(f) → p_end`` and its training loop (paper Sec. II.B, Eq. 2).

Architecture (paper): 8 fully connected layers of 128 neurons with ReLU, in two blocks of four
with a ResNet-style skip connection between the blocks (He et al., paper ref. [25]), then a
linear output layer for the 3-D endpoint.  Trained with Adam (initial learning rate 1e-4), a
step-wise learning-rate reduction, the mean squared error of Eq. 2, and model selection on the
validation split.

Inputs are the 21 numbers of the (7, 3) feature matrix, standardized with training-set
statistics; targets are standardized the same way (an implementation detail that makes the
learning rate independent of the units; predictions are mapped back).
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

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
        for name in ("n_inputs", "n_outputs", "width", "layers_per_block"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")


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
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive number, got {value!r}")
        for name in ("lr_step_epochs", "max_epochs", "batch_size", "patience"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if not (np.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise InputError(f"weight_decay: expected a number >= 0, got {self.weight_decay!r}")


class EndpointNet(nn.Module):
    """Two blocks of ``layers_per_block`` ReLU layers with a skip connection, then a linear head.

    ``h1 = B1(x)``, ``h2 = B2(h1) + h1``, ``y = W h2 + b``.

    Input shape (N, n_inputs), output shape (N, n_outputs).
    """

    def __init__(self, config: EndpointNetConfig = EndpointNetConfig()) -> None:
        super().__init__()
        self.config = config
        w, n = config.width, config.layers_per_block

        def block(n_in: int) -> nn.Sequential:
            layers: list[nn.Module] = []
            for i in range(n):
                layers += [nn.Linear(n_in if i == 0 else w, w), nn.ReLU()]
            return nn.Sequential(*layers)

        self.block1 = block(config.n_inputs)
        self.block2 = block(w)
        self.head = nn.Linear(w, config.n_outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h1 = self.block1(x)
        h2 = self.block2(h1) + h1
        return self.head(h2)

    def linear_layers(self) -> list[nn.Linear]:
        """The linear layers in forward order (block 1, block 2, head)."""
        return [m for m in self.modules() if isinstance(m, nn.Linear)]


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


def _check_xy(x: np.ndarray, y: np.ndarray, what: str, config: EndpointNetConfig) -> None:
    if x.ndim != 2 or x.shape[1] != config.n_inputs:
        raise InputError(f"{what} inputs: expected shape (N, {config.n_inputs}), got {x.shape}")
    if y.shape != (x.shape[0], config.n_outputs):
        raise InputError(
            f"{what} targets: expected shape ({x.shape[0]}, {config.n_outputs}), got {y.shape}"
        )
    if x.shape[0] < 1 or not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise InputError(f"{what}: expected at least one sample and only finite values")


def train_endpoint_net(
    x_train: np.ndarray,
    y_train: np.ndarray,
    x_val: np.ndarray,
    y_val: np.ndarray,
    net_config: EndpointNetConfig = EndpointNetConfig(),
    config: TrainingConfig = TrainingConfig(),
) -> tuple[EndpointNet, Standardizer, Standardizer, TrainingHistory]:
    """Train ``g_θ`` by minimizing Eq. 2 and select the epoch with the lowest validation loss.

    Parameters
    ----------
    x_train : ndarray, shape (N, n_inputs)
    y_train : ndarray, shape (N, n_outputs)
    x_val : ndarray, shape (M, n_inputs)
    y_val : ndarray, shape (M, n_outputs)

    Returns
    -------
    net : EndpointNet
        In eval mode, with the weights of the best validation epoch.
    x_scaler, y_scaler : Standardizer
    history : TrainingHistory
    """
    import time

    x_train, y_train = np.asarray(x_train, float), np.asarray(y_train, float)
    x_val, y_val = np.asarray(x_val, float), np.asarray(y_val, float)
    _check_xy(x_train, y_train, "training", net_config)
    _check_xy(x_val, y_val, "validation", net_config)
    start = time.perf_counter()
    x_scaler, y_scaler = Standardizer.fit(x_train), Standardizer.fit(y_train)

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32)

    xt, yt = tensor(x_scaler.transform(x_train)), tensor(y_scaler.transform(y_train))
    xv, yv = tensor(x_scaler.transform(x_val)), tensor(y_scaler.transform(y_val))

    generator = torch.Generator().manual_seed(config.seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = EndpointNet(net_config)
    optimizer = torch.optim.Adam(
        net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
    )
    schedule = torch.optim.lr_scheduler.StepLR(optimizer, config.lr_step_epochs, config.lr_gamma)
    loss_fn = nn.MSELoss()
    history = TrainingHistory()
    best_state = copy.deepcopy(net.state_dict())
    n = xt.shape[0]
    bar = tqdm(
        range(config.max_epochs), desc="endpoint network", disable=not config.progress, leave=False
    )
    for epoch in bar:
        net.train()
        order = torch.randperm(n, generator=generator)
        total = 0.0
        for i in range(0, n, config.batch_size):
            idx = order[i : i + config.batch_size]
            optimizer.zero_grad()
            loss = loss_fn(net(xt[idx]), yt[idx])
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * idx.numel()
        history.learning_rate.append(optimizer.param_groups[0]["lr"])
        schedule.step()
        net.eval()
        with torch.no_grad():
            val = float(loss_fn(net(xv), yv))
        history.train_loss.append(total / n)
        history.val_loss.append(val)
        if val < history.best_val_loss:
            history.best_val_loss, history.best_epoch = val, epoch
            best_state = copy.deepcopy(net.state_dict())
        if config.progress:
            bar.set_postfix(train=f"{total / n:.4f}", val=f"{val:.4f}")
        if epoch - history.best_epoch >= config.patience:
            break
    bar.close()
    net.load_state_dict(best_state)
    net.eval()
    history.seconds = time.perf_counter() - start
    return net, x_scaler, y_scaler, history


class NumpyEndpointNet:
    """The trained network evaluated in numpy, for fast single predictions.

    Torch spends tens of microseconds per call in dispatch; the same arithmetic in numpy on
    arrays this small takes a few.  Results equal the torch forward pass to float32 rounding.

    Parameters
    ----------
    weights : list of ndarray
        ``(out, in)`` weight matrices of the linear layers in forward order.
    biases : list of ndarray
        ``(out,)`` bias vectors.
    layers_per_block : int
    """

    def __init__(
        self, weights: list[np.ndarray], biases: list[np.ndarray], layers_per_block: int
    ) -> None:
        if len(weights) != 2 * layers_per_block + 1 or len(biases) != len(weights):
            raise InputError(
                f"weights: expected {2 * layers_per_block + 1} layers, got {len(weights)}"
            )
        # float32 like the torch weights: the same arithmetic, and several times faster than
        # float64 for these small matrix-vector products.
        self.weights_t = [np.ascontiguousarray(np.asarray(w, np.float32).T) for w in weights]
        self.biases = [np.asarray(b, np.float32) for b in biases]
        self.layers_per_block = layers_per_block

    @classmethod
    def from_torch(cls, net: EndpointNet) -> NumpyEndpointNet:
        layers = net.linear_layers()
        return cls(
            [layer.weight.detach().numpy() for layer in layers],
            [layer.bias.detach().numpy() for layer in layers],
            net.config.layers_per_block,
        )

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(N, n_inputs) standardized features → (N, n_outputs) standardized targets (float64)."""
        n = self.layers_per_block
        h = np.asarray(x, dtype=np.float32)
        for i, (w, b) in enumerate(zip(self.weights_t[:-1], self.biases[:-1])):
            h = h @ w
            h += b
            np.maximum(h, 0.0, out=h)
            if i == n - 1:
                skip = h.copy()
        h += skip
        out = h @ self.weights_t[-1]
        out += self.biases[-1]
        return out.astype(np.float64)
