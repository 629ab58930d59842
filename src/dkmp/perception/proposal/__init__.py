"""Landmark proposal: the five landmarks from the RGB-D point cloud, so the surgeon only corrects.

The paper's surgeons clicked the five landmarks in a point-cloud GUI (44 s per retraction on the
phantom, 64 s ex vivo) and name automating that as future work. A :class:`LandmarkProposer`
proposes them from what the camera measured::

    proposal = proposer.propose(cloud, segmentation_labels=None, camera=None)

and returns a :class:`Proposal`: for each of ``start, left, right, next, grasp``
(:data:`dkmp.landmarks.LANDMARK_NAMES`) a position, a confidence in [0, 1] and a reason in
words. A landmark whose confidence is below the proposal's threshold
(:data:`DEFAULT_CONFIDENCE_THRESHOLD`) is one the surgeon is asked to click; the others are
pre-filled and only confirmed (:func:`decide`).

One module per job:

* :mod:`~dkmp.perception.proposal.types` -- what a proposal is (:class:`Proposal`,
  :class:`LandmarkProposal`, the confidence threshold, :data:`SOURCES`) and what a proposer
  takes (:class:`LandmarkProposer`, :class:`PointSegmenter`, :class:`SegmentationIds`,
  :class:`Camera`, :class:`Viewpoint`, :func:`check_cloud`);
* :mod:`~dkmp.perception.proposal.decision` -- :func:`decide`: which landmarks are taken as
  proposed, which are the surgeon's, and when the set is refused;
* :mod:`~dkmp.perception.proposal.io` -- the ``.npz`` scene file of ``dkmp predict --propose
  --cloud`` (:func:`save_cloud_npz`, :func:`load_cloud_npz`);
* :mod:`~dkmp.perception.proposal.geometric` -- :class:`GeometricProposer`, the proposer
  shipped here (from labelled points by the scene's geometry), its :class:`ProposerConfig`,
  :func:`point_labels` and :func:`propose_landmarks`.

``docs/proposal.md`` describes the interface and what ``python -m
dkmp.experiments.proposal_eval`` measured on simulated scenes.
"""

from dkmp.perception.proposal.decision import CAUSES, Decision, decide
from dkmp.perception.proposal.geometric import (
    GeometricProposer,
    ProposerConfig,
    point_labels,
    propose_landmarks,
)
from dkmp.perception.proposal.io import (
    MAX_NPZ_POINTS,
    NPZ_KEYS,
    load_cloud_npz,
    save_cloud_npz,
)
from dkmp.perception.proposal.types import (
    DEFAULT_CONFIDENCE_THRESHOLD,
    SOURCES,
    Camera,
    LandmarkProposal,
    LandmarkProposer,
    PointSegmenter,
    Proposal,
    SegmentationIds,
    Viewpoint,
    check_cloud,
)

__all__ = [
    "CAUSES",
    "DEFAULT_CONFIDENCE_THRESHOLD",
    "MAX_NPZ_POINTS",
    "NPZ_KEYS",
    "SOURCES",
    "Camera",
    "Decision",
    "GeometricProposer",
    "LandmarkProposal",
    "LandmarkProposer",
    "PointSegmenter",
    "Proposal",
    "ProposerConfig",
    "SegmentationIds",
    "Viewpoint",
    "check_cloud",
    "decide",
    "load_cloud_npz",
    "point_labels",
    "propose_landmarks",
    "save_cloud_npz",
]
