"""Deep movement primitives (DeepMP), the end-to-end baseline of the paper (ref. [21]).

DeepMP (Pahič et al.) maps the RGB image of the scene directly to the weights of a movement
primitive.  As in the paper's comparison (Sec. III.D, Table I) it has two parts:

1. a convolutional **autoencoder** trained on image reconstruction (pixel MSE), then frozen.
   Encoder: three stages of 3×3 convolution (padding 1) + ReLU + 2×2 max pooling with 16, 8
   and 3 channels, so an ``S × S`` image becomes a ``3 × S/8 × S/8`` latent (256 → 32×32×3,
   128 → 16×16×3).  The decoder mirrors it (nearest upsampling + 3×3 convolution) and ends in a
   sigmoid;
2. a small convolutional **head** on the frozen latent: 3×3 convolutions with 32, 16, 8 and 4
   channels (ReLU, 2×2 max pooling while the map stays at least 2×2, dropout), a dense layer of
   64 (ReLU, dropout) and a linear output of the 30 ProMP weights (10 normalized Gaussian basis
   functions per dimension, paper Sec. II.B).  The head is trained on trajectory points: the
   loss is the RMSE between the trajectories of the predicted and of the demonstrated weights
   (the least-squares ProMP weights of each demonstration, :meth:`dkmp.model.promp.ProMP.project`),
   both mapped through the same basis.

Both stages use Adam with early stopping on the validation loss (the best state is kept).
Everything random is seeded by :attr:`DeepMPConfig.seed`; the global torch random state of the
caller is restored afterwards.  Predictions use only ``Demonstration.image``.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm.auto import tqdm

from dkmp.data import Demonstration
from dkmp.errors import InputError, ModelFileError
from dkmp.experiments.baselines._common import check_demos, check_fit_data, check_n_steps, phases
from dkmp.model.persist import load_model_dir, require_arrays, require_keys, save_model_dir
from dkmp.model.promp import ProMP

#: Channels of the three encoder stages (Pahič et al.); the last is the latent depth.
ENCODER_CHANNELS: tuple[int, ...] = (16, 8, 3)
#: Channels of the head's convolutions.
HEAD_CHANNELS: tuple[int, ...] = (32, 16, 8, 4)
#: Width of the head's dense layer.
HEAD_HIDDEN = 64
#: Convolution kernel size and the padding that keeps the spatial size.
KERNEL, PADDING = 3, 1
#: Max-pooling window and stride (and the decoder's upsampling factor).
POOL = 2
#: The head pools only while the feature map stays at least this wide.
MIN_HEAD_SPATIAL = 2
#: Total down-sampling of the encoder: the image side must be a multiple of it.
DOWNSAMPLING = POOL ** len(ENCODER_CHANNELS)
#: Floor (m) of the per-weight scale used to normalise the head's targets: a weight that hardly
#: varies over the training set is scaled by 1 mm instead of by its tiny spread.
MIN_WEIGHT_SCALE = 1e-3
#: A latent channel whose standard deviation over the training images stays below this is
#: treated as dead (constant); activations are O(0.1) when the channel is in use.
LATENT_CONSTANT_STD = 1e-6
#: Images processed at once outside training (bounds memory, not results).
INFERENCE_CHUNK = 64
#: Value range of uint8 pixels.
_PIXEL_MAX = 255.0

FORMAT_NAME = "dkmp-baseline-deepmp"
#: Version 2: the stored ProMP has priors relative to the data (``prior_weight_scale``).
FORMAT_VERSION = 2


@dataclass(frozen=True)
class DeepMPConfig:
    """Settings of :class:`DeepMP`.

    Parameters
    ----------
    crop : (int, int, int, int) or None
        ``(top, left, height, width)`` of the image region to use, in source pixels, before
        resizing; ``None`` uses the whole image.  Simulated datasets store theirs as
        ``metadata["image_roi"]`` (the region that holds the gallbladder and both tools).
    image_size : int
        Side ``S`` in pixels the RGB image is resized to (a multiple of 8).  The paper-faithful
        DeepMP uses 256 (a 32×32×3 latent); the default is 128 (16×16×3) because training at 256
        on a CPU takes about four times as long.
    autoencoder_epochs, head_epochs : int
        Largest number of training epochs of each stage.
    batch_size : int
    autoencoder_lr, head_lr : float
        Adam learning rates.
    dropout : float
        Dropout probability in the head (0.25 as in DeepMP).
    patience : int
        Stop a stage after this many epochs without a lower validation loss.
    seed : int
        Seeds weight initialisation, batch order and dropout.
    n_basis : int
        ProMP basis functions per dimension (paper: 10, so 30 weights).
    loss_steps : int
        Phases ``linspace(0, 1, loss_steps)`` at which the head's trajectory loss is evaluated.
    progress : bool
        Show tqdm progress bars while training.
    """

    image_size: int = 128
    crop: tuple[int, int, int, int] | None = None
    autoencoder_epochs: int = 100
    head_epochs: int = 300
    batch_size: int = 16
    autoencoder_lr: float = 1e-3
    head_lr: float = 1e-3
    dropout: float = 0.25
    patience: int = 20
    seed: int = 0
    n_basis: int = 10
    loss_steps: int = 100
    progress: bool = True

    def __post_init__(self) -> None:
        if self.crop is not None:
            try:
                crop = tuple(int(v) for v in self.crop)
            except (TypeError, ValueError):
                crop = ()
            if len(crop) != 4 or min(crop[:2]) < 0 or min(crop[2:]) < 1:
                raise InputError(
                    f"crop: expected (top, left, height, width) with height, width >= 1, got "
                    f"{self.crop!r}"
                )
            object.__setattr__(self, "crop", crop)  # JSON gives a list; keep it a tuple
        for name in (
            "autoencoder_epochs",
            "head_epochs",
            "batch_size",
            "patience",
            "n_basis",
            "loss_steps",
            "image_size",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise InputError(f"{name}: expected a positive integer, got {value!r}")
        if self.image_size % DOWNSAMPLING:
            raise InputError(
                f"image_size: expected a multiple of {DOWNSAMPLING} (three 2×2 poolings), got "
                f"{self.image_size}"
            )
        if self.n_basis < 2 or self.loss_steps < 2:
            raise InputError(
                f"n_basis and loss_steps: expected at least 2, got {self.n_basis} and "
                f"{self.loss_steps}"
            )
        for name in ("autoencoder_lr", "head_lr"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise InputError(f"{name}: expected a positive number, got {value!r}")
        if not (isinstance(self.dropout, int | float) and 0 <= self.dropout < 1):
            raise InputError(f"dropout: expected a probability in [0, 1), got {self.dropout!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise InputError(f"seed: expected an integer, got {self.seed!r}")
        if not isinstance(self.progress, bool):
            raise InputError(f"progress: expected True or False, got {self.progress!r}")

    @property
    def latent_size(self) -> int:
        """Side of the latent map, ``image_size / 8``."""
        return self.image_size // DOWNSAMPLING


# ---------------------------------------------------------------------------------------------
# Networks


def _glorot_init(module: nn.Module) -> None:
    """Glorot-uniform weights and zero biases for every convolution and dense layer.

    PyTorch's default initialisation let the 3-channel ReLU latent die (all channels constant
    over the images) in about one training run in five on small data; with Glorot-uniform
    weights and zero biases (the Keras defaults) it did not happen in our trials.
    """
    for layer in module.modules():
        if isinstance(layer, nn.Conv2d | nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)


class ConvAutoencoder(nn.Module):
    """The DeepMP convolutional autoencoder: (B, 3, S, S) in [0, 1] → latent → (B, 3, S, S).

    The latent has shape (B, 3, S/8, S/8).
    """

    def __init__(self) -> None:
        super().__init__()
        enc: list[nn.Module] = []
        c_in = 3
        for c_out in ENCODER_CHANNELS:
            enc += [nn.Conv2d(c_in, c_out, KERNEL, padding=PADDING), nn.ReLU(), nn.MaxPool2d(POOL)]
            c_in = c_out
        self.encoder = nn.Sequential(*enc)
        dec: list[nn.Module] = []
        outs = (*reversed(ENCODER_CHANNELS[:-1]), 3)  # 8, 16, then back to RGB
        for k, c_out in enumerate(outs):
            last = k == len(outs) - 1
            dec += [
                nn.Upsample(scale_factor=POOL, mode="nearest"),
                nn.Conv2d(c_in, c_out, KERNEL, padding=PADDING),
                nn.Sigmoid() if last else nn.ReLU(),
            ]
            c_in = c_out
        self.decoder = nn.Sequential(*dec)
        _glorot_init(self)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) → (B, 3, S/8, S/8)."""
        return self.encoder(images)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, 3, S/8, S/8) → (B, 3, S, S) in (0, 1)."""
        return self.decoder(latent)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Reconstruction of ``images``, same shape."""
        return self.decode(self.encode(images))


class DeepMPHead(nn.Module):
    """CNN from the frozen latent (B, 3, L, L) to normalised ProMP weights (B, n_weights).

    Parameters
    ----------
    latent_size : int
        Side ``L`` of the latent map.
    n_weights : int
        Number of ProMP weights (30).
    dropout : float
    """

    def __init__(self, latent_size: int, n_weights: int, dropout: float) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in, size = ENCODER_CHANNELS[-1], latent_size
        for c_out in HEAD_CHANNELS:
            layers += [nn.Conv2d(c_in, c_out, KERNEL, padding=PADDING), nn.ReLU()]
            if size // POOL >= MIN_HEAD_SPATIAL:
                layers.append(nn.MaxPool2d(POOL))
                size //= POOL
            layers.append(nn.Dropout(dropout))
            c_in = c_out
        self.features = nn.Sequential(*layers)
        self.output = nn.Linear(HEAD_HIDDEN, n_weights)
        self.dense = nn.Sequential(
            nn.Flatten(),
            nn.Linear(c_in * size * size, HEAD_HIDDEN),
            nn.ReLU(),
            nn.Dropout(dropout),
            self.output,
        )
        _glorot_init(self)
        # Start from the mean of the training weights (normalised output 0): a sane first guess
        # that the head then refines.
        nn.init.zeros_(self.output.weight)
        nn.init.zeros_(self.output.bias)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, 3, L, L) → (B, n_weights)."""
        return self.dense(self.features(latent))


# ---------------------------------------------------------------------------------------------
# Images


def crop_from_training(
    demos: Sequence[Demonstration], object_ids: Sequence[int], margin_px: int = 8
) -> tuple[int, int, int, int] | None:
    """The image region DeepMP should look at, chosen from **training** images only.

    The bounding box of every pixel, over the training demonstrations' segmentations, that
    shows one of ``object_ids`` (the gallbladder, the dissection line and both tool tips),
    widened by ``margin_px`` and made square (the network's input is square).  Choosing it from
    all scenes would let the test scenes shape the input (a leak).

    Returns
    -------
    (top, left, height, width) or None
        None when no training demonstration has a segmentation.
    """
    union = None
    for d in demos:
        seg = d.segmentation
        if seg is None or seg.size == 0:
            continue
        mask = np.isin(seg, list(object_ids))
        union = mask if union is None else (union | mask)
    if union is None or not union.any():
        return None
    rows, cols = np.flatnonzero(union.any(axis=1)), np.flatnonzero(union.any(axis=0))
    height, width = union.shape
    side = max(rows[-1] - rows[0], cols[-1] - cols[0]) + 1 + 2 * margin_px
    side = min(side, height, width)
    centre_r, centre_c = (rows[0] + rows[-1]) // 2, (cols[0] + cols[-1]) // 2
    top = int(np.clip(centre_r - side // 2, 0, height - side))
    left = int(np.clip(centre_c - side // 2, 0, width - side))
    return top, left, int(side), int(side)


def preprocess_images(
    demos: list[Demonstration],
    image_size: int,
    crop: tuple[int, int, int, int] | None = None,
) -> torch.Tensor:
    """The scene images as a float tensor in [0, 1], cropped and resized to ``image_size``.

    Resizing is bilinear with antialiasing (so down-scaling averages pixels instead of
    aliasing).  The caller's images are not changed.

    Parameters
    ----------
    demos : list of Demonstration
        Each with ``image`` of shape (H, W, 3), uint8 (any H, W).
    image_size : int
    crop : (top, left, height, width) or None
        Region of each image to keep before resizing.

    Returns
    -------
    torch.Tensor, shape (N, 3, image_size, image_size), float32
    """
    demos = check_demos(demos, "demos")
    out = torch.empty((len(demos), 3, image_size, image_size), dtype=torch.float32)
    for i, d in enumerate(demos):
        img = d.image
        if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3:
            raise InputError(
                f"demos[{i}].image: expected an RGB array of shape (H, W, 3), got "
                f"{getattr(img, 'shape', type(img).__name__)}"
            )
        if img.dtype != np.uint8:
            raise InputError(f"demos[{i}].image: expected dtype uint8, got {img.dtype}")
        if img.shape[0] == 0 or img.shape[1] == 0:
            raise InputError(
                f"demos[{i}].image: the image is empty (shape {img.shape}); DeepMP needs the "
                "RGB images (read the dataset with images=True)"
            )
        if crop is not None:
            top, left, h, w = crop
            if top < 0 or left < 0 or top + h > img.shape[0] or left + w > img.shape[1]:
                raise InputError(
                    f"demos[{i}].image: crop {tuple(crop)} (top, left, height, width) does not "
                    f"fit the image of shape {img.shape}"
                )
            img = img[top : top + h, left : left + w]
        t = torch.from_numpy(np.array(img, dtype=np.float32)).permute(2, 0, 1)[None] / _PIXEL_MAX
        if t.shape[-2:] != (image_size, image_size):
            t = F.interpolate(
                t,
                size=(image_size, image_size),
                mode="bilinear",
                align_corners=False,
                antialias=True,
            )
        out[i] = t[0].clamp(0.0, 1.0)
    return out


# ---------------------------------------------------------------------------------------------
# DeepMP


class DeepMP:
    """DeepMP baseline: RGB image → autoencoder latent → ProMP weights → trajectory.

    Parameters
    ----------
    config : DeepMPConfig, optional

    Attributes
    ----------
    autoencoder_ : ConvAutoencoder
    head_ : DeepMPHead
    promp_ : ProMP
        Defines the basis (not fitted: DeepMP predicts one weight vector per scene).
    weight_mean_, weight_scale_ : ndarray, shape (30,)
        The head predicts ``(w - weight_mean_) / weight_scale_``.
    history_ : dict
        Training curves per epoch (``autoencoder_train_mse``, ``autoencoder_val_mse`` in pixel
        units², ``head_train_rmse``, ``head_val_rmse`` in metres), the best epochs, the
        number of latent channels that vary over the training images
        (``autoencoder_active_channels``; 0 triggers a warning) and the wall-clock seconds of
        each stage.  Train values are means of the batch losses in
        training mode (dropout on).
    """

    name = "DeepMP"

    def __init__(self, config: DeepMPConfig | None = None) -> None:
        if config is not None and not isinstance(config, DeepMPConfig):
            raise InputError(f"config: expected a DeepMPConfig, got {type(config).__name__}")
        self.config = config or DeepMPConfig()

    # -- training -----------------------------------------------------------------------------

    def fit(self, train: list[Demonstration], val: list[Demonstration]) -> DeepMP:
        """Train the autoencoder, freeze it, then train the head.

        Parameters
        ----------
        train : list of Demonstration
            At least two demonstrations with images.
        val : list of Demonstration
            At least one; used for early stopping of both stages.

        Returns
        -------
        self
        """
        cfg = self.config
        train, val = check_fit_data(train, val)
        x_train = preprocess_images(train, cfg.image_size, cfg.crop)
        x_val = preprocess_images(val, cfg.image_size, cfg.crop)

        promp = ProMP(n_dims=3, n_basis=cfg.n_basis)
        both = train + val
        weights = promp.project([d.positions for d in both], [d.time for d in both])
        w_train, w_val = weights[: len(train)], weights[len(train) :]
        weight_mean = w_train.mean(axis=0)
        weight_scale = np.maximum(w_train.std(axis=0), MIN_WEIGHT_SCALE)

        rng = np.random.default_rng(cfg.seed)
        history: dict[str, object] = {}
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            autoencoder = ConvAutoencoder()
            head = DeepMPHead(cfg.latent_size, promp.n_weights, cfg.dropout)

            # Stage 1: reconstruction.
            def ae_batch(idx: np.ndarray) -> torch.Tensor:
                x = x_train[torch.from_numpy(idx)]
                return F.mse_loss(autoencoder(x), x)

            def ae_val() -> float:
                """Pixel MSE over the whole validation set."""
                total = sum(
                    F.mse_loss(autoencoder(c), c, reduction="sum").item()
                    for c in x_val.split(INFERENCE_CHUNK)
                )
                return total / x_val.numel()

            start = time.perf_counter()
            tr, va, best = self._train_stage(
                autoencoder,
                autoencoder.parameters(),
                ae_batch,
                ae_val,
                len(train),
                cfg.autoencoder_epochs,
                cfg.autoencoder_lr,
                rng,
                "DeepMP autoencoder",
            )
            history.update(
                autoencoder_train_mse=tr,
                autoencoder_val_mse=va,
                autoencoder_best_epoch=best,
                autoencoder_seconds=time.perf_counter() - start,
            )

            # Stage 2: the head on the frozen latent.
            autoencoder.eval()
            for p in autoencoder.parameters():
                p.requires_grad_(False)
            with torch.no_grad():
                z_train = torch.cat([autoencoder.encode(c) for c in x_train.split(INFERENCE_CHUNK)])
                z_val = torch.cat([autoencoder.encode(c) for c in x_val.split(INFERENCE_CHUNK)])
            active = int((z_train.std(dim=0).amax(dim=(1, 2)) > LATENT_CONSTANT_STD).sum())
            history["autoencoder_active_channels"] = active
            if active == 0:
                warnings.warn(
                    "DeepMP: the autoencoder latent is the same for every training image (all "
                    f"{ENCODER_CHANNELS[-1]} channels collapsed); the head can only learn the "
                    "mean movement. Try another seed or learning rate.",
                    RuntimeWarning,
                    stacklevel=2,
                )
            basis = torch.as_tensor(promp.basis(phases(cfg.loss_steps)), dtype=torch.float32)
            mean_t = torch.as_tensor(weight_mean, dtype=torch.float32)
            scale_t = torch.as_tensor(weight_scale, dtype=torch.float32)

            def to_traj(w: torch.Tensor) -> torch.Tensor:
                """(B, K) weights → (B, T, 3) positions through the ProMP basis."""
                return torch.einsum(
                    "tn,bdn->btd", basis, w.reshape(len(w), promp.n_dims, cfg.n_basis)
                )

            y_train = to_traj(torch.as_tensor(w_train, dtype=torch.float32))
            y_val = to_traj(torch.as_tensor(w_val, dtype=torch.float32))

            def sq_error(out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
                """Summed squared point distance between trajectories of ``out`` and target."""
                return ((to_traj(mean_t + scale_t * out) - target) ** 2).sum()

            def head_batch(idx: np.ndarray) -> torch.Tensor:
                i = torch.from_numpy(idx)
                n_points = len(idx) * cfg.loss_steps
                return torch.sqrt(sq_error(head(z_train[i]), y_train[i]) / n_points)

            def head_val() -> float:
                total = sum(
                    sq_error(head(z), y).item()
                    for z, y in zip(
                        z_val.split(INFERENCE_CHUNK), y_val.split(INFERENCE_CHUNK), strict=True
                    )
                )
                return float(np.sqrt(total / (len(val) * cfg.loss_steps)))

            start = time.perf_counter()
            tr, va, best = self._train_stage(
                head,
                head.parameters(),
                head_batch,
                head_val,
                len(train),
                cfg.head_epochs,
                cfg.head_lr,
                rng,
                "DeepMP head",
            )
            history.update(
                head_train_rmse=tr,
                head_val_rmse=va,
                head_best_epoch=best,
                head_seconds=time.perf_counter() - start,
            )
        head.eval()
        self.autoencoder_, self.head_, self.promp_ = autoencoder, head, promp
        self.weight_mean_, self.weight_scale_ = weight_mean, weight_scale
        self.history_ = history
        return self

    def _train_stage(
        self,
        module: nn.Module,
        parameters: Iterable[nn.Parameter],
        batch_loss: Callable[[np.ndarray], torch.Tensor],
        val_loss: Callable[[], float],
        n_train: int,
        epochs: int,
        lr: float,
        rng: np.random.Generator,
        desc: str,
    ) -> tuple[list[float], list[float], int]:
        """Adam with early stopping; leaves ``module`` in its best-validation state.

        Returns
        -------
        train_losses, val_losses : list of float
            Per epoch.
        best_epoch : int
            Index of the epoch whose state was kept.
        """
        cfg = self.config
        optimizer = torch.optim.Adam(parameters, lr=lr)
        best_val, best_epoch, waited = float("inf"), -1, 0
        best_state = {k: v.detach().clone() for k, v in module.state_dict().items()}
        train_hist: list[float] = []
        val_hist: list[float] = []
        with tqdm(total=epochs, desc=desc, disable=not cfg.progress, leave=False) as bar:
            for epoch in range(epochs):
                module.train()
                order = rng.permutation(n_train)
                total = 0.0
                for start in range(0, n_train, cfg.batch_size):
                    idx = order[start : start + cfg.batch_size]
                    loss = batch_loss(idx)
                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.step()
                    total += loss.item() * len(idx)
                module.eval()
                with torch.no_grad():
                    current = val_loss()
                train_hist.append(total / n_train)
                val_hist.append(current)
                bar.update(1)
                bar.set_postfix(train=f"{train_hist[-1]:.3g}", val=f"{current:.3g}")
                if current < best_val:
                    best_val, best_epoch, waited = current, epoch, 0
                    best_state = {k: v.detach().clone() for k, v in module.state_dict().items()}
                else:
                    waited += 1
                    if waited >= cfg.patience:
                        break
        module.load_state_dict(best_state)
        module.eval()
        return train_hist, val_hist, best_epoch

    # -- prediction ---------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "head_"):
            raise InputError("this DeepMP is not fitted yet; call fit() or load()")

    def encode(self, demos: list[Demonstration]) -> np.ndarray:
        """Autoencoder latents of the scene images, shape (N, 3, S/8, S/8)."""
        self._check_fitted()
        x = preprocess_images(demos, self.config.image_size, self.config.crop)
        with torch.no_grad():
            return torch.cat(
                [self.autoencoder_.encode(c) for c in x.split(INFERENCE_CHUNK)]
            ).numpy()

    def reconstruct(self, demos: list[Demonstration]) -> np.ndarray:
        """Autoencoder reconstructions, shape (N, S, S, 3), float in [0, 1]."""
        self._check_fitted()
        x = preprocess_images(demos, self.config.image_size, self.config.crop)
        with torch.no_grad():
            rec = torch.cat([self.autoencoder_(c) for c in x.split(INFERENCE_CHUNK)])
        return rec.permute(0, 2, 3, 1).numpy()

    def predict_weights(self, demos: list[Demonstration]) -> np.ndarray:
        """Predicted ProMP weights (dimension-major), shape (N, 30)."""
        self._check_fitted()
        x = preprocess_images(demos, self.config.image_size, self.config.crop)
        with torch.no_grad():
            out = torch.cat(
                [self.head_(self.autoencoder_.encode(c)) for c in x.split(INFERENCE_CHUNK)]
            ).numpy()
        return self.weight_mean_ + self.weight_scale_ * out.astype(np.float64)

    def predict_trajectories(self, demos: list[Demonstration], n_steps: int = 100) -> np.ndarray:
        """Predicted trajectories from the scene images alone.

        Parameters
        ----------
        demos : list of Demonstration
            Only ``image`` is used.
        n_steps : int
            Samples at phases ``linspace(0, 1, n_steps)``.

        Returns
        -------
        ndarray, shape (N, n_steps, 3)
            Positions in metres.
        """
        n_steps = check_n_steps(n_steps)
        weights = self.predict_weights(demos)  # checks that the model is fitted
        return self.promp_.trajectory(weights, phases(n_steps))

    # -- files --------------------------------------------------------------------------------

    def save(self, directory: str | os.PathLike, force: bool = False) -> None:
        """Save as ``model.json`` (config, ProMP basis, history) + ``weights.safetensors``."""
        self._check_fitted()
        arrays = {f"autoencoder.{k}": v.numpy() for k, v in self.autoencoder_.state_dict().items()}
        arrays.update({f"head.{k}": v.numpy() for k, v in self.head_.state_dict().items()})
        arrays.update(weight_mean=self.weight_mean_, weight_scale=self.weight_scale_)
        description = {
            "name": self.name,
            "config": asdict(self.config),
            "promp": self.promp_.get_params(),
            "history": self.history_,
            "torch_version": torch.__version__,
        }
        save_model_dir(directory, FORMAT_NAME, FORMAT_VERSION, description, arrays, force=force)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> DeepMP:
        """Load a model saved by :meth:`save`.

        Raises
        ------
        ModelFileError
            Missing, truncated or foreign directory, or weights that do not fit the stored
            configuration.
        """
        meta, arrays = load_model_dir(directory, FORMAT_NAME, FORMAT_VERSION)
        what = f"{FORMAT_NAME} model directory {directory}"
        require_keys(meta, ("config", "promp", "history"), what)
        known = {f.name for f in fields(DeepMPConfig)}
        if not isinstance(meta["config"], dict) or set(meta["config"]) - known:
            raise ModelFileError(f"{what}: unknown configuration entries in 'model.json'")
        try:
            config = DeepMPConfig(**meta["config"])
            promp = ProMP(**meta["promp"])
        except (InputError, TypeError) as exc:
            raise ModelFileError(f"{what}: invalid configuration ({exc})") from None
        autoencoder = ConvAutoencoder()
        head = DeepMPHead(config.latent_size, promp.n_weights, config.dropout)
        expected = {f"autoencoder.{k}": tuple(v.shape) for k, v in autoencoder.state_dict().items()}
        expected.update({f"head.{k}": tuple(v.shape) for k, v in head.state_dict().items()})
        expected.update(weight_mean=(promp.n_weights,), weight_scale=(promp.n_weights,))
        require_arrays(arrays, expected, what, exact=True)
        for prefix, module in (("autoencoder.", autoencoder), ("head.", head)):
            module.load_state_dict(
                {
                    k.removeprefix(prefix): torch.from_numpy(v.copy())
                    for k, v in arrays.items()
                    if k.startswith(prefix)
                }
            )
            module.eval()
        model = cls(config)
        model.autoencoder_, model.head_, model.promp_ = autoencoder, head, promp
        model.weight_mean_ = arrays["weight_mean"].astype(np.float64)
        model.weight_scale_ = arrays["weight_scale"].astype(np.float64)
        model.history_ = meta["history"]
        return model


__all__ = [
    "ConvAutoencoder",
    "DeepMP",
    "DeepMPConfig",
    "DeepMPHead",
    "preprocess_images",
]
