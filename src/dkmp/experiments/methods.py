"""The methods the evaluations compare, by name: DKMP, DeepMP and the references.

One place to build a method for :mod:`dkmp.experiments.reproduce` and
:mod:`dkmp.experiments.study`, so both train the
same thing.  Every method has ``fit(train, val)`` and ``predict_trajectories(demos, n_steps)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from dkmp.errors import InputError
from dkmp.model.policy import DKMPConfig, DKMPPolicy

#: Every method's name, in table order.
METHODS: tuple[str, ...] = ("DKMP", "DeepMP", "nearest-neighbour", "ridge", "ProMP mean")
#: The evaluation's floor: a regression on the simulator's hidden scene parameters
#: (:mod:`dkmp.experiments.baselines.oracle`); it needs data that carry them (simulated or toy).
ORACLE = "oracle"
#: What ``dkmp reproduce`` compares: every method and the oracle.
EVALUATED: tuple[str, ...] = (*METHODS, ORACLE)
#: The objects whose pixels, over the training images, set DeepMP's crop.
ROI_OBJECTS: tuple[str, ...] = ("gallbladder", "dissection_line", "grasper_tip", "instrument_tip")


class Method(Protocol):
    name: str

    def fit(self, train: list, val: list) -> Method: ...

    def predict_trajectories(self, demos: list, n_steps: int = 100) -> np.ndarray: ...


def default_deepmp_config():
    """DeepMP as the evaluations train it within their time budget on two CPU cores.

    96 × 96 pixels of the image's region of interest instead of the paper's 256 × 256 image,
    and at most 30 autoencoder epochs: the smaller image more than halves the autoencoder's
    time and cost no accuracy on the simulated ex vivo set; without the crop DeepMP cannot see
    the instrument tip (the measurements: docs/performance.md).
    """
    from dkmp.experiments.baselines import DeepMPConfig

    return DeepMPConfig(image_size=96, autoencoder_epochs=30)


def make_method(
    name: str,
    seed: int,
    *,
    dkmp: DKMPConfig | None = None,
    deepmp: Any = None,
    crop: tuple[int, int, int, int] | None = None,
    progress: bool = False,
) -> Method:
    """A fresh, untrained method.

    Parameters
    ----------
    name : str
        One of :data:`EVALUATED` (:data:`METHODS` or :data:`ORACLE`).
    seed : int
        Seeds the method's training (DKMP and DeepMP).
    dkmp, deepmp : configs, optional
        The DKMP and DeepMP configurations (defaults: :class:`DKMPConfig`,
        :func:`default_deepmp_config`).
    crop : (top, left, height, width), optional
        DeepMP's image crop when its config has none (chosen from the training images).
    """
    if name not in EVALUATED:
        raise InputError(f"method: expected one of {', '.join(EVALUATED)}, got {name!r}")
    if name == ORACLE:
        from dkmp.experiments.baselines.oracle import OracleBaseline

        return OracleBaseline(dkmp=dkmp)
    if name == "DKMP":
        config = dkmp or DKMPConfig()
        training = replace(config.training, seed=seed, progress=progress)
        return DKMPPolicy(replace(config, training=training))
    from dkmp.experiments import baselines

    if name == "DeepMP":
        deep = deepmp or default_deepmp_config()
        if deep.crop is None and crop is not None:
            deep = replace(deep, crop=tuple(crop))
        return baselines.DeepMP(replace(deep, seed=seed, progress=progress))
    return baselines.BASELINES[name]()


def roi_object_ids(metadata: Mapping[str, Any]) -> tuple[int, ...] | None:
    """Segmentation ids of :data:`ROI_OBJECTS` for a dataset, from its metadata.

    ``metadata["roi_object_ids"]`` when the dataset states them; for the simulator's datasets
    (``generator == "dkmp.sim"``) the ids of :data:`dkmp.sim.objects.OBJECT_IDS`; else None.
    """
    ids = metadata.get("roi_object_ids")
    if ids:
        try:
            return tuple(int(i) for i in ids)
        except (TypeError, ValueError):
            raise InputError(
                f"metadata['roi_object_ids']: expected a list of integer object ids, got {ids!r}"
            ) from None
    if metadata.get("generator") == "dkmp.sim":
        from dkmp.sim.objects import OBJECT_IDS

        return tuple(OBJECT_IDS[name] for name in ROI_OBJECTS)
    return None


def deepmp_crop(
    train: Sequence, metadata: Mapping[str, Any]
) -> tuple[tuple[int, int, int, int] | None, str]:
    """DeepMP's image crop, chosen from the **training** demonstrations only, and how.

    The bounding square of :data:`ROI_OBJECTS` over the training segmentations
    (:func:`dkmp.experiments.baselines.deepmp.crop_from_training`); without segmentations the
    dataset's
    fixed ``metadata["image_roi"]`` (a camera setting, the same for every scene); else the
    whole image.

    Parameters
    ----------
    train : sequence of Demonstration
        The training split (never the test split: its images must not shape the input).
    metadata : mapping
        The dataset's metadata.

    Returns
    -------
    crop : (top, left, height, width) or None
    how : str
        ``"training segmentations"``, ``"dataset image_roi"`` or ``"whole image"``.
    """
    ids = roi_object_ids(metadata)
    if ids is not None:
        from dkmp.experiments.baselines.deepmp import crop_from_training

        crop = crop_from_training(list(train), ids)
        if crop is not None:
            return crop, "training segmentations"
    roi = metadata.get("image_roi")
    if roi is not None:
        return tuple(int(v) for v in roi), "dataset image_roi"
    return None, "whole image"
