"""The geometric landmark proposer: the five landmarks from labelled points by the scene's
geometry (:class:`GeometricProposer`, and :func:`propose_landmarks`, the entry point with it as
the default proposer).

It needs to know which points belong to which structure: labels with the simulator's object
ids (:class:`~dkmp.perception.proposal.types.SegmentationIds`), given

* as one label per cloud point, shape (P,) (e.g. from :func:`dkmp.sim.camera.point_cloud`), or
* as a segmentation image, shape (h, w), mapped onto the points through the camera's
  projection (``camera.project``; :func:`point_labels`), as a dataset's demonstration stores it,
* or, for a scene without labels, from a
  :class:`~dkmp.perception.proposal.types.PointSegmenter` given to the proposer (a learned
  segmenter plugs in there; a learned landmark detector replaces the whole proposer behind
  :class:`~dkmp.perception.proposal.types.LandmarkProposer`). Without labels and without a
  segmenter every landmark is left to the surgeon: colour alone does not separate the
  structures well enough (``docs/proposal.md``, "Colour alone").

From the labelled points it estimates, in the scene frame of :mod:`dkmp.landmarks` (x lateral,
+x towards the right end of the dissection line; y cranial; z ventral):

* ``grasp`` and ``next``: the centre of the grasper's and of the instrument's tip sphere, from
  the visible cap of the sphere (its centroid moved by two thirds of the radius along the line
  of sight); when the tip is hidden, extrapolated along the tool's shaft (low confidence); the
  instrument's tip is also checked to lie on the dissection line;
* ``left`` and ``right``: the two ends of the dissection line, from the extremes of the points
  on the line (flying pixels at the tools' silhouettes dropped), moved from the line's visible
  surface down to the wall it marks. Each end is checked by what is seen beyond it along the
  line: the liver means the line ends at the gallbladder's edge (confident); the gallbladder
  means the line runs on under a fold, and the end is mirrored from the other one about the
  gallbladder's midline (low confidence); a tool over the end, or nothing measured, leaves it
  a candidate below the threshold;
* ``start``: the lowest point of the liver bed, the neck end of the gallbladder fossa
  (:meth:`dkmp.sim.anatomy.Anatomy.start_point`). It is seen while the freed part of the
  gallbladder lies in its bed: the caudal end of the gallbladder is then the neck, and the
  landmark is the liver's surface under it, on the midline of the gallbladder's attached part.
  Once a retraction has lifted and folded that flap, the neck is no longer there and nothing on
  the liver's surface marks the point, so the proposal has low confidence -- unless the start
  confirmed earlier in the same surgery is given (``known={"start": ...}``): the liver bed does
  not move between the retractions of one surgery.

The confidences are fixed levels per kind of evidence (e.g. 0.95 for a tip seen with at least
:attr:`ProposerConfig.full_tip_points` points, 0.9 for a line end with the liver beyond it,
0.85 for a neck in its bed, 0.4 for a line end under a tool, 0.3 for a mirrored end or a tip
extrapolated along its shaft, 0.1 for a folded flap's end); ``python -m
dkmp.experiments.proposal_eval`` measures the errors behind each level on simulated scenes
(``docs/proposal.md``).

Everything here is numpy; nothing imports MuJoCo. Lengths are metres.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

from dkmp._validate import check_int, check_real
from dkmp.errors import InputError
from dkmp.landmarks import LANDMARK_NAMES
from dkmp.perception.objects import (
    GRASPER_TIP_RADIUS,
    INSTRUMENT_TIP_RADIUS,
    LINE_RADIUS,
    SHAFT_RADIUS,
)
from dkmp.perception.proposal.types import (
    DEFAULT_CONFIDENCE_THRESHOLD,
    Camera,
    LandmarkProposal,
    LandmarkProposer,
    PointSegmenter,
    Proposal,
    SegmentationIds,
    Viewpoint,
    check_cloud,
)

# -- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ProposerConfig:
    """Geometry of the tools and of the marked line, and the evidence limits of
    :class:`GeometricProposer`. The defaults describe the simulator's scene
    (:mod:`dkmp.sim.objects`); a lab sets its instruments' sizes. Lengths in metres.

    Attributes
    ----------
    grasper_tip_radius, instrument_tip_radius : float
        Radius of the (spherical) tip of each tool; the landmark is its centre.
    grasper_shaft_radius, instrument_shaft_radius : float
        Shaft radii (the visible surface lies this far in front of the axis).
    grasper_tip_to_shaft, instrument_tip_to_shaft : float
        Distance along the shaft's axis from the tip's centre to the nearest visible part of
        the shaft (the capsule's start minus its end cap).
    line_radius : float
        Half thickness of the marked dissection line.
    line_lift : float
        Height of the marked line's axis above the wall's boundary vertices (the landmark).
    end_band : float
        Points within this distance of the line's extreme (along it) make up its end.
    end_direction_length : float
        The line's direction at an end is taken from its points within this length of it.
    probe_steps : tuple of float
        Distances beyond an end, along the line, where the surface seen is looked at: the
        liver there means the line ends at the gallbladder's edge; the gallbladder, that it
        goes on under a fold.
    ray_radius : float
        Cloud points within this distance of a line of sight (at the probe's depth) count as
        lying on it.
    tool_clearance : float
        A tool passing in front within this distance of a line end's line of sight (at the
        end's depth) may hide the line's continuation: the end is then only a candidate.
    edge_angle : float
        A point on the line seen within this angle (rad) of a nearer tool point is a flying
        pixel at the tool's silhouette and is dropped (0.004 rad: 2 px of a ZED2 at HD720).
    edge_distance : float
        The same without a camera (lines of sight vertical): horizontal distance (m).
    neck_band : float
        Points of the gallbladder within this distance of its caudal extreme make up its end.
    neck_max_height : float
        The gallbladder's caudal end lies in its bed (is the neck) only when it is at most this
        high above the liver around it.
    flap_max_height : float
        ... and when the freed part of the gallbladder (caudal of the line) lies, in the
        median, at most this high above the liver's smooth surface; a lifted and folded flap
        lies higher (the heights the default rests on: ``docs/proposal.md``).
    neck_max_off_midline : float
        ... and when the caudal end lies at most this far across from the midline of the
        gallbladder's attached part.
    liver_radius : float
        Liver points within this horizontal distance give the liver's height under a point.
    min_tip_points, full_tip_points : int
        A tip seen with fewer points than the first is not used; from the second on it counts as
        seen completely.
    min_line_points : int
        Fewest points on the dissection line for its ends to be proposed.
    min_shaft_points : int
        Fewest points on a shaft for the tip to be extrapolated from it.
    """

    grasper_tip_radius: float = GRASPER_TIP_RADIUS
    instrument_tip_radius: float = INSTRUMENT_TIP_RADIUS
    grasper_shaft_radius: float = SHAFT_RADIUS
    instrument_shaft_radius: float = 0.7 * SHAFT_RADIUS
    grasper_tip_to_shaft: float = 1.2 * GRASPER_TIP_RADIUS - SHAFT_RADIUS
    instrument_tip_to_shaft: float = 1.5 * INSTRUMENT_TIP_RADIUS - 0.7 * SHAFT_RADIUS
    line_radius: float = LINE_RADIUS
    line_lift: float = 0.0014
    end_band: float = 0.0015
    end_direction_length: float = 0.006
    probe_steps: tuple[float, ...] = (0.0035, 0.005, 0.0065)
    ray_radius: float = 0.0012
    edge_angle: float = 0.004
    tool_clearance: float = 0.003
    edge_distance: float = 0.0015
    neck_band: float = 0.003
    neck_max_height: float = 0.005
    flap_max_height: float = 0.00275
    neck_max_off_midline: float = 0.004
    liver_radius: float = 0.01
    min_tip_points: int = 3
    full_tip_points: int = 8
    min_line_points: int = 8
    min_shaft_points: int = 10

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "probe_steps":
                ok = bool(value) and all(
                    isinstance(v, int | float) and not isinstance(v, bool) and 0 < v < 0.05
                    for v in value
                )
                if not ok:
                    raise InputError(f"probe_steps: expected distances in (0, 0.05) m, got {value}")
            elif f.name.startswith(("min_", "full_")):
                check_int(f.name, value, 1, 10_000)
            else:
                check_real(f.name, value, 0.0, 0.1)
        if self.full_tip_points < self.min_tip_points:
            raise InputError(
                f"full_tip_points ({self.full_tip_points}) must be >= min_tip_points "
                f"({self.min_tip_points})"
            )


# -- labels and lines of sight -----------------------------------------------------------------


def point_labels(cloud: np.ndarray, segmentation: np.ndarray, camera: Camera) -> np.ndarray:
    """Label of every cloud point, read from a segmentation image through the camera.

    Each point is projected with ``camera.project`` (pixel coordinates of a ``camera.width``
    x ``camera.height`` image) and takes the label of the segmentation pixel it falls in; the
    segmentation may be smaller than the camera's image by any factor (a dataset stores it at
    the stored image's size).

    Parameters
    ----------
    cloud : ndarray, shape (P, 3) or (P, 6)
        Points in the scene frame (m).
    segmentation : ndarray of int, shape (h, w)
        Object id per pixel.
    camera : Camera
        The camera that took the image (and measured the cloud).

    Returns
    -------
    ndarray of int64, shape (P,)
        Label per point; -1 where a point projects outside the image or behind the camera.

    Raises
    ------
    InputError
        ``segmentation`` is not a 2-D integer image, or the camera has no projection.
    """
    seg = np.asarray(segmentation)
    if seg.ndim != 2 or seg.size == 0 or seg.dtype.kind not in "iu":
        raise InputError(
            f"segmentation_labels: expected an integer image of shape (h, w), got dtype "
            f"{seg.dtype} and shape {seg.shape}"
        )
    if not isinstance(camera, Camera):
        raise InputError(
            "camera: a segmentation image needs the camera that took it (an object with "
            "position, width, height and project(points)), got "
            f"{type(camera).__name__}"
        )
    xyz = np.asarray(cloud, dtype=float)[:, :3]
    pixels, depth = camera.project(xyz)
    pixels = np.asarray(pixels, dtype=float)
    h, w = seg.shape
    col = np.floor(pixels[:, 0] * (w / float(camera.width)))
    row = np.floor(pixels[:, 1] * (h / float(camera.height)))
    inside = (np.asarray(depth) > 0) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.full(len(xyz), -1, dtype=np.int64)
    out[inside] = seg[row[inside].astype(int), col[inside].astype(int)]
    return out


class _View:
    """Lines of sight: from the camera's centre, or straight down when no camera is known
    (a camera above the scene, as every laparoscope and the paper's ZED2 are)."""

    def __init__(self, camera: Camera | Viewpoint | None) -> None:
        self.origin = None
        if camera is not None:
            if not hasattr(camera, "position"):
                raise InputError(
                    "camera: expected a Camera or a Viewpoint (an object with a position), got "
                    f"{type(camera).__name__}"
                )
            try:
                origin = np.asarray(camera.position, dtype=float)
            except (TypeError, ValueError):
                origin = np.full(1, np.nan)
            if origin.shape != (3,) or not np.isfinite(origin).all():
                raise InputError(
                    f"camera: position must be 3 finite numbers, got {camera.position!r}"
                )
            self.origin = origin

    def direction(self, points: np.ndarray) -> np.ndarray:
        """Unit direction from the viewer towards ``points`` (..., 3) → (..., 3)."""
        if self.origin is None:
            return np.broadcast_to(np.array([0.0, 0.0, -1.0]), np.shape(points)).copy()
        d = np.asarray(points, dtype=float) - self.origin
        return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance along the line of sight (larger is farther from the viewer), (...)."""
        if self.origin is None:
            return -np.asarray(points, dtype=float)[..., 2]
        return np.linalg.norm(np.asarray(points, dtype=float) - self.origin, axis=-1)

    def on_ray(self, xyz: np.ndarray, target: np.ndarray, radius: float) -> np.ndarray:
        """Which points lie within ``radius`` of the line of sight through ``target``, with
        the distance scaled to the target's depth; returns their mask (P,) and each point's
        distance along the line of sight minus the target's (P,)."""
        u = self.direction(target)
        if self.origin is None:
            perp = np.linalg.norm(xyz[:, :2] - target[:2], axis=1)
            return perp <= radius, (target[2] - xyz[:, 2])
        rel = xyz - self.origin
        along = rel @ u
        perp = np.linalg.norm(rel - along[:, None] * u, axis=1)
        depth = float(np.linalg.norm(target - self.origin))
        scaled = np.where(along > 0, perp * depth / np.maximum(along, 1e-9), np.inf)
        return scaled <= radius, along - depth


# -- the geometric proposer --------------------------------------------------------------------


@dataclass
class _Evidence:
    """Labelled point sets of one scene."""

    xyz: np.ndarray  # (P, 3)
    labels: np.ndarray  # (P,)
    ids: SegmentationIds

    def of(self, label: int) -> np.ndarray:
        return self.xyz[self.labels == label]


def _cap_centre(pts: np.ndarray, radius: float, view: _View) -> tuple[np.ndarray, np.ndarray]:
    """Centre of a sphere of ``radius`` from points on its visible cap; also the points kept.

    Points farther than ``radius`` + 2.5 mm from the points' median are dropped (flying pixels
    at the tip's silhouette, mislabelled background); the visible cap's centroid lies about
    two thirds of the radius in front of the centre along the line of sight (the mean of
    ``sqrt(r² − ρ²)`` over the projected disc)."""
    med = np.median(pts, axis=0)
    keep = np.linalg.norm(pts - med, axis=1) <= radius + 0.0025
    kept = pts[keep] if keep.sum() >= 2 else pts
    c0 = kept.mean(axis=0)
    return c0 + (2.0 / 3.0) * radius * view.direction(c0), kept


def _principal_axis(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean (3,), unit principal direction (3,) and the fraction of variance along it."""
    mean = pts.mean(axis=0)
    _, s, vt = np.linalg.svd(pts - mean, full_matrices=False)
    var = s**2
    return mean, vt[0], float(var[0] / max(var.sum(), 1e-18))


def _plane_height(pts: np.ndarray, xy: np.ndarray) -> float:
    """Height at ``xy`` (2,) of the least-squares plane through ``pts`` (N, 3)."""
    a = np.c_[np.ones(len(pts)), pts[:, 0] - xy[0], pts[:, 1] - xy[1]]
    coef, *_ = np.linalg.lstsq(a, pts[:, 2], rcond=None)
    return float(coef[0])


class GeometricProposer:
    """Landmarks from labelled points by the scene's geometry (see the module docstring).

    Parameters
    ----------
    config : ProposerConfig
        Tool and line geometry, evidence limits.
    ids : SegmentationIds
        Which label is which structure.
    segmenter : PointSegmenter, optional
        Labels the points when the scene comes without labels (a learned segmenter; none
        ships with dkmp).
    threshold : float
        Confidence below which a landmark is left to the surgeon.
    """

    name = "geometric"

    def __init__(
        self,
        config: ProposerConfig | None = None,
        ids: SegmentationIds | None = None,
        segmenter: PointSegmenter | None = None,
        threshold: float = DEFAULT_CONFIDENCE_THRESHOLD,
    ) -> None:
        self.config = config if config is not None else ProposerConfig()
        self.ids = ids if ids is not None else SegmentationIds()
        if segmenter is not None and not isinstance(segmenter, PointSegmenter):
            raise InputError(
                f"segmenter: expected an object with segment(cloud) -> (labels, probability), "
                f"got {type(segmenter).__name__}"
            )
        self.segmenter = segmenter
        self.threshold = check_real("threshold", threshold, 0.0, 1.0)

    # -- labels -------------------------------------------------------------------------------

    def labels_for(
        self,
        cloud: np.ndarray,
        segmentation_labels: np.ndarray | None,
        camera: Camera | Viewpoint | None,
    ) -> tuple[np.ndarray | None, str]:
        """Per-point labels (P,) and where they came from (see :attr:`Proposal.labels_from`)."""
        if segmentation_labels is not None:
            seg = np.asarray(segmentation_labels)
            if seg.ndim == 1:
                if seg.shape[0] != cloud.shape[0] or seg.dtype.kind not in "iu":
                    raise InputError(
                        f"segmentation_labels: expected one integer label per cloud point, "
                        f"shape ({cloud.shape[0]},), got dtype {seg.dtype} and shape {seg.shape}"
                    )
                return seg.astype(np.int64), "point labels"
            if seg.ndim == 2:
                if camera is None:
                    raise InputError(
                        "camera: a segmentation image (h, w) needs the camera that took it to "
                        "map the cloud's points onto it"
                    )
                return point_labels(cloud, seg, camera), "segmentation image"
            raise InputError(
                f"segmentation_labels: expected labels per point (P,) or a segmentation image "
                f"(h, w), got shape {seg.shape}"
            )
        if self.segmenter is not None:
            labels, _ = self.segmenter.segment(cloud)
            labels = np.asarray(labels)
            if labels.shape != (cloud.shape[0],):
                raise InputError(
                    f"segmenter: returned labels of shape {labels.shape} for {cloud.shape[0]} "
                    "points"
                )
            return labels.astype(np.int64), "segmenter"
        return None, "none"

    # -- the proposal -------------------------------------------------------------------------

    def propose(
        self,
        cloud: np.ndarray,
        segmentation_labels: np.ndarray | None = None,
        camera: Camera | Viewpoint | None = None,
        *,
        known: Mapping[str, Sequence[float]] | None = None,
    ) -> Proposal:
        """Propose the five landmarks of one scene.

        Parameters
        ----------
        cloud : array_like, shape (P, 6)
            x, y, z (m, scene frame), r, g, b (0..1).
        segmentation_labels : array_like of int, shape (P,) or (h, w), optional
            A label per point, or a segmentation image (then ``camera`` is needed); with
            neither, the proposer's segmenter labels the points, and without one every
            landmark is left to the surgeon (confidence 0).
        camera : Camera or Viewpoint, optional
            Lines of sight start at its position (straight down without one). A
            :class:`Viewpoint` (the position alone, as a ``--cloud`` .npz stores it) is enough
            with labels per point; a segmentation image needs a full :class:`Camera`.
        known : mapping of str to 3 floats, optional
            Landmarks already known for this scene, taken as they are with confidence 1 --
            typically ``{"start": p}``, the start confirmed at an earlier retraction of the
            same surgery (the liver bed does not move).

        Returns
        -------
        Proposal

        Raises
        ------
        InputError
            A malformed cloud, labels, camera or ``known`` entry (named).
        """
        xyz6 = check_cloud(cloud)
        labels, source = self.labels_for(xyz6, segmentation_labels, camera)
        view = _View(camera)
        known_rows = _check_known(known)
        if labels is None:
            props = [
                LandmarkProposal(
                    n,
                    None,
                    0.0,
                    "no segmentation of the scene (no labels and no segmenter): click it",
                    "none",
                )
                for n in LANDMARK_NAMES
            ]
        else:
            ev = _Evidence(xyz6[:, :3], labels, self.ids)
            left, right, line_pts = self._line_ends(ev, view)
            nxt = self._tip(
                ev,
                view,
                "next",
                self.ids.instrument_tip,
                self.ids.instrument,
                self.config.instrument_tip_radius,
                self.config.instrument_shaft_radius,
                self.config.instrument_tip_to_shaft,
                "instrument",
            )
            nxt = _check_on_line(nxt, line_pts, self.config)
            grasp = self._tip(
                ev,
                view,
                "grasp",
                self.ids.grasper_tip,
                self.ids.grasper,
                self.config.grasper_tip_radius,
                self.config.grasper_shaft_radius,
                self.config.grasper_tip_to_shaft,
                "grasper",
            )
            start = self._start(ev, line_pts)
            props = [start, left, right, nxt, grasp]
        for k, name in enumerate(LANDMARK_NAMES):
            if name in known_rows:
                props[k] = LandmarkProposal(
                    name, known_rows[name], 1.0, "known for this scene (given)", "known"
                )
        return Proposal(tuple(props), self.threshold, source, self.name)

    # -- estimators ---------------------------------------------------------------------------

    def _tip(
        self,
        ev: _Evidence,
        view: _View,
        name: str,
        tip_id: int,
        shaft_id: int,
        radius: float,
        shaft_radius: float,
        tip_to_shaft: float,
        tool: str,
    ) -> LandmarkProposal:
        cfg = self.config
        pts = ev.of(tip_id)
        if len(pts) >= cfg.min_tip_points:
            centre, kept = _cap_centre(pts, radius, view)
            n = len(kept)
            span = (n - cfg.min_tip_points) / max(cfg.full_tip_points - cfg.min_tip_points, 1)
            conf = 0.95 if n >= cfg.full_tip_points else 0.6 + 0.3 * min(max(span, 0.0), 1.0)
            reason = f"centre of the {tool}'s tip from {n} points on its visible side"
            if n < 0.6 * len(pts):
                conf *= 0.6
                reason += f" ({len(pts) - n} of {len(pts)} labelled points lie off the tip)"
            return LandmarkProposal(name, centre, conf, reason, "tip", n)
        shaft = ev.of(shaft_id)
        seen = f"the {tool}'s tip is hidden ({len(pts)} points)"
        if len(shaft) >= cfg.min_shaft_points:
            mean, axis, straight = _principal_axis(shaft)
            if axis[2] < 0:
                axis = -axis  # shafts rise from their tips towards the ports
            v = view.direction(mean)
            v_perp = v - (v @ axis) * axis
            norm = np.linalg.norm(v_perp)
            if norm > 1e-9:
                mean = mean + (2.0 / np.pi) * shaft_radius * v_perp / norm
            t = (shaft - mean) @ axis
            t_tip = float(np.percentile(t, 2)) - tip_to_shaft
            centre = mean + t_tip * axis
            conf = 0.3 if straight > 0.9 else 0.15
            return LandmarkProposal(
                name,
                centre,
                conf,
                f"{seen}: extrapolated along its shaft from {len(shaft)} points; click it",
                "shaft",
                len(shaft),
            )
        return LandmarkProposal(
            name, None, 0.0, f"{seen} and so is its shaft ({len(shaft)} points): click it", "none"
        )

    def _line_ends(
        self, ev: _Evidence, view: _View
    ) -> tuple[LandmarkProposal, LandmarkProposal, np.ndarray]:
        cfg = self.config
        pts = self._line_points(ev, view)
        if len(pts) < cfg.min_line_points:
            reason = f"the dissection line is not seen ({len(pts)} points): click it"
            return (
                LandmarkProposal("left", None, 0.0, reason, "none", len(pts)),
                LandmarkProposal("right", None, 0.0, reason, "none", len(pts)),
                pts,
            )
        # Direction of the line in the table plane; +x is towards its right end.
        mean_xy = pts[:, :2].mean(axis=0)
        _, _, vt = np.linalg.svd(pts[:, :2] - mean_xy, full_matrices=False)
        t_dir = vt[0] if vt[0][0] >= 0 else -vt[0]
        s = (pts[:, :2] - mean_xy) @ t_dir
        ends = {}
        for side, sign in (("left", -1.0), ("right", 1.0)):
            extreme = s.max() if sign > 0 else s.min()
            near = pts[np.abs(s - extreme) <= cfg.end_band]
            surface = near.mean(axis=0)
            # The line's direction at this end (it curves where cuts advanced it unevenly).
            outward = np.r_[sign * t_dir, 0.0]
            local = pts[np.abs(s - extreme) <= cfg.end_direction_length]
            if len(local) >= 3:
                _, _, lv = np.linalg.svd(local[:, :2] - local[:, :2].mean(axis=0))
                u = lv[0] if lv[0] @ (sign * t_dir) >= 0 else -lv[0]
                outward = np.r_[u, 0.0]
            # From the line's visible surface to the boundary vertex under its end: back along
            # the line of sight by two thirds of the radius, down by the lift, and outwards by
            # what the end cap adds beyond the points' mean.
            vertex = surface + (2.0 / 3.0) * cfg.line_radius * view.direction(surface)
            vertex = vertex - np.array([0.0, 0.0, cfg.line_lift])
            vertex = vertex + outward * max(cfg.line_radius - cfg.end_band / 2, 0.0)
            state = self._beyond(ev, view, surface, outward)
            ends[side] = (vertex, state, len(near))
        props = {}
        for side, other in (("left", "right"), ("right", "left")):
            vertex, state, n_end = ends[side]
            if state == "open":
                props[side] = LandmarkProposal(
                    side,
                    vertex,
                    0.9 if n_end >= 3 else 0.7,
                    f"end of the dissection line ({len(pts)} points), the liver seen beyond it",
                    "line",
                    n_end,
                )
            elif state == "unseen":
                props[side] = LandmarkProposal(
                    side,
                    vertex,
                    0.4,
                    f"end of the dissection line ({len(pts)} points), but what lies beyond it "
                    "is covered by a tool or not measured: check it",
                    "line",
                    n_end,
                )
            else:
                mirrored = self._mirror(ev, ends[other][0], vertex, pts)
                both = ends[other][1] == "hidden"
                props[side] = LandmarkProposal(
                    side,
                    mirrored if mirrored is not None else vertex,
                    0.15 if both or mirrored is None else 0.3,
                    "the line's visible end is not its end (the gallbladder goes on beyond it: "
                    "the line runs on under a fold); "
                    + (
                        "mirrored from the other end about the gallbladder's midline"
                        if mirrored is not None
                        else "the last point seen"
                    )
                    + ": click it",
                    "mirrored" if mirrored is not None else "line",
                    n_end,
                )
        return props["left"], props["right"], pts

    def _line_points(self, ev: _Evidence, view: _View) -> np.ndarray:
        """Points on the dissection line, without flying pixels: those next to a tool in the
        image (at a depth edge a stereo camera reports depths between the tool and the
        tissue) and isolated ones."""
        cfg = self.config
        pts = ev.of(ev.ids.dissection_line)
        tools = ev.xyz[np.isin(ev.labels, ev.ids.tools())]
        if len(pts) and len(tools):
            if view.origin is None:
                gap = np.linalg.norm(pts[:, None, :2] - tools[None, :, :2], axis=2)
                near_tool = (gap <= cfg.edge_distance).any(axis=1)
            else:
                u_line = view.direction(pts)
                u_tool = view.direction(tools)
                closer = view.distance(tools)[None, :] < view.distance(pts)[:, None] - 0.003
                angle = np.linalg.norm(u_line[:, None, :] - u_tool[None, :, :], axis=2)
                near_tool = ((angle <= cfg.edge_angle) & closer).any(axis=1)
            pts = pts[~near_tool]
        if len(pts) >= 2:
            d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
            np.fill_diagonal(d, np.inf)
            pts = pts[d.min(axis=1) <= 0.003]
        return pts

    def _beyond(self, ev: _Evidence, view: _View, end: np.ndarray, outward: np.ndarray) -> str:
        """What is seen beyond a line end, along the line: ``open`` (the liver: the line ends
        at the gallbladder's edge), ``hidden`` (the gallbladder goes on, so the line does too,
        under a fold) or ``unseen`` (a tool in front, or no measurement)."""
        cfg = self.config
        tools = np.isin(ev.labels, ev.ids.tools())
        near, ahead = view.on_ray(ev.xyz, end, cfg.tool_clearance)
        if (near & tools & (ahead < -0.003)).any():
            return "unseen"  # a tool lies over the end: the line may go on under it
        for step in cfg.probe_steps:
            probe = end + outward * step
            ray, ahead = view.on_ray(ev.xyz, probe, cfg.ray_radius)
            if not ray.any():
                continue
            idx = np.flatnonzero(ray)
            first = ev.labels[idx[np.argmin(ahead[idx])]]  # the surface seen there
            if first == ev.ids.liver:
                return "open"
            if first == ev.ids.gallbladder:
                return "hidden"
            if tools[idx].any():
                return "unseen"
        return "unseen"

    def _mirror(
        self, ev: _Evidence, other: np.ndarray, partial: np.ndarray, line: np.ndarray
    ) -> np.ndarray | None:
        """A hidden line end mirrored from the ``other`` end about the midline of the
        gallbladder's attached part (cranial of the line); None without that part."""
        mid_x = _midline(ev.of(ev.ids.gallbladder), line)
        if mid_x is None:
            return None
        return np.array([2.0 * mid_x - other[0], partial[1], other[2]])

    def _start(self, ev: _Evidence, line: np.ndarray) -> LandmarkProposal:
        cfg = self.config
        gb = ev.of(ev.ids.gallbladder)
        liver = ev.of(ev.ids.liver)
        if len(gb) < 10 or len(liver) < 10:
            return LandmarkProposal(
                "start",
                None,
                0.0,
                f"the gallbladder or the liver is not seen ({len(gb)}, {len(liver)} points): "
                "click the lowest point of the liver bed",
                "none",
                len(gb),
            )
        # The caudal end of the gallbladder: its lowest-y point with neighbours (not a stray).
        order = np.argsort(gb[:, 1])
        end = gb[order[0]]
        for j in order[: min(len(order), 400)]:
            if (np.linalg.norm(gb - gb[j], axis=1) <= 0.0015).sum() >= 4:
                end = gb[j]
                break
        tail = gb[gb[:, 1] <= end[1] + cfg.neck_band]
        tail_x = float(np.median(tail[:, 0]))
        mid_x = _midline(gb, line)
        x = mid_x if mid_x is not None else tail_x
        xy = np.array([x, float(end[1])])
        around = liver[np.linalg.norm(liver[:, :2] - xy, axis=1) <= cfg.liver_radius]
        if len(around) < 10:
            return LandmarkProposal(
                "start",
                np.r_[xy, float(np.median(tail[:, 2]))],
                0.1,
                f"too little liver seen around the gallbladder's caudal end ({len(around)} "
                "points): click the lowest point of the liver bed",
                "folded-flap",
                len(tail),
            )
        z_liver = _plane_height(around, xy)
        position = np.r_[xy, z_liver]
        # Does the freed part of the gallbladder (caudal of the line) lie in its bed? Its height
        # above the liver's smooth surface around it, and its caudal end's, say so.
        flap = gb[gb[:, 1] < np.median(line[:, 1]) - 0.002] if len(line) else gb
        flap_height = _height_above(flap, liver, cfg.liver_radius * 3.5)
        tail_height = float(np.median(tail[:, 2])) - _plane_height(around, tail[:, :2].mean(0))
        off_mid = abs(tail_x - mid_x) if mid_x is not None else 0.0
        problems = []
        if flap_height is None or flap_height > cfg.flap_max_height:
            problems.append(
                "the freed flap lies "
                + ("(unmeasured)" if flap_height is None else f"{flap_height * 1000:.1f} mm")
                + " above the liver (lifted and folded)"
            )
        if tail_height > cfg.neck_max_height:
            problems.append(f"its caudal end {tail_height * 1000:.1f} mm above the liver")
        if off_mid > cfg.neck_max_off_midline:
            problems.append(f"its caudal end {off_mid * 1000:.1f} mm off the gallbladder's midline")
        if not problems:
            return LandmarkProposal(
                "start",
                position,
                0.85,
                f"the gallbladder lies in its bed (flap {flap_height * 1000:.1f} mm above the "
                "liver): the neck end of the fossa, on the liver "
                f"({len(tail)} + {len(around)} points)",
                "neck",
                len(tail),
            )
        return LandmarkProposal(
            "start",
            position,
            0.1,
            "the neck is out of its bed (" + "; ".join(problems) + ") and nothing marks the "
            "lowest point of the liver bed: click it (or give the start confirmed earlier in this "
            "surgery)",
            "folded-flap",
            len(tail),
        )


def _midline(gb: np.ndarray, line: np.ndarray) -> float | None:
    """x of the midline of the gallbladder's attached part (cranial of the line): the median
    of the mid-points of its 2 mm slices across; None when too little of it is seen."""
    if len(line) == 0:
        return None
    attached = gb[gb[:, 1] > np.median(line[:, 1]) + 0.002]
    if len(attached) < 20:
        return None
    mids = []
    for lo in np.arange(attached[:, 1].min(), attached[:, 1].max(), 0.002):
        sl = attached[(attached[:, 1] >= lo) & (attached[:, 1] < lo + 0.002)]
        if len(sl) >= 4:
            mids.append(0.5 * (sl[:, 0].min() + sl[:, 0].max()))
    return float(np.median(mids)) if mids else None


def _quadratic_terms(xy: np.ndarray, centre: np.ndarray) -> np.ndarray:
    x, y = xy[:, 0] - centre[0], xy[:, 1] - centre[1]
    return np.c_[np.ones(len(xy)), x, y, x * x, x * y, y * y]


def _height_above(pts: np.ndarray, liver: np.ndarray, radius: float) -> float | None:
    """Median height of ``pts`` above the liver's smooth (quadratic) surface fitted to the
    liver points within ``radius`` of their centroid; None with too few of either."""
    if len(pts) < 10:
        return None
    centre = pts[:, :2].mean(axis=0)
    around = liver[np.linalg.norm(liver[:, :2] - centre, axis=1) <= radius]
    if len(around) < 30:
        return None
    coef, *_ = np.linalg.lstsq(_quadratic_terms(around, centre), around[:, 2], rcond=None)
    return float(np.median(pts[:, 2] - _quadratic_terms(pts, centre) @ coef))


def _check_known(known: Mapping[str, Sequence[float]] | None) -> dict[str, np.ndarray]:
    if known is None:
        return {}
    if not isinstance(known, Mapping):
        raise InputError(f"known: expected a mapping of landmark names to points, got {known!r}")
    out = {}
    for name, value in known.items():
        if name not in LANDMARK_NAMES:
            raise InputError(
                f"known: unknown landmark {name!r}; expected some of {', '.join(LANDMARK_NAMES)}"
            )
        try:
            row = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"known: '{name}' must be three numbers, got {value!r}") from None
        if row.shape != (3,) or not np.isfinite(row).all():
            raise InputError(f"known: '{name}' must be three finite numbers, got {value!r}")
        out[name] = row
    return out


def _check_on_line(
    prop: LandmarkProposal, line: np.ndarray, cfg: ProposerConfig
) -> LandmarkProposal:
    """The instrument's tip marks a point *on* the dissection line: lower the confidence of a
    tip proposed far from the line."""
    if prop.position is None or len(line) == 0:
        return prop
    gap = float(np.linalg.norm(line - prop.position, axis=1).min())
    limit = cfg.instrument_tip_radius + cfg.line_lift + 0.004
    if gap <= limit:
        return prop
    return LandmarkProposal(
        prop.name,
        prop.position,
        min(prop.confidence, 0.3),
        prop.reason + f"; but {gap * 1000:.1f} mm from the dissection line (not on it?)",
        prop.source,
        prop.n_points,
    )


def propose_landmarks(
    observation_cloud: np.ndarray,
    labels: np.ndarray | None = None,
    camera: Camera | Viewpoint | None = None,
    *,
    proposer: LandmarkProposer | None = None,
    known: Mapping[str, Sequence[float]] | None = None,
) -> Proposal:
    """Propose the five landmarks of one observed scene (the entry point for the GUI's
    pre-fill and for ``dkmp trial``).

    Parameters
    ----------
    observation_cloud : array_like, shape (P, 6)
        The camera's coloured point cloud (m, scene frame; colours 0..1).
    labels : array_like of int, shape (P,) or (h, w), optional
        Labels per point (e.g. from :func:`dkmp.sim.camera.point_cloud`) or the segmentation
        image with ``camera``.
    camera : Camera or Viewpoint, optional
        The camera that measured the cloud (e.g. :class:`dkmp.sim.camera.CameraConfig`), or
        only its position (:class:`Viewpoint`).
    proposer : LandmarkProposer, optional
        Default: a :class:`GeometricProposer` with the simulator's ids and tool sizes.
    known : mapping, optional
        Landmarks already known for the scene (e.g. the start confirmed earlier in the
        surgery); passed on to proposers that take it.

    Returns
    -------
    Proposal
    """
    proposer = proposer if proposer is not None else GeometricProposer()
    if known is not None:
        return proposer.propose(observation_cloud, labels, camera, known=known)  # type: ignore[call-arg]
    return proposer.propose(observation_cloud, labels, camera)
