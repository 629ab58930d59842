"""What the surgeon's screen draws in the 3-D view, and the geometry behind it.

The geometry is numpy (tested without a browser): the ProMP band as a tube around the mean
trajectory (:func:`band_mesh`), the seven feature vectors as arrows between landmarks
(:func:`feature_arrows`).  :class:`SceneDrawer` puts them, the cloud, the landmark markers and
the robot's motion into a viser scene (every tab sees the same scene) and keeps what it sent,
so a test can compare the drawn trajectory with the policy's output.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dkmp.errors import InputError
from dkmp.gui.state import LANDMARK_COLORS, LANDMARK_LABELS
from dkmp.landmarks import FEATURE_NAMES, LANDMARK_INDEX, LANDMARK_NAMES

#: Width of the band around the mean: this many standard deviations.
BAND_SIGMAS = 2.0
#: The tube is never thinner than this radius (m), so a well-conditioned start stays visible.
MIN_BAND_RADIUS = 0.0005
#: Nor drawn wider than this (m): outside the training envelope the band grows to decimetres,
#: which would fill the view (the page states the true width).
MAX_BAND_RADIUS = 0.04
#: Colours (RGB 0..255).
TRAJECTORY_COLOR = (20, 90, 230)
BAND_COLOR = (90, 160, 255)
#: The material of every mesh: three.js's standard (PBR) one takes ~10 s to compile under
#: software WebGL (headless Chromium) and would freeze the page at the first marker.
MATERIAL = "toon3"
#: A marker's dark outline: a back-faced sphere this much larger than the marker.
OUTLINE_SCALE = 1.5
OUTLINE_COLOR = (20, 20, 20)
#: How far a label sits from what it names (in marker radii), joined by a leader line.
LABEL_OFFSET = 7.0
ROBOT_PATH_COLOR = (40, 40, 40)
EXECUTED_COLOR = (20, 170, 60)
FEATURE_COLORS = (
    (230, 159, 0),
    (86, 180, 233),
    (0, 158, 115),
    (240, 228, 66),
    (0, 114, 178),
    (213, 94, 0),
    (204, 121, 167),
)


def _frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangent, normal and binormal (T, 3) along a polyline, normals carried from point to
    point by parallel transport (no twist)."""
    n_pts = len(points)
    tangent = np.gradient(points, axis=0) if n_pts > 1 else np.zeros_like(points)
    norm = np.linalg.norm(tangent, axis=1)
    fallback = np.array([0.0, 0.0, 1.0])
    good = norm > 1e-12
    if not good.any():
        tangent = np.tile(fallback, (n_pts, 1))
    else:
        # Where the path stands still, use the nearest moving direction.
        idx = np.flatnonzero(good)
        nearest = idx[np.abs(np.arange(n_pts)[:, None] - idx[None, :]).argmin(axis=1)]
        tangent = tangent[nearest] / norm[nearest][:, None]
    normal = np.empty_like(tangent)
    seed = np.array([0.0, 0.0, 1.0]) if abs(tangent[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = seed - (seed @ tangent[0]) * tangent[0]
    normal[0] = n / np.linalg.norm(n)
    for k in range(1, n_pts):
        n = normal[k - 1] - (normal[k - 1] @ tangent[k]) * tangent[k]
        size = np.linalg.norm(n)
        if size < 1e-9:  # the path turned by 90 degrees in one step: start a fresh normal
            n = seed - (seed @ tangent[k]) * tangent[k]
            size = np.linalg.norm(n)
        normal[k] = n / size
    binormal = np.cross(tangent, normal)
    return tangent, normal, binormal


def _sqrt_psd(m: np.ndarray) -> np.ndarray:
    """Symmetric square roots of (..., k, k) positive semi-definite matrices (continuous in
    the matrix, so the tube's rings do not flip between neighbouring steps)."""
    w, v = np.linalg.eigh(0.5 * (m + np.swapaxes(m, -1, -2)))
    return (v * np.sqrt(np.clip(w, 0.0, None))[..., None, :]) @ np.swapaxes(v, -1, -2)


def band_mesh(
    mean: np.ndarray,
    cov: np.ndarray,
    sigmas: float = BAND_SIGMAS,
    segments: int = 16,
    min_radius: float = MIN_BAND_RADIUS,
    max_radius: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory's uncertainty band as a closed tube mesh.

    Each ring is the ``sigmas``-standard-deviation ellipse of the step's covariance in the
    plane across the path (the covariance projected onto the normal and binormal).

    Parameters
    ----------
    mean : ndarray, shape (T, 3)
    cov : ndarray, shape (T, 3, 3)
    sigmas : float
    segments : int
        Vertices per ring.
    min_radius : float
        Smallest half-width (m) of a ring.
    max_radius : float
        Largest half-width (m) of a ring: a wider ellipse is scaled down to it.

    Returns
    -------
    vertices : ndarray, shape (T * segments, 3)
    faces : ndarray of int, shape (2 * (T - 1) * segments, 3)
    """
    mean = np.asarray(mean, float)
    cov = np.asarray(cov, float)
    if mean.ndim != 2 or mean.shape[1] != 3 or len(mean) < 2:
        raise InputError(f"mean: expected shape (T, 3) with T >= 2, got {mean.shape}")
    if cov.shape != (len(mean), 3, 3):
        raise InputError(f"cov: expected shape ({len(mean)}, 3, 3), got {cov.shape}")
    if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
        raise InputError("mean, cov: contain NaN or inf")
    if segments < 3:
        raise InputError(f"segments: expected at least 3, got {segments}")
    _, normal, binormal = _frames(mean)
    basis = np.stack([normal, binormal], axis=2)  # (T, 3, 2)
    across = np.swapaxes(basis, 1, 2) @ cov @ basis  # (T, 2, 2)
    root = _sqrt_psd(across) * sigmas + min_radius * np.eye(2)
    widest = np.linalg.norm(root, ord=2, axis=(1, 2))  # the ellipse's largest half-width
    root *= np.minimum(1.0, max_radius / np.maximum(widest, 1e-12))[:, None, None]
    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    circle = np.stack([np.cos(theta), np.sin(theta)], axis=0)  # (2, S)
    rings = mean[:, :, None] + basis @ (root @ circle)  # (T, 3, S)
    vertices = np.swapaxes(rings, 1, 2).reshape(-1, 3)
    t, s = np.meshgrid(np.arange(len(mean) - 1), np.arange(segments), indexing="ij")
    a = t * segments + s
    b = t * segments + (s + 1) % segments
    c = a + segments
    d = b + segments
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)], axis=1)
    return vertices, faces.reshape(-1, 3).astype(np.int32)


@dataclass(frozen=True)
class FeatureArrow:
    """One feature vector drawn between two landmarks.

    Attributes
    ----------
    index : int
        0..6 (f1..f7).
    name : str
        Machine name (:data:`dkmp.landmarks.FEATURE_NAMES`).
    start, end : ndarray, shape (3,)
        From the base landmark to the target one: ``end - start`` is the feature.
    share : float or None
        Its share of the attribution (0..1, the shares sum to 1; None without one): the
        arrow's thickness.
    contribution : float or None
        How far it moved the endpoint from the average scene's (m, the norm over the axes).
    """

    index: int
    name: str
    start: np.ndarray
    end: np.ndarray
    share: float | None
    contribution: float | None = None

    @property
    def label(self) -> str:
        """Short, for the view: ``f6`` and, with an attribution, what it moved the endpoint
        (the panel names each feature in full)."""
        text = f"f{self.index + 1}"
        return text if self.contribution is None else f"{text} · {1e3 * self.contribution:.0f} mm"


def feature_arrows(landmarks: np.ndarray, attribution: Any | None = None) -> list[FeatureArrow]:
    """The seven Eq. 1 feature vectors as arrows from their base landmark to their target
    (f1..f4 from ``start``, f5..f7 from ``next``).

    Parameters
    ----------
    landmarks : ndarray, shape (5, 3)
    attribution : dkmp.model.attribution.Attribution, optional
        Each arrow's share is the size of its feature's contribution to the endpoint
        (:attr:`Attribution.per_feature`, norm over the three axes) over the sum of all.
    """
    p = np.asarray(landmarks, float)
    shares: np.ndarray | None = None
    size = None
    if attribution is not None:
        size = np.linalg.norm(np.asarray(attribution.per_feature, float), axis=1)
        total = float(size.sum())
        shares = size / total if total > 0 else np.zeros(len(FEATURE_NAMES))
    arrows = []
    for k, name in enumerate(FEATURE_NAMES):
        target, base = name.split("_from_")
        arrows.append(
            FeatureArrow(
                k,
                name,
                p[LANDMARK_INDEX[base]].copy(),
                p[LANDMARK_INDEX[target]].copy(),
                None if shares is None else float(shares[k]),
                None if size is None else float(size[k]),
            )
        )
    return arrows


def sphere_mesh(radius: float, rings: int = 8, segments: int = 12) -> tuple:
    """A UV sphere: vertices (V, 3) and triangles (F, 3), outward-facing."""
    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack(
        [
            np.outer(np.sin(theta), np.cos(phi)),
            np.outer(np.sin(theta), np.sin(phi)),
            np.outer(np.cos(theta), np.ones_like(phi)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    vertices = np.vstack([[0.0, 0.0, 1.0], ring, [0.0, 0.0, -1.0]]) * radius
    faces = []
    last = len(vertices) - 1
    for j in range(segments):
        k = (j + 1) % segments
        faces.append((0, 1 + k, 1 + j))
        base = 1 + (rings - 2) * segments
        faces.append((last, base + j, base + k))
    for i in range(rings - 2):
        for j in range(segments):
            k = (j + 1) % segments
            a, b = 1 + i * segments + j, 1 + i * segments + k
            c, d = a + segments, b + segments
            faces += [(a, b, d), (a, d, c)]
    # Wound counter-clockwise seen from outside (the order above is the reverse).
    return vertices, np.array(faces, dtype=np.int32)[:, ::-1].copy()


def place_labels(
    anchors: np.ndarray, axes: tuple[np.ndarray, np.ndarray], offset: float, taken: list
) -> np.ndarray:
    """Positions (K, 3) for labels of ``anchors`` (K, 3), each ``offset`` (m) from its anchor
    in the view's plane (``axes``: its right and up vectors), in the direction that keeps it
    farthest, in that plane, from every anchor and every label placed so far (``taken``, a
    list of plane points, extended).  Greedy: in order, eight directions each."""
    right, up = (np.asarray(a, float) for a in axes)
    anchors = np.asarray(anchors, float)
    plane = np.stack([anchors @ right, anchors @ up], axis=1)
    angles = np.deg2rad([90, 45, 135, 0, 180, -45, -135, -90])
    out = np.empty_like(anchors)
    for i, (a, q) in enumerate(zip(anchors, plane)):
        others = np.vstack([plane, np.array(taken).reshape(-1, 2)])
        best, best_gap = None, -1.0
        for angle in angles:
            d = np.array([np.cos(angle), np.sin(angle)])
            spot = q + offset * d
            gaps = np.linalg.norm(others - spot, axis=1)
            gap = float(np.min(gaps)) if len(gaps) else np.inf
            if gap > best_gap + 1e-12:
                best, best_gap = (d, spot), gap
        d, spot = best
        taken.append(spot)
        out[i] = a + offset * (d[0] * right + d[1] * up)
    return out


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """Consecutive points (T, 3) as line segments (T - 1, 2, 3)."""
    p = np.asarray(points, float)
    return np.stack([p[:-1], p[1:]], axis=1)


def segments_polyline(segments: np.ndarray) -> np.ndarray:
    """Line segments (T - 1, 2, 3) back to the polyline (T, 3) they were made from."""
    s = np.asarray(segments, float)
    return np.concatenate([s[:, 0], s[-1:, 1]], axis=0)


class SceneDrawer:
    """Draws into a viser scene (``server.scene``: every tab sees it).

    Parameters
    ----------
    scene : viser.SceneApi
    marker_radius : float
        Radius (m) of the landmark markers; the arrows and lines scale with it.
    """

    def __init__(self, scene: Any, marker_radius: float = 0.0015) -> None:
        self.scene = scene
        self.r = float(marker_radius)
        self.handles: dict[str, Any] = {}
        #: What was last drawn, in the scene frame (for tests and the log).
        self.drawn: dict[str, np.ndarray] = {}

    def _put(self, key: str, handle: Any) -> Any:
        self.handles[key] = handle
        return handle

    def _polyline(
        self, key: str, points: np.ndarray, color: tuple[int, int, int], width_px: float
    ) -> None:
        """Draw ``points`` (K, 3) as the line ``/key``, ``width_px`` screen pixels wide, and
        remember them as drawn.

        Screen-space width, not world units: three.js's world-unit line shader takes 8–23 s
        to compile under software WebGL (SwiftShader, headless Chromium) and the page's main
        thread waits for it, clicks and key presses included."""
        points = np.asarray(points, float)
        self._put(
            key,
            self.scene.add_line_segments(
                f"/{key}",
                points=polyline_segments(points).astype(np.float32),
                colors=color,
                thickness=width_px,
                thickness_units="screen",
            ),
        )
        self.drawn[key] = points.copy()

    def remove(self, prefix: str) -> None:
        """Remove every drawn node whose key starts with ``prefix``."""
        keys = [k for k in self.handles if k.startswith(prefix)]
        # Children first: removing a node removes its children in the browser too.
        keys.sort(key=lambda k: -str(getattr(self.handles[k], "name", "")).count("/"))
        for key in keys:
            try:
                self.handles.pop(key).remove()
            except Exception:  # noqa: BLE001 (a node already gone is fine)
                pass
        for key in [k for k in self.drawn if k.startswith(prefix)]:
            del self.drawn[key]

    # -- the scene -----------------------------------------------------------------------------

    def cloud(self, cloud: np.ndarray, point_size: float = 0.0008) -> None:
        """The coloured point cloud (P, 6): x, y, z (m), r, g, b (0..1)."""
        xyz = np.ascontiguousarray(cloud[:, :3], dtype=np.float32)
        rgb = np.clip(np.asarray(cloud[:, 3:6]) * 255.0, 0, 255).astype(np.uint8)
        self._put(
            "cloud",
            self.scene.add_point_cloud(
                "/cloud",
                points=xyz,
                colors=rgb,
                point_size=point_size,
                point_shape="circle",
                precision="float32",
            ),
        )
        self.drawn["cloud"] = xyz

    def set_view(self, position: np.ndarray, target: np.ndarray) -> None:
        """Where the view looks from and at (scene frame): labels are spread in its plane."""
        back = np.asarray(position, float) - np.asarray(target, float)
        back /= np.linalg.norm(back)
        right = np.cross([0.0, 0.0, 1.0], back)
        if np.linalg.norm(right) < 1e-9:  # looking straight down
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        self.view_axes = (right, np.cross(back, right))

    view_axes: tuple[np.ndarray, np.ndarray] = (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))

    def _marker(self, key: str, name: str, p: np.ndarray, color, radius: float) -> None:
        """A coloured sphere with a dark outline (a larger back-faced sphere behind it), so
        that it stands out on tissue and on the tools alike."""
        position = tuple(float(v) for v in p)
        vertices, faces = sphere_mesh(OUTLINE_SCALE * radius)
        self._put(
            f"{key}/outline",
            self.scene.add_mesh_simple(
                f"/{name}_outline",
                vertices=vertices.astype(np.float32),
                faces=faces,
                color=OUTLINE_COLOR,
                material=MATERIAL,
                side="back",
                position=position,
                cast_shadow=False,
                receive_shadow=False,
            ),
        )
        self._put(
            f"{key}/marker",
            self.scene.add_icosphere(
                f"/{name}", material=MATERIAL, radius=radius, color=color, position=position
            ),
        )

    def _label(self, key: str, name: str, text: str, anchor: np.ndarray, at: np.ndarray) -> None:
        """A label at ``at`` joined to what it names (``anchor``) by a thin leader line."""
        self._put(
            f"{key}/leader",
            self.scene.add_line_segments(
                f"/{name}_leader",
                points=np.array([[anchor, at]], np.float32),
                colors=(60, 60, 60),
                thickness=1.0,
                thickness_units="screen",
            ),
        )
        self._put(
            f"{key}/label",
            self.scene.add_label(
                f"/{name}_label",
                text,
                position=tuple(float(v) for v in at),
                anchor="center-center",
                font_screen_scale=0.8,
            ),
        )
        self.drawn[f"{key}/label"] = np.asarray(at, float).copy()

    def landmarks(
        self,
        points: dict[str, np.ndarray | None],
        active: str | None,
        notes: dict[str, str] | None = None,
    ) -> None:
        """A marker and a label for each landmark set; the active one is ringed.  ``notes``
        (optional) adds to a landmark's label (e.g. `` (proposed)``).  The labels are spread
        in the view's plane so that none covers another (:func:`place_labels`)."""
        self.remove("landmark/")
        names = [n for n in LANDMARK_NAMES if points.get(n) is not None]
        self._label_spots: list = []
        spots = (
            place_labels(
                np.stack([points[n] for n in names]),
                self.view_axes,
                LABEL_OFFSET * self.r,
                self._label_spots,
            )
            if names
            else []
        )
        for name, spot in zip(names, spots):
            p = np.asarray(points[name], float)
            key = f"landmark/{name}"
            self._marker(key, f"landmarks/{name}", p, LANDMARK_COLORS[name], self.r)
            self._label(
                key,
                f"landmarks/{name}",
                LANDMARK_LABELS[name] + (notes or {}).get(name, ""),
                p,
                spot,
            )
            self.drawn[f"{key}/point"] = p.copy()
        self.remove("active")
        if active is not None and points.get(active) is not None:
            self._put(
                "active",
                self.scene.add_icosphere(
                    "/landmarks/active",
                    material=MATERIAL,
                    radius=2.2 * self.r,
                    color=LANDMARK_COLORS[active],
                    opacity=0.35,
                    position=tuple(float(v) for v in points[active]),
                ),
            )

    def handle_for(
        self, name: str, point: np.ndarray, on_release: Any, on_grab: Any = None
    ) -> None:
        """A drag handle (translation only) on landmark ``name``: ``on_grab(client_id)`` when
        the surgeon takes hold of it, ``on_release(client_id, position)`` with the scene
        position (3,) where they let go."""
        self.remove("gizmo")
        handle = self.scene.add_transform_controls(
            "/gizmo",
            scale=12 * self.r,
            disable_rotations=True,
            depth_test=False,
            position=tuple(float(v) for v in point),
        )

        def changed(event: Any) -> None:
            phase = getattr(event, "phase", "end")
            if phase == "start" and on_grab is not None:
                on_grab(event.client_id)
            elif phase == "end":
                on_release(event.client_id, np.asarray(event.target.position, float))

        handle.on_update(changed)
        self._put("gizmo", handle)

    def features(self, landmarks: np.ndarray, attribution: Any | None = None) -> None:
        """The seven feature vectors as arrows, thicker where they mattered more, each with a
        short label (``f6 · 8 mm``) placed clear of the landmarks' labels."""
        self.remove("feature")
        arrows = feature_arrows(landmarks, attribution)
        taken = list(getattr(self, "_label_spots", []))
        # Each label starts at 60 % along its arrow (f1..f4 share their base) and moves clear.
        anchors = np.stack([a.start + 0.6 * (a.end - a.start) for a in arrows])
        spots = place_labels(anchors, self.view_axes, 0.6 * LABEL_OFFSET * self.r, taken)
        for arrow, anchor, spot in zip(arrows, anchors, spots):
            weight = 1.0 if arrow.share is None else 0.6 + 3.0 * arrow.share
            color = FEATURE_COLORS[arrow.index]
            self._put(
                f"feature/{arrow.index}",
                self.scene.add_arrows(
                    f"/features/f{arrow.index + 1}",
                    points=np.stack([arrow.start, arrow.end])[None].astype(np.float32),
                    colors=color,
                    shaft_radius=0.45 * self.r * weight,
                    head_radius=1.1 * self.r * weight,
                    head_length=1.6 * self.r,
                ),
            )
            self._label(
                f"feature/{arrow.index}", f"features/f{arrow.index + 1}", arrow.label, anchor, spot
            )
            self.drawn[f"feature/{arrow.index}"] = np.stack([arrow.start, arrow.end])

    def prediction(
        self,
        mean: np.ndarray,
        cov: np.ndarray,
        endpoint: np.ndarray,
        region_radius: float,
        robot_path: np.ndarray | None,
    ) -> None:
        """The predicted mean trajectory, its band, the endpoint with its calibrated region,
        and (live) the path the robot will follow from its grasper."""
        self.remove("prediction")
        mean = np.asarray(mean, float)
        self._polyline("prediction/mean", mean, TRAJECTORY_COLOR, 3.0)
        vertices, faces = band_mesh(mean, cov, max_radius=MAX_BAND_RADIUS)
        self._put(
            "prediction/band",
            self.scene.add_mesh_simple(
                "/prediction/band",
                material=MATERIAL,
                vertices=vertices.astype(np.float32),
                faces=faces,
                color=BAND_COLOR,
                opacity=0.3,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
            ),
        )
        self.drawn["prediction/band"] = vertices
        self._put(
            "prediction/endpoint",
            self.scene.add_icosphere(
                "/prediction/endpoint",
                material=MATERIAL,
                radius=1.2 * self.r,
                color=TRAJECTORY_COLOR,
                position=tuple(float(v) for v in endpoint),
            ),
        )
        self._put(
            "prediction/region",
            self.scene.add_icosphere(
                "/prediction/region",
                material=MATERIAL,
                radius=min(max(float(region_radius), self.r), MAX_BAND_RADIUS),
                color=BAND_COLOR,
                subdivisions=1,
                wireframe=True,
                opacity=0.35,
                position=tuple(float(v) for v in endpoint),
                cast_shadow=False,
                receive_shadow=False,
            ),
        )
        self._put(
            "prediction/endpoint/label",
            self.scene.add_label(
                "/prediction/endpoint/label",
                "predicted endpoint",
                position=(0.0, 0.0, 2.0 * self.r),  # relative to the endpoint marker
                anchor="bottom-center",
                font_screen_scale=0.8,
            ),
        )
        self.drawn["prediction/endpoint"] = np.asarray(endpoint, float).copy()
        if robot_path is not None:
            self._polyline("prediction/robot", robot_path, ROBOT_PATH_COLOR, 1.5)

    def demonstrated(self, positions: np.ndarray) -> None:
        """A recorded scene's demonstrated retraction (for comparison)."""
        self._polyline("demonstrated", positions, (120, 120, 120), 2.0)

    def trajectory_points(self) -> np.ndarray | None:
        """The mean trajectory (T, 3) as sent to the browser (from the scene node itself)."""
        handle = self.handles.get("prediction/mean")
        if handle is None:
            return None
        return segments_polyline(np.asarray(handle.points, float))

    # -- the robot in motion -------------------------------------------------------------------

    def motion(
        self,
        grasper: np.ndarray,
        executed: np.ndarray,
        membrane: tuple[np.ndarray, np.ndarray] | None,
    ) -> None:
        """The grasper (3,), the path it has travelled (K, 3) and the gallbladder's surface
        (vertices, triangles) as they are now."""
        self._put(
            "motion/grasper",
            self.scene.add_icosphere(
                "/motion/grasper",
                material=MATERIAL,
                radius=1.3 * self.r,
                color=EXECUTED_COLOR,
                position=tuple(float(v) for v in grasper),
            ),
        )
        if len(executed) >= 2:
            self._polyline("motion/path", executed, EXECUTED_COLOR, 3.0)
        if membrane is not None:
            vertices, faces = membrane
            self._put(
                "motion/membrane",
                self.scene.add_mesh_simple(
                    "/motion/membrane",
                    material=MATERIAL,
                    vertices=np.asarray(vertices, np.float32),
                    faces=np.asarray(faces, np.int32),
                    color=(60, 170, 80),
                    opacity=0.55,
                    side="double",
                    cast_shadow=False,
                    receive_shadow=False,
                ),
            )
