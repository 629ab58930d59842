"""A running surgical scene: the state of the tissue, the grasp, the cut, the landmarks.

:func:`build_scene` compiles the scene of :mod:`dkmp.sim.build` and returns a :class:`Scene` at
rest under gravity, grasped as its :class:`SceneSpec` says. The scene keeps its state: a
retraction, a cut at the next dissection point (:meth:`Scene.cut`, which switches off the
attachment there, under load if the tissue is pulled), a new grasp and the next retraction run
one after the other with no reset, and the landmarks (:attr:`Scene.landmarks`) are computed
from the current state: the dissection line is wherever the attachment ends now.

What an executor needs, without knowing that the scene is simulated:
:meth:`Scene.grasper_position`, :meth:`Scene.command_grasper`, :meth:`Scene.commanded_target`,
:meth:`Scene.step` and :meth:`Scene.tissue_force` (what a wrist force sensor measures).
For tests: :meth:`Scene.penetration` and :meth:`Scene.contact_count`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.sim import _mujoco
from dkmp.sim.anatomy import LINE_V_AT_END, LINE_V_AT_START, check_progress, get_anatomy
from dkmp.sim.build import (
    DEFAULT_SCENE_CONFIG,
    FLEX_RADIUS,
    Layout,
    SceneConfig,
    build_spec,
)
from dkmp.sim.camera import DEFAULT_CAMERA, CameraConfig, Frame, Renderer
from dkmp.sim.dissection import Attachment, class_of_position, point_at, polyline_arclength
from dkmp.sim.looks import APPEARANCES, Lighting
from dkmp.sim.materials import get_material
from dkmp.sim.objects import (
    ATTACH_EQ,
    GRASP_EQ,
    INSTRUMENT_BODY,
    INSTRUMENT_TIP_RADIUS,
    LINE_RADIUS,
    OBJECT_IDS,
    VERTEX_BODY,
)
from dkmp.sim.tools import SlideGrasper, Tool

__all__ = ["OBJECT_IDS", "Scene", "SceneConfig", "SceneSpec", "build_scene"]

#: Settling time (s) after the scene is built (the free wall drapes under gravity), and after a
#: new grasp.
BUILD_SETTLE_TIME = 0.8
GRASP_SETTLE_TIME = 0.15
#: Viscous damping (N s/m per axis) of the wall's vertices while relaxing (:meth:`Scene.settle`):
#: a vertex then falls at about 5 cm/s.
RELAX_DAMPING = 0.05
#: Physics steps per command update in :meth:`Scene.move_grasper`.
MOVE_STEPS = 4
#: Default lateral half-width (m) of the attachment released by one cut.
CUT_HALF_WIDTH = 0.006


@dataclass(frozen=True)
class SceneSpec:
    """What makes a scene at build time: specimen, dissection progress, grasp, next point.

    Attributes
    ----------
    scenario : str
        ``phantom`` or ``ex-vivo``.
    specimen : str
        A specimen of the scenario (see :data:`dkmp.sim.anatomy.SPECIMENS`).
    progress : float
        Dissection progress in [0, 1] (0 fully attached, 1 nearly separated) of the straight
        dissection line the scene starts with (snapped to a grid row).
    grasp_u : float
        Across-coordinate of the grasp, in [-1, 1] (snapped to an interior grid column).
    grasp_fraction : float
        Where on the free flap the grasp is, from the neck (0) to the line (1); snapped to a
        row at least two rows caudal of the line (so the whole jaw holds free tissue).
    next_u : float
        Position of the next dissection point along the line, in [-1, 1] (left end to right
        end; by arc length).
    offset : tuple of 2 float
        Shift (x, y, m) of the specimen on the table.
    """

    scenario: str
    specimen: str
    progress: float
    grasp_u: float = 0.0
    grasp_fraction: float = 0.6
    next_u: float = 0.0
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        check_progress(self.progress)
        for name in ("grasp_u", "next_u"):
            value = getattr(self, name)
            if not -1.0 <= value <= 1.0:
                raise InputError(f"{name}: expected a value in [-1, 1], got {value}")
        if not 0.0 <= self.grasp_fraction <= 1.0:
            raise InputError(
                f"grasp_fraction: expected a value in [0, 1], got {self.grasp_fraction}"
            )


@dataclass
class _Snapshot:
    time: float
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    mocap_pos: np.ndarray
    eq_active: np.ndarray
    eq_data: np.ndarray
    warmstart: np.ndarray
    attachment: Attachment
    jaw: list[int]
    next_s: float


def progress_of_row(row: float, n_rows: int) -> float:
    """Dissection progress of a boundary at grid ``row`` (fractional rows allowed)."""
    v = row / (n_rows - 1)
    return float((v - LINE_V_AT_START) / (LINE_V_AT_END - LINE_V_AT_START))


def row_of_progress(progress: float, n_rows: int) -> int:
    """The grid row nearest to the straight line of ``progress``."""
    v = LINE_V_AT_START + (LINE_V_AT_END - LINE_V_AT_START) * check_progress(progress)
    return int(round(v * (n_rows - 1)))


@dataclass(eq=False)
class Scene:
    """A compiled scene and its state. Build with :func:`build_scene`.

    Attributes
    ----------
    spec : SceneSpec
    layout : Layout
        Geometry the scene was built from (anatomy, material, looks, grid).
    config : SceneConfig
    camera : CameraConfig
    model, data : mujoco.MjModel, mujoco.MjData
    tool : Tool
    attachment : Attachment
        Which wall vertices are attached now.
    """

    spec: SceneSpec
    layout: Layout
    config: SceneConfig
    camera: CameraConfig
    model: object
    data: object
    tool: Tool
    attachment: Attachment
    _attach_eq: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    _grasp_eq: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    _vertex_body: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    _vertex_dofs: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    _band_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    _seg_table: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    _organ_geom: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    _jaw: list[int] = field(default_factory=list)
    _next_s: float = 0.5
    _initial: _Snapshot | None = None
    _renderer: Renderer | None = None

    # -- what an executor sees -----------------------------------------------------------------

    @property
    def time(self) -> float:
        """Simulation time in seconds."""
        return float(self.data.time)

    @property
    def anatomy(self):
        return self.layout.anatomy

    @property
    def material(self):
        return self.layout.material

    def grasper_position(self) -> np.ndarray:
        """Current tool-tip position in the world frame, shape (3,)."""
        return self.tool.position(self.data)

    def command_grasper(self, target: np.ndarray) -> None:
        """Set the tool tip's target position (world frame, shape (3,))."""
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.isfinite(target).all():
            raise InputError(f"target: expected 3 finite coordinates, got {target!r}")
        self.tool.command(self.data, target)

    def commanded_target(self) -> np.ndarray:
        """The tool tip's current target, shape (3,)."""
        return self.tool.target(self.data)

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps (through the tool when it has a controller of its
        own to run between steps, like a robot arm's)."""
        advance = getattr(self.tool, "advance", None)
        if advance is not None:
            advance(self.model, self.data, int(n))
            return
        mujoco = _mujoco.load()
        mujoco.mj_step(self.model, self.data, nstep=int(n))

    def settle(self, seconds: float, relax: bool = False) -> None:
        """Advance the physics by ``seconds`` with the current commands.

        With ``relax`` the wall moves through a much more viscous medium meanwhile (a
        quasi-static relaxation, used when the scene is built and after the jaws open), so that
        a wall dropping onto the liver comes to rest without bouncing or sinking into it. The
        damping acts inside the integrator, where the contacts see it.
        """
        n = max(1, int(round(seconds / self.config.timestep)))
        with self._relaxing(relax):
            self.step(n)

    @contextlib.contextmanager
    def _relaxing(self, on: bool) -> Iterator[None]:
        if not on:
            yield
            return
        dofs = self._vertex_dofs
        saved = self.model.dof_damping[dofs].copy()
        self.model.dof_damping[dofs] = RELAX_DAMPING
        try:
            yield
        finally:
            self.model.dof_damping[dofs] = saved

    def move_grasper(self, target: np.ndarray, seconds: float, relax: bool = False) -> None:
        """Move the tool tip in a straight line to ``target`` over ``seconds``.

        With ``relax`` the wall is relaxed on the way (see :meth:`settle`): for easing the
        tissue back between two retractions, where the path itself is not recorded.
        """
        target = np.asarray(target, dtype=float)
        start = self.commanded_target()
        n = max(1, int(round(seconds / self.config.timestep / MOVE_STEPS)))
        with self._relaxing(relax):
            for k in range(1, n + 1):
                self.command_grasper(start + (target - start) * k / n)
                self.step(MOVE_STEPS)

    def tissue_force(self) -> np.ndarray:
        """Force (N, world frame, shape (3,)) that tissue and contacts exert on the tool tip.

        This is what a wrist force sensor between the arm and the grasper reports (the tip is
        massless and gravity compensated); it points from the grasper towards what holds the
        tissue back, and its norm is the retraction tension compared with the force limit.
        """
        return self.tool.wrist_force(self.data)

    # -- contact measurements ------------------------------------------------------------------

    def penetration(self) -> float:
        """Deepest penetration (m, >= 0) of the wall or the tool into the liver or the tray."""
        n = self.data.ncon
        if n == 0:
            return 0.0
        contact = self.data.contact
        g1, g2 = contact.geom1[:n], contact.geom2[:n]
        organ = self._organ_geom[g1] | self._organ_geom[g2]
        if not organ.any():
            return 0.0
        return float(max(0.0, -contact.dist[:n][organ].min()))

    def self_overlap(self) -> float:
        """Deepest overlap (m, >= 0) of two wall vertices' spheres (the wall folding on itself)."""
        n = self.data.ncon
        if n == 0:
            return 0.0
        contact = self.data.contact
        g1, g2 = contact.geom1[:n], contact.geom2[:n]
        both = ~(self._organ_geom[g1] | self._organ_geom[g2])
        if not both.any():
            return 0.0
        return float(max(0.0, -contact.dist[:n][both].min()))

    def contact_count(self, organ_only: bool = False) -> int:
        """Number of active contacts (with ``organ_only``: those with the liver or the tray)."""
        n = self.data.ncon
        if not organ_only or n == 0:
            return int(n)
        g1, g2 = self.data.contact.geom1[:n], self.data.contact.geom2[:n]
        return int((self._organ_geom[g1] | self._organ_geom[g2]).sum())

    def attachment_forces(self) -> np.ndarray:
        """Force (N) each wall vertex's attachment to the liver bed carries now, shape (V, 3).

        The constraint forces of the last physics step (the connective tissue's tension at that
        vertex); zero rows for vertices that are not attached (cut, or never attached).  Only
        read, never changes the simulation.
        """
        mujoco = _mujoco.load()
        d = self.data
        out = np.zeros((len(self._attach_eq), 3))
        n = d.nefc
        if n == 0:
            return out
        rows = np.flatnonzero(d.efc_type[:n] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        lookup = np.full(self.model.neq, -1, dtype=int)
        lookup[self._attach_eq] = np.arange(len(self._attach_eq))
        vertex = lookup[d.efc_id[rows]]
        rows, vertex = rows[vertex >= 0], vertex[vertex >= 0]
        # A connect constraint is three consecutive rows (x, y, z).
        out[vertex[::3]] = d.efc_force[rows].reshape(-1, 3)
        return out

    # -- the wall ------------------------------------------------------------------------------

    def vertex_positions(self) -> np.ndarray:
        """Current wall vertex positions, shape (V, 3)."""
        return self.data.xpos[self._vertex_body].copy()

    def free_vertices(self) -> np.ndarray:
        """Indices of the wall vertices not attached to the liver bed."""
        return np.flatnonzero(~self.attachment.attached())

    # -- grasp ---------------------------------------------------------------------------------

    @property
    def jaw(self) -> list[int]:
        """Vertices held by the grasp (empty when not grasping); the first is the centre."""
        return list(self._jaw)

    @property
    def grasp_vertex(self) -> int:
        """The vertex at the centre of the grasp (-1 when not grasping)."""
        return self._jaw[0] if self._jaw else -1

    def grasp_vertex_for(self, grasp_u: float, grasp_fraction: float) -> int:
        """The free vertex nearest to ``(grasp_u, fraction of the flap)`` with a free jaw."""
        n_cols = self.layout.n_cols
        col = int(np.clip(round((grasp_u + 1) / 2 * (n_cols - 1)), 1, n_cols - 2))
        line_row = int(self.attachment.boundary[col])
        top = line_row - 2  # the jaw's cranial vertex must stay free
        if top < 1:
            raise InputError(
                f"grasp: the free flap in column {col} is too short to grasp (line at row "
                f"{line_row})"
            )
        row = int(np.clip(round(grasp_fraction * line_row), 1, top))
        return row * n_cols + col

    def grasp(self, vertex: int) -> None:
        """Move the (free) tool to ``vertex`` and grasp it there, with its jaw neighbours.

        The grasp constraints' anchors are set to the current pose, so the grasp holds the
        tissue as it lies.
        """
        n_cols, n_rows = self.layout.n_cols, self.layout.n_rows
        if self._jaw:
            raise InputError("grasp: the tool already holds the tissue; release() first")
        attached = self.attachment.attached()
        r, c = divmod(int(vertex), n_cols)
        if not (0 <= r < n_rows and 0 <= c < n_cols) or attached[vertex]:
            raise InputError(f"vertex: expected a free wall vertex, got {vertex}")
        jaw = [int(vertex)]
        if self.config.jaw_neighbours:
            for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0)):
                rr, cc = r + dr, c + dc
                if 0 <= rr < n_rows and 0 <= cc < n_cols and not attached[rr * n_cols + cc]:
                    jaw.append(rr * n_cols + cc)
        mujoco = _mujoco.load()
        positions = self.vertex_positions()
        self.tool.move_to(self.model, self.data, positions[vertex])
        mujoco.mj_forward(self.model, self.data)
        tip_id = self.model.body(self.tool.tip_body).id
        tip_pos = self.data.xpos[tip_id]
        tip_rot = self.data.xmat[tip_id].reshape(3, 3)
        for j in jaw:
            eq = self._grasp_eq[j]
            # Anchor on the tip (its frame) where the vertex is now; on the vertex its origin.
            self.model.eq_data[eq, 0:3] = _exact.matvec(tip_rot.T, positions[j] - tip_pos)
            self.model.eq_data[eq, 3:6] = 0.0
            self.data.eq_active[eq] = 1
        self._jaw = jaw

    def release(self) -> None:
        """Open the jaws (switch the grasp constraints off)."""
        for j in self._jaw:
            self.data.eq_active[self._grasp_eq[j]] = 0
        self._jaw = []

    # -- dissection ----------------------------------------------------------------------------

    def dissection_line(self) -> np.ndarray:
        """Current dissection line, left end to right end, shape (n_cols, 3).

        The boundary vertex of each column where the attachment now ends (their current
        positions, so a line pulled by the retraction moves with the tissue).
        """
        return self.vertex_positions()[self.attachment.line_vertices()]

    @property
    def line_points(self) -> np.ndarray:
        """Alias of :meth:`dissection_line` (shape (n_cols, 3))."""
        return self.dissection_line()

    @property
    def next_s(self) -> float:
        """Position of the next dissection point along the line (arc length, 0 left, 1 right)."""
        return self._next_s

    def set_next_point(self, s: float) -> None:
        """Put the surgeon's instrument at position ``s`` in [0, 1] along the current line."""
        if not 0.0 <= s <= 1.0:
            raise InputError(f"s: expected a position along the line in [0, 1], got {s}")
        self._next_s = float(s)
        self._place_instrument()

    def next_point(self) -> np.ndarray:
        """The next dissection point on the current line, shape (3,)."""
        return point_at(self.dissection_line(), self._next_s)

    def next_class(self) -> str:
        """Class of the next dissection point by its position along the line (thirds)."""
        return class_of_position(self._next_s)

    def progress(self) -> float:
        """Dissection progress in [0, 1] from the current attachment (mean over columns)."""
        return float(
            np.clip(progress_of_row(self.attachment.boundary.mean(), self.layout.n_rows), 0, 1)
        )

    def cut(self, s: float | None = None, half_width: float = CUT_HALF_WIDTH) -> np.ndarray:
        """Cut the attachment around the point at ``s`` along the line (default: the next one).

        Releases, in every column whose line vertex lies within ``half_width`` (lateral distance
        along the line) of the cut point, the attachment of that vertex (at least the nearest
        column's), at once and under whatever load the tissue carries. The tissue keeps its
        state; the dissection line advances one row there.

        Returns
        -------
        ndarray of int
            The released vertices.
        """
        s = self._next_s if s is None else float(s)
        if not half_width >= 0:
            raise InputError(f"half_width: expected >= 0 m, got {half_width}")
        line = self.dissection_line()
        arc = polyline_arclength(line)
        length = float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
        dist = np.abs(arc - s) * length
        cols = np.flatnonzero(dist <= half_width)
        if cols.size == 0:
            cols = np.array([int(np.argmin(dist))])
        released = self.attachment.cut_columns(cols)
        for j in released:
            self.data.eq_active[self._attach_eq[j]] = 0
        self._place_instrument()
        return released

    def release_attachment(self) -> None:
        """Switch off every attachment constraint (the gallbladder fully separated)."""
        self.data.eq_active[self._attach_eq] = 0
        self.attachment.boundary[:] = self.layout.n_rows

    # -- landmarks -----------------------------------------------------------------------------

    @property
    def landmarks(self) -> np.ndarray:
        """Exact landmarks ``start, left, right, next, grasp`` from the current state, (5, 3).

        ``start`` is the lowest point of the liver bed (the neck end of the fossa); ``left`` and
        ``right`` the ends of the current dissection line; ``next`` the centre of the
        instrument's tip resting on the next dissection point; ``grasp`` the tool tip.
        """
        line = self.dissection_line()
        nxt = point_at(line, self._next_s) + np.array([0, 0, INSTRUMENT_TIP_RADIUS + FLEX_RADIUS])
        return np.stack(
            [self.layout.anatomy.start_point(), line[0], line[-1], nxt, self.grasper_position()]
        )

    @property
    def grasp_point(self) -> np.ndarray:
        """Current tool-tip position (the grasping point when grasping), shape (3,)."""
        return self.grasper_position()

    # -- visuals -------------------------------------------------------------------------------

    def set_lighting(self, lighting: Lighting) -> None:
        """Point the key light and set its strength and the ambient level."""
        key = self.model.light("key").id
        self.model.light_dir[key] = lighting.direction
        self.model.light_diffuse[key] = lighting.key
        self.model.vis.headlight.ambient[:] = lighting.ambient

    def _place_instrument(self) -> None:
        mocap = self.model.body_mocapid[self.model.body(INSTRUMENT_BODY).id]
        self.data.mocap_pos[mocap] = self.landmarks[3]

    def update_visuals(self) -> None:
        """Move the dissection-line band and the instrument to the current state."""
        mujoco = _mujoco.load()
        mujoco.mj_forward(self.model, self.data)
        line = self.dissection_line() + np.array([0.0, 0.0, FLEX_RADIUS + 0.5 * LINE_RADIUS])
        for k, gid in enumerate(self._band_geoms):
            a, b = line[k], line[k + 1]
            seg = b - a
            length = _exact.norm(seg)
            self.model.geom_pos[gid] = (a + b) / 2
            half = max(length / 2, 1e-4)
            self.model.geom_size[gid, 1] = half
            # Keep the bounding volumes in step (the renderer culls with them).
            self.model.geom_rbound[gid] = half + LINE_RADIUS
            self.model.geom_aabb[gid, 3:] = (LINE_RADIUS, LINE_RADIUS, half + LINE_RADIUS)
            quat = np.zeros(4)
            mujoco.mju_quatZ2Vec(quat, seg / max(length, 1e-12))
            self.model.geom_quat[gid] = quat
        self._place_instrument()
        mujoco.mj_forward(self.model, self.data)

    def render(self) -> Frame:
        """Render the camera's view of the current state."""
        self.update_visuals()
        if self._renderer is None:
            self._renderer = Renderer(self.model, self.camera)
        return self._renderer.render(self.model, self.data, self._seg_table)

    def close(self) -> None:
        """Free the renderer's OpenGL context (the scene stays usable)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- state ---------------------------------------------------------------------------------

    def snapshot(self) -> _Snapshot:
        """Everything needed to come back to this moment (:meth:`restore`)."""
        d = self.data
        return _Snapshot(
            time=float(d.time),
            qpos=d.qpos.copy(),
            qvel=d.qvel.copy(),
            ctrl=d.ctrl.copy(),
            mocap_pos=d.mocap_pos.copy(),
            eq_active=d.eq_active.copy(),
            eq_data=self.model.eq_data.copy(),
            warmstart=d.qacc_warmstart.copy(),
            attachment=self.attachment.copy(),
            jaw=list(self._jaw),
            next_s=self._next_s,
        )

    def restore(self, snap: _Snapshot) -> None:
        """Go back to a :meth:`snapshot` (a discarded demonstration is redone from there)."""
        mujoco = _mujoco.load()
        d = self.data
        d.time = snap.time
        d.qpos[:] = snap.qpos
        d.qvel[:] = snap.qvel
        d.ctrl[:] = snap.ctrl
        d.mocap_pos[:] = snap.mocap_pos
        d.eq_active[:] = snap.eq_active
        d.qacc_warmstart[:] = snap.warmstart
        self.model.eq_data[:] = snap.eq_data
        self.attachment = snap.attachment.copy()
        self._jaw = list(snap.jaw)
        self._next_s = snap.next_s
        mujoco.mj_forward(self.model, self.data)
        sync = getattr(self.tool, "sync", None)
        if sync is not None:  # a tool with a controller holds where it now is
            sync(self.model, self.data)

    def reset(self) -> None:
        """Back to the state right after :func:`build_scene`."""
        if self._initial is not None:
            self.restore(self._initial)

    def scene_model_bytes(self) -> np.ndarray:
        """The compiled model with the current state as keyframe ``retraction_start`` (MJB).

        Load it with ``mujoco.MjModel.from_binary_path`` and start from the state with
        ``mujoco.mj_resetDataKeyframe(model, data, 0)``; the attachment and the grasp are the
        model's ``eq_active0`` and ``eq_data``.

        Returns
        -------
        ndarray of uint8, shape (B,)
        """
        mujoco = _mujoco.load()
        m, d = self.model, self.data
        saved = (m.key_qpos[0].copy(), m.key_ctrl[0].copy(), m.key_mpos[0].copy())
        saved_active = m.eq_active0.copy()
        saved_time = m.key_time[0]
        try:
            m.key_qpos[0] = d.qpos
            m.key_ctrl[0] = d.ctrl
            m.key_mpos[0] = d.mocap_pos.ravel()
            m.key_time[0] = d.time
            m.eq_active0[:] = d.eq_active
            with tempfile.TemporaryDirectory() as tmp:
                path = os.path.join(tmp, "scene.mjb")
                mujoco.mj_saveModel(m, path, None)
                with open(path, "rb") as f:
                    blob = f.read()
        finally:
            m.key_qpos[0], m.key_ctrl[0], m.key_mpos[0] = saved
            m.key_time[0] = saved_time
            m.eq_active0[:] = saved_active
        return np.frombuffer(blob, dtype=np.uint8).copy()


def _segmentation_table(model: object, tool: Tool | None = None) -> np.ndarray:
    """Object id per geom, from the geom names (:data:`OBJECT_IDS`), the tool's own geoms as
    its ``segmentation_id`` says (when it has one, see :class:`dkmp.sim.tools.Tool`)."""
    mujoco = _mujoco.load()
    tool_id = getattr(tool, "segmentation_id", None)
    table = np.zeros(max(model.ngeom, 1), dtype=np.int32)
    for gid in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid) or ""
        own = tool_id(name) if tool_id is not None else None
        if own is not None:
            table[gid] = own
            continue
        base = name.rstrip("0123456789").rstrip("_")
        table[gid] = OBJECT_IDS.get(name, OBJECT_IDS.get(base, 0))
    return table


def segmentation_lookup(model: object) -> dict[int, int]:
    """Map geom id to object id of :data:`OBJECT_IDS` (by geom name)."""
    return {gid: int(oid) for gid, oid in enumerate(_segmentation_table(model))}


def build_scene(
    spec: SceneSpec,
    config: SceneConfig = DEFAULT_SCENE_CONFIG,
    camera: CameraConfig = DEFAULT_CAMERA,
    tool: Tool | None = None,
) -> Scene:
    """Compile the scene of ``spec``, let it settle under gravity, grasp, place the instrument.

    Parameters
    ----------
    spec : SceneSpec
        Scenario, specimen, dissection progress, grasp, next dissection point, placement.
    config : SceneConfig
        Grid resolution, time step, default grasper.
    camera : CameraConfig
    tool : Tool, optional
        The tool that holds the gallbladder (default :class:`dkmp.sim.tools.SlideGrasper`).

    Returns
    -------
    Scene
        At rest, grasping; :meth:`Scene.reset` comes back to this state.
    """
    mujoco = _mujoco.load()
    anatomy = get_anatomy(spec.scenario, spec.specimen).placed(spec.offset)
    material = get_material(anatomy.material)
    appearance = APPEARANCES[anatomy.name]
    tool = tool or SlideGrasper(kp=config.grasper_kp, mass=config.grasper_mass)
    row = row_of_progress(spec.progress, config.n_rows)
    last_row = row_of_progress(1.0, config.n_rows)
    mj_spec, layout = build_spec(anatomy, material, appearance, config, camera, row, tool)
    model = mj_spec.compile()
    data = mujoco.MjData(model)
    tool.bind(model)
    mujoco.mj_resetData(model, data)
    attach_eq = np.array([model.equality(f"{ATTACH_EQ}{j}").id for j in range(len(layout.rest))])
    grasp_eq = np.array([model.equality(f"{GRASP_EQ}{j}").id for j in range(len(layout.rest))])
    bodies = np.array([model.body(f"{VERTEX_BODY}{j}").id for j in range(len(layout.rest))])
    band = np.array(
        [model.geom(f"dissection_line_{k}").id for k in range(config.n_across - 1)], dtype=int
    )
    # The band moves at run time: its geoms must not inherit the world frame's orientation
    # (MuJoCo skips the geom quaternion of geoms compiled in their body's frame).
    model.geom_sameframe[band] = 0
    scene = Scene(
        spec=spec,
        layout=layout,
        config=config,
        camera=camera,
        model=model,
        data=data,
        tool=tool,
        attachment=Attachment.straight(config.n_rows, config.n_across, row, last_row),
        _attach_eq=attach_eq,
        _grasp_eq=grasp_eq,
        _vertex_body=bodies,
        _vertex_dofs=np.concatenate(
            [
                np.arange(model.body_dofadr[b], model.body_dofadr[b] + model.body_dofnum[b])
                for b in bodies
            ]
        ),
        _band_geoms=band,
        _seg_table=_segmentation_table(model, tool),
        _organ_geom=np.isin(
            np.arange(model.ngeom), [model.geom("liver_collision").id, model.geom("tray").id]
        ),
        _next_s=(spec.next_u + 1.0) / 2.0,
    )
    start = getattr(tool, "start_position", None)
    if start is not None:
        tool.move_to(model, data, start())
    mujoco.mj_forward(model, data)
    tool.command(data, tool.position(data))
    scene.settle(BUILD_SETTLE_TIME, relax=True)
    scene.grasp(scene.grasp_vertex_for(spec.grasp_u, spec.grasp_fraction))
    scene.settle(GRASP_SETTLE_TIME)
    scene.update_visuals()
    scene._initial = scene.snapshot()
    return scene
