"""The simulated surgical scene: liver bed, deformable gallbladder, grasper, instrument.

:func:`build_scene` returns a :class:`Scene` with the compiled MuJoCo model and data, the five
ground-truth landmarks, and the two things a controller needs: :meth:`Scene.command_grasper`
(a target position for the grasper tip) and :meth:`Scene.tissue_force` (what a wrist
force/torque sensor on the grasper measures). The scripted expert (:mod:`dkmp.sim.expert`) and a
robot executor pull against the same tissue model through this interface.

Model
-----
* Gallbladder: a MuJoCo 2D ``flexcomp`` (triangle membrane, ``elastic2d="stretch"``) over the
  resting upper surface of the gallbladder (:meth:`Anatomy.surface`), on a grid of
  :attr:`SceneConfig.n_across` columns and ``n_free_rows + 1 + n_attached_rows`` rows. One row
  lies exactly on the dissection line; it and every row cranial to it are *pinned* (attached to
  the liver bed); the rows caudal to it are free (separated). The material preset sets Young's
  modulus, thickness and damping.
* Liver: a height field (red-brown) with a fossa (the liver bed) under the gallbladder; the
  tray under it is a blue drape. A pale band of connective tissue marks the dissection line.
* Grasper: a body with three slide joints and three position servos; its tip body carries the
  wrist force sensor and is tied to the grasped vertex and its grid neighbours (the jaws) by
  stiff ``connect`` equalities (direct stiffness ``solref="-1e7 -1e4"``, so the measured force
  is the tissue's own). Tip marker: a cyan sphere; shaft: dark grey.
* Surgeon's instrument: a static thin rod whose magenta tip sphere touches the next dissection
  point.
* Gravity and contacts are off: the membrane keeps its resting shape until pulled, and the only
  force on the grasper is the tissue's elastic response (plus negligible inertia).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dkmp.errors import InputError
from dkmp.sim import _mujoco
from dkmp.sim.anatomy import Anatomy, check_progress, get_anatomy
from dkmp.sim.camera import DEFAULT_CAMERA, CameraConfig
from dkmp.sim.materials import Material, get_material

#: Object ids written into geom/flex names; the segmentation stores these per pixel.
OBJECT_IDS: dict[str, int] = {
    "background": 0,
    "tray": 1,
    "liver": 2,
    "gallbladder": 3,
    "dissection_line": 4,
    "grasper": 5,
    "grasper_tip": 6,
    "instrument": 7,
    "instrument_tip": 8,
}

#: Display colours (linear RGB in 0..1). Chosen to be distinct in hue so that the objects can be
#: told apart in the coloured point cloud (:mod:`dkmp.sim.recovery`); the instrument tips carry
#: coloured markers, like tracking tape on real instruments.
COLOURS: dict[str, tuple[float, float, float]] = {
    "tray": (0.16, 0.26, 0.52),
    "liver": (0.42, 0.12, 0.09),
    "gallbladder": (0.38, 0.55, 0.20),
    "dissection_line": (0.95, 0.88, 0.62),
    "grasper": (0.18, 0.18, 0.19),
    "grasper_tip": (0.10, 0.72, 0.85),
    "instrument": (0.10, 0.10, 0.11),
    "instrument_tip": (0.85, 0.20, 0.72),
}

#: Radii (m) of the grasper tip marker, the instrument tip marker, the two shafts (5 mm
#: laparoscopic instruments) and the dissection-line band.
GRASPER_TIP_RADIUS = 0.0035
INSTRUMENT_TIP_RADIUS = 0.0026
SHAFT_RADIUS = 0.0025
LINE_RADIUS = 0.0014
#: Shaft length (m) shown above each tip.
SHAFT_LENGTH = 0.12
#: Directions (from the tip) of the grasper shaft (from the patient's left) and of the
#: instrument shaft (from the right, slightly cranial); both steer clear of the camera's line
#: of sight to their own tips.
GRASPER_SHAFT_DIR = (-0.70, -0.35, 0.62)
INSTRUMENT_SHAFT_DIR = (0.70, 0.20, 0.68)
#: Number of capsules drawn along the dissection line.
LINE_SEGMENTS = 16
#: Liver height-field resolution (m per cell) and margin around the liver outline (m).
HFIELD_CELL = 0.0025
#: Depth of the height field's floor below the tray (m), hidden under the drape.
HFIELD_FLOOR = 0.012


@dataclass(frozen=True)
class SceneConfig:
    """Discretisation and controller settings of the scene.

    Attributes
    ----------
    n_across : int
        Grid columns across the gallbladder (odd, so one column is the midline).
    n_free_rows : int
        Grid rows between the neck and the dissection line (the free flap).
    n_attached_rows : int
        Grid rows cranial to the dissection line (attached, pinned).
    timestep : float
        Physics step in seconds.
    grasper_mass : float
        Moving mass of the grasper in kg.
    grasper_kp : float
        Position-servo stiffness in N/m; the tracking error is force / kp (about 1 mm at 4 N).
    jaw_neighbours : bool
        Tie the grid neighbours of the grasped vertex too (a jaw ~ two grid cells wide).
    """

    n_across: int = 9
    n_free_rows: int = 9
    n_attached_rows: int = 5
    timestep: float = 0.004
    grasper_mass: float = 0.2
    grasper_kp: float = 4000.0
    jaw_neighbours: bool = True

    def __post_init__(self) -> None:
        if self.n_across < 5 or self.n_across % 2 == 0:
            raise InputError(f"n_across: expected an odd number >= 5, got {self.n_across}")
        if self.n_free_rows < 4:
            raise InputError(f"n_free_rows: expected at least 4, got {self.n_free_rows}")
        if self.n_attached_rows < 1:
            raise InputError(f"n_attached_rows: expected at least 1, got {self.n_attached_rows}")
        if not self.timestep > 0:
            raise InputError(f"timestep: expected > 0 s, got {self.timestep}")


@dataclass(frozen=True)
class SceneSpec:
    """What makes one scene: specimen, dissection progress, grasp and next dissection point.

    Attributes
    ----------
    scenario : str
        ``phantom`` or ``ex-vivo``.
    specimen : str
        A specimen of the scenario (see :data:`dkmp.sim.anatomy.SPECIMENS`).
    progress : float
        Dissection progress in [0, 1] (0 fully attached, 1 nearly separated).
    grasp_u : float
        Across-coordinate of the grasp, in [-1, 1] (snapped to the grid).
    grasp_fraction : float
        Where on the free flap the grasp is, from the neck (0) to the line (1); snapped.
    next_u : float
        Across-coordinate of the next dissection point on the line, in [-1, 1].
    """

    scenario: str
    specimen: str
    progress: float
    grasp_u: float = 0.0
    grasp_fraction: float = 0.4
    next_u: float = 0.0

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


@dataclass(eq=False)
class Scene:
    """A compiled scene and its handles. Build with :func:`build_scene`.

    Attributes
    ----------
    spec : SceneSpec
    anatomy : Anatomy
    material : Material
    model, data : mujoco.MjModel, mujoco.MjData
    landmarks : ndarray, shape (5, 3)
        Ground truth ``start, left, right, next, grasp`` (m).
    vertices_uv : ndarray, shape (V, 2)
        Grid coordinates (u, v) of the flex vertices.
    grasp_vertex : int
        Index of the grasped flex vertex.
    line_points : ndarray, shape (LINE_SEGMENTS + 1, 3)
        Points along the dissection line, left to right.
    """

    spec: SceneSpec
    anatomy: Anatomy
    material: Material
    config: SceneConfig
    model: object
    data: object
    landmarks: np.ndarray
    vertices_uv: np.ndarray
    grasp_vertex: int
    line_points: np.ndarray
    _ids: dict[str, int] = field(default_factory=dict)

    @property
    def time(self) -> float:
        """Simulation time in seconds."""
        return float(self.data.time)

    @property
    def grasp_point(self) -> np.ndarray:
        """The grasping point at rest, shape (3,)."""
        return self.landmarks[4].copy()

    def grasper_position(self) -> np.ndarray:
        """Current grasper-tip position in the world frame, shape (3,)."""
        return self.data.xpos[self._ids["tip_body"]].copy()

    def command_grasper(self, target: np.ndarray) -> None:
        """Set the position-servo target of the grasper tip (world frame, shape (3,))."""
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.isfinite(target).all():
            raise InputError(f"target: expected 3 finite coordinates, got {target!r}")
        self.data.ctrl[:3] = target - self.grasp_point

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps."""
        mujoco = _mujoco.load()
        mujoco.mj_step(self.model, self.data, nstep=int(n))

    def tissue_force(self) -> np.ndarray:
        """Force (N, world frame, shape (3,)) that the tissue exerts on the grasper tip.

        This is what a wrist force sensor between the arm and the grasper reports (the tip's
        inertia is negligible at the speeds used); it points from the grasper towards the
        attachment, and its norm is the retraction tension compared with the force limit.
        """
        adr = self.model.sensor_adr[self._ids["wrist_sensor"]]
        # The sensor gives the force of the parent (carriage) on the tip, in the site frame,
        # which is world-aligned; in equilibrium the tissue's force is its opposite.
        return -self.data.sensordata[adr : adr + 3].copy()

    def vertex_positions(self) -> np.ndarray:
        """Current flex vertex positions, shape (V, 3)."""
        adr = self.model.flex_vertadr[0]
        return self.data.flexvert_xpos[adr : adr + self.model.flex_vertnum[0]].copy()

    def reset(self) -> None:
        """Back to the resting pose at time 0."""
        mujoco = _mujoco.load()
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)


# ---------------------------------------------------------------------------------------------


def _grid(anatomy: Anatomy, line_v: float, cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Grid (u, v) of the flex: free rows first (not pinned), then the line and attached rows.

    Returns ``uv`` of shape (V, 2) and the row ``v`` values of shape (R,).
    """
    free_rows = line_v * np.arange(cfg.n_free_rows) / cfg.n_free_rows
    attached = line_v + (1.0 - line_v) * np.arange(cfg.n_attached_rows + 1) / cfg.n_attached_rows
    rows = np.concatenate([free_rows, attached])
    cols = np.linspace(-1.0, 1.0, cfg.n_across)
    vv, uu = np.meshgrid(rows, cols, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=1), rows


def _triangles(n_rows: int, n_cols: int) -> np.ndarray:
    """Two triangles per grid cell, shape (2 (R-1)(C-1), 3), consistently oriented."""
    tris = []
    for r in range(n_rows - 1):
        for c in range(n_cols - 1):
            a = r * n_cols + c
            b, d = a + 1, a + n_cols
            tris += [(a, b, d + 1), (a, d + 1, d)]
    return np.asarray(tris, dtype=int)


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.6g}" for v in np.ravel(values))


def _unit(v: tuple[float, float, float]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)


def _rgba(name: str) -> str:
    return _fmt(np.append(COLOURS[name], 1.0))


def _capsule(name: str, a: np.ndarray, b: np.ndarray, radius: float, colour: str) -> str:
    return (
        f'<geom name="{name}" type="capsule" fromto="{_fmt(a)} {_fmt(b)}" size="{radius}" '
        f'rgba="{_rgba(colour)}"/>'
    )


def _hfield(anatomy: Anatomy) -> tuple[np.ndarray, tuple[float, float, float, float], np.ndarray]:
    """Liver height field: normalised data (nrow, ncol), MuJoCo size, geom position (3,)."""
    cx, cy, tray = anatomy.liver_center
    rx, ry, _ = anatomy.liver_radii
    half_x, half_y = rx + 0.01, ry + 0.01
    ncol = int(round(2 * half_x / HFIELD_CELL)) + 1
    nrow = int(round(2 * half_y / HFIELD_CELL)) + 1
    xs = np.linspace(cx - half_x, cx + half_x, ncol)
    ys = np.linspace(cy - half_y, cy + half_y, nrow)
    xx, yy = np.meshgrid(xs, ys)
    floor = tray - HFIELD_FLOOR
    height = np.clip(anatomy.liver_height(xx, yy) - floor, 0.0, None)
    top = float(height.max())
    return height / top, (half_x, half_y, top, 0.002), np.array([cx, cy, floor])


def scene_xml(
    spec: SceneSpec, cfg: SceneConfig = SceneConfig(), camera: CameraConfig = DEFAULT_CAMERA
) -> tuple[str, dict]:
    """MJCF text of the scene and the geometry it was made from (see :func:`build_scene`)."""
    anatomy = get_anatomy(spec.scenario, spec.specimen)
    material = get_material(anatomy.material)
    line_v = anatomy.line_v(spec.progress)
    uv, rows = _grid(anatomy, line_v, cfg)
    pts = anatomy.surface(uv[:, 0], uv[:, 1])
    n_cols = cfg.n_across
    n_free = cfg.n_free_rows * n_cols
    tris = _triangles(len(rows), n_cols)

    # Grasp: the free vertex nearest to the requested (u, fraction of the flap), away from the
    # grid's edge so that its four neighbours exist and are free.
    row = int(np.clip(round(spec.grasp_fraction * cfg.n_free_rows), 1, cfg.n_free_rows - 2))
    col = int(np.clip(round((spec.grasp_u + 1) / 2 * (n_cols - 1)), 1, n_cols - 2))
    grasp_vertex = row * n_cols + col
    grasp = pts[grasp_vertex]
    jaw = [grasp_vertex]
    if cfg.jaw_neighbours:
        jaw += [grasp_vertex - 1, grasp_vertex + 1, grasp_vertex - n_cols, grasp_vertex + n_cols]

    line_u = np.linspace(-1.0, 1.0, LINE_SEGMENTS + 1)
    line_pts = anatomy.surface(line_u, np.full_like(line_u, line_v))
    surface_next = anatomy.surface(np.array(spec.next_u), np.array(line_v))
    next_tip = surface_next + np.array([0.0, 0.0, INSTRUMENT_TIP_RADIUS])
    landmarks = np.stack([anatomy.start_point(), line_pts[0], line_pts[-1], next_tip, grasp.copy()])

    hdata, hsize, hpos = _hfield(anatomy)
    cx, cy, tray = anatomy.liver_center
    m = cfg.grasper_mass
    kv = 2.0 * np.sqrt(cfg.grasper_kp * m)  # critically damped servo
    gdir = _unit(GRASPER_SHAFT_DIR)
    idir = _unit(INSTRUMENT_SHAFT_DIR)
    band = "\n".join(
        _capsule(
            f"dissection_line_{k}", line_pts[k], line_pts[k + 1], LINE_RADIUS, "dissection_line"
        )
        for k in range(LINE_SEGMENTS)
    )
    eqs = "\n".join(
        f'<connect body1="grasper_tip" body2="gb_{j}" anchor="{_fmt(pts[j] - grasp)}" '
        f'solref="-1e7 -1e4"/>'
        for j in jaw
    )
    pinned = " ".join(str(j) for j in range(n_free, len(pts)))
    xml = f"""
<mujoco model="gallbladder-{spec.scenario}-{spec.specimen}">
  <compiler autolimits="true"/>
  <option timestep="{cfg.timestep}" integrator="discrete" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <visual>
    <headlight ambient="0.12 0.12 0.12" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.01" zfar="5"/>
  </visual>
  <asset>
    <hfield name="liver" nrow="{hdata.shape[0]}" ncol="{hdata.shape[1]}" size="{_fmt(hsize)}"/>
  </asset>
  <worldbody>
    {camera.mjcf()}
    <light name="key" directional="true" pos="0 0 1" dir="0.35 0.45 -0.8" castshadow="false"
           diffuse="0.65 0.65 0.65" specular="0 0 0"/>
    <geom name="tray" type="box" pos="{cx} {cy} {tray - 0.005}" size="0.3 0.25 0.005"
          rgba="{_rgba("tray")}"/>
    <geom name="liver" type="hfield" hfield="liver" pos="{_fmt(hpos)}" rgba="{_rgba("liver")}"/>
    {band}
    <body name="instrument" pos="{_fmt(next_tip)}">
      <geom name="instrument_tip" type="sphere" size="{INSTRUMENT_TIP_RADIUS}"
            rgba="{_rgba("instrument_tip")}"/>
      {
        _capsule(
            "instrument",
            idir * INSTRUMENT_TIP_RADIUS * 1.5,
            idir * SHAFT_LENGTH,
            SHAFT_RADIUS * 0.7,
            "instrument",
        )
    }
    </body>
    <body name="grasper" pos="{_fmt(grasp)}">
      <joint name="grasper_x" type="slide" axis="1 0 0"/>
      <joint name="grasper_y" type="slide" axis="0 1 0"/>
      <joint name="grasper_z" type="slide" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{m}" diaginertia="1e-5 1e-5 1e-5"/>
      <body name="grasper_tip">
        <inertial pos="0 0 0" mass="1e-4" diaginertia="1e-9 1e-9 1e-9"/>
        <site name="wrist" size="0.001"/>
        <geom name="grasper_tip" type="sphere" size="{GRASPER_TIP_RADIUS}"
              rgba="{_rgba("grasper_tip")}"/>
        {
        _capsule(
            "grasper", gdir * GRASPER_TIP_RADIUS * 1.2, gdir * SHAFT_LENGTH, SHAFT_RADIUS, "grasper"
        )
    }
      </body>
    </body>
    <flexcomp name="gb" type="direct" dim="2" dof="full" radius="0.0005"
              mass="{material.mass}" rgba="{_rgba("gallbladder")}"
              point="{_fmt(pts)}" element="{_fmt(tris)}">
      <elasticity young="{material.young}" poisson="{material.poisson}"
                  thickness="{material.thickness}" damping="{material.damping}"
                  elastic2d="stretch"/>
      <contact contype="0" conaffinity="0"/>
      <pin id="{pinned}"/>
    </flexcomp>
  </worldbody>
  <equality>
    {eqs}
  </equality>
  <actuator>
    <position name="grasper_x" joint="grasper_x" kp="{cfg.grasper_kp}" kv="{kv:.6g}"/>
    <position name="grasper_y" joint="grasper_y" kp="{cfg.grasper_kp}" kv="{kv:.6g}"/>
    <position name="grasper_z" joint="grasper_z" kp="{cfg.grasper_kp}" kv="{kv:.6g}"/>
  </actuator>
  <sensor>
    <force name="wrist_force" site="wrist"/>
  </sensor>
</mujoco>
"""
    geometry = {
        "anatomy": anatomy,
        "material": material,
        "uv": uv,
        "grasp_vertex": grasp_vertex,
        "landmarks": landmarks,
        "line_points": line_pts,
        "hfield": hdata,
    }
    return xml, geometry


def build_scene(
    spec: SceneSpec, config: SceneConfig = SceneConfig(), camera: CameraConfig = DEFAULT_CAMERA
) -> Scene:
    """Compile the scene of ``spec`` and return it at rest (after one ``mj_forward``).

    Parameters
    ----------
    spec : SceneSpec
        Scenario, specimen, dissection progress, grasp and next dissection point.
    config : SceneConfig
        Grid resolution, time step and grasper servo.

    Returns
    -------
    Scene
    """
    mujoco = _mujoco.load()
    xml, geo = scene_xml(spec, config, camera)
    model = mujoco.MjModel.from_xml_string(xml)
    hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "liver")
    adr = model.hfield_adr[hid]
    model.hfield_data[adr : adr + geo["hfield"].size] = geo["hfield"].ravel()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = {
        "tip_body": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "grasper_tip"),
        "wrist_sensor": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "wrist_force"),
    }
    return Scene(
        spec=spec,
        anatomy=geo["anatomy"],
        material=geo["material"],
        config=config,
        model=model,
        data=data,
        landmarks=geo["landmarks"],
        vertices_uv=geo["uv"],
        grasp_vertex=geo["grasp_vertex"],
        line_points=geo["line_points"],
        _ids=ids,
    )


def segmentation_lookup(model: object) -> dict[int, int]:
    """Map geom id → object id of :data:`OBJECT_IDS` (by geom name prefix); flex → gallbladder."""
    mujoco = _mujoco.load()
    table: dict[int, int] = {}
    for gid in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid) or ""
        base = name.rstrip("0123456789").rstrip("_")
        table[gid] = OBJECT_IDS.get(name, OBJECT_IDS.get(base, 0))
    return table
