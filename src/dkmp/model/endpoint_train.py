"""The endpoint network as a torch module and its training loop (paper Sec. II.B, Eq. 2).

Trained with Adam (initial learning rate 1e-4), a step-wise learning-rate reduction, the mean
squared error of Eq. 2, and model selection on the validation split.  Prediction does not need
this module: the trained weights go to :class:`dkmp.model.endpoint.NumpyEndpointNet`.
"""

from __future__ import annotations

import copy
import time

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from dkmp.errors import InputError
from dkmp.model.endpoint import (
    EndpointNetConfig,
    NumpyEndpointNet,
    Standardizer,
    TrainingConfig,
    TrainingHistory,
)


class EndpointNet(nn.Module):
    """Two blocks of ``layers_per_block`` ReLU layers with a skip connection, then a linear head.

    ``h1 = B1(x)``, ``h2 = B2(h1) + h1``, ``y = W h2 + b``.

    Input shape (N, n_inputs), output shape (N, n_outputs).
    """

    def __init__(self, config: EndpointNetConfig | None = None) -> None:
        super().__init__()
        config = config or EndpointNetConfig()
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

    def to_numpy(self) -> NumpyEndpointNet:
        """A copy of the weights as the numpy network used for prediction."""
        state = {k: v.detach().numpy().copy() for k, v in self.state_dict().items()}
        return NumpyEndpointNet.from_state_dict(self.config, state)

    @classmethod
    def from_numpy(cls, net: NumpyEndpointNet) -> EndpointNet:
        """The torch module with the weights of a numpy network (for gradients, fine-tuning)."""
        module = cls(net.config)
        module.load_state_dict({k: torch.from_numpy(v) for k, v in net.state_dict().items()})
        return module.eval()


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
    net_config: EndpointNetConfig | None = None,
    config: TrainingConfig | None = None,
    initial: EndpointNet | None = None,
    scalers: tuple[Standardizer, Standardizer] | None = None,
) -> tuple[EndpointNet, Standardizer, Standardizer, TrainingHistory]:
    """Train ``g_θ`` by minimizing Eq. 2 and select the epoch with the lowest validation loss.

    Parameters
    ----------
    x_train : ndarray, shape (N, n_inputs)
    y_train : ndarray, shape (N, n_outputs)
    x_val : ndarray, shape (M, n_inputs)
    y_val : ndarray, shape (M, n_outputs)
    initial : EndpointNet, optional
        Start from a copy of these weights (fine-tuning) instead of a seeded initialisation.
    scalers : (Standardizer, Standardizer), optional
        Input and target standardizers to use (those ``initial`` was trained with) instead of
        fitting them to the training data.

    Returns
    -------
    net : EndpointNet
        In eval mode, with the weights of the best validation epoch.
    x_scaler, y_scaler : Standardizer
    history : TrainingHistory
    """
    net_config = net_config or EndpointNetConfig()
    config = config or TrainingConfig()
    x_train, y_train = np.asarray(x_train, float), np.asarray(y_train, float)
    x_val, y_val = np.asarray(x_val, float), np.asarray(y_val, float)
    _check_xy(x_train, y_train, "training", net_config)
    _check_xy(x_val, y_val, "validation", net_config)
    start = time.perf_counter()
    if scalers is not None:
        x_scaler, y_scaler = scalers
    else:
        x_scaler, y_scaler = Standardizer.fit(x_train), Standardizer.fit(y_train)

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32)

    xt, yt = tensor(x_scaler.transform(x_train)), tensor(y_scaler.transform(y_train))
    xv, yv = tensor(x_scaler.transform(x_val)), tensor(y_scaler.transform(y_val))

    generator = torch.Generator().manual_seed(config.seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        net = EndpointNet(net_config)
    if initial is not None:
        net.load_state_dict(copy.deepcopy(initial.state_dict()))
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
