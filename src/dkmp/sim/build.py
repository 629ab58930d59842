"""Build the surgical scene as a ``mujoco.MjSpec``: liver, gallbladder, attachment, tools, camera.

World frame: metres; x lateral (+x towards the right end of the dissection line), y cranial,
z ventral; the table top is the plane ``z = TABLE_Z``. The specimen lies on its tray or housing
around the origin (within about +-0.15 m in x and +-0.12 m in y). The camera looks from the
caudal side (-y) and above. **Free region for a robot base**: the table beside the specimen on
the +x side, ``x`` in [0.30, 0.95] m, ``|y| <= 0.30`` m, on the table (``z >= TABLE_Z``): no scene
geometry is there (:data:`ROBOT_BASE_REGION`), and the default grasper's shaft comes from that
side, as a robot's would.

What :func:`build_spec` adds:

* **Liver**: a height field (collision and visual) with two lobes, a caudal notch, a tilt that
  makes the neck end of the liver bed its lowest point, and the fossa (the bed) under the
  gallbladder; on a tray (ex vivo: under a drape) or in the phantom's housing.
* **Gallbladder**: a 2-D ``flex`` (triangle membrane, Saint Venant-Kirchhoff in the discrete
  integrator) over the gallbladder's upper surface, on a ``n_rows x n_cols`` grid. Every vertex
  is a body with three slide joints and a small collision sphere (the wall's half thickness):
  the spheres collide with the liver (and with each other, except grid neighbours, which is
  the feasible part of self-collision: vertices cannot pass through each other, a vertex can
  still slip between two others).
* **Attachment**: one ``connect`` equality from every vertex to its resting place on the liver
  bed, soft (a linear spring of the connective tissue, :mod:`dkmp.sim.materials`). The ones at
  and cranial to the dissection line are active; cutting switches them off at run time
  (``eq_active``, :meth:`dkmp.sim.scene.Scene.cut`).
* **Grasp**: one ``connect`` equality from the tool tip to every vertex, all inactive at first;
  a grasp switches on the jaw's vertices with the anchors set to the current pose
  (:func:`add_grasp_constraints`; a robot's tip body can be named instead of the default's).
* **Tool**: by default :class:`dkmp.sim.tools.SlideGrasper`.
* **Surgeon's instrument**: a mocap body whose tip marks the next dissection point.
* **Dissection line**: a pale band of capsules through the line's vertices, moved at run time.
* **Camera** ``zed2`` and two lights (their direction and strength vary per demonstration).
* A keyframe ``retraction_start`` (filled in when a demonstration's model is saved).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError
from dkmp.sim import _mujoco
from dkmp.sim.anatomy import Anatomy
from dkmp.sim.camera import CameraConfig
from dkmp.sim.looks import TEXTURE_SIZE, Appearance, SurfaceLook, texture_image
from dkmp.sim.materials import Material
from dkmp.sim.objects import (
    ATTACH_EQ,
    CAMERA_NAME,
    GRASP_EQ,
    INSTRUMENT_BODY,
    INSTRUMENT_SHAFT_DIR,
    INSTRUMENT_TIP_RADIUS,
    LINE_RADIUS,
    SHAFT_LENGTH,
    SHAFT_RADIUS,
    VERTEX_BODY,
    VERTEX_GEOM,
)
from dkmp.sim.tools import TOOL_CONAFFINITY, Tool

#: Height of the table top (m); the tray or housing lies on it.
TABLE_Z = -0.045
#: Where a robot base can stand: (x range, y range) in metres, on the table (see the module
#: docstring).
ROBOT_BASE_REGION: tuple[tuple[float, float], tuple[float, float]] = ((0.30, 0.95), (-0.30, 0.30))
#: Half-size (x, y) of the tray / housing under the specimen (m).
TRAY_HALF = (0.17, 0.14)
#: Liver height-field resolution (m per cell) of the visual surface and of the (invisible)
#: collision surface, and the depth of its floor below the tray top (m). The collision field
#: is coarse on purpose: MuJoCo collides a sphere with each cell's prism, and a sphere pushed
#: deep near a prism's side can be caught between two side faces; large cells keep the sides
#: far from where the wall rests (the bed is smooth: 8 mm cells stay within 0.15 mm of it).
HFIELD_CELL = 0.0025
COLLISION_HFIELD_CELL = 0.008
HFIELD_FLOOR = 0.012
#: Collision radius of the wall vertices (m): the wall's half thickness against the liver.
VERTEX_RADIUS = 0.001
#: Viscous damping of every wall vertex's motion (N s/m per axis): the wet surroundings. It
#: keeps a falling wall slower than its collision radius per step (no tunnelling into the
#: liver) and costs about 0.1 N of drag at retraction speeds.
VERTEX_DAMPING = 0.02
#: Rendered half thickness of the flex sheet (m).
FLEX_RADIUS = 0.0008
#: Collision bits: wall vertices and liver collide; the tool (bit 2) collides with the liver.
WALL_CONTYPE = 1
LIVER_CONTYPE = 1 | TOOL_CONAFFINITY
#: Contact softness: MuJoCo's direct stiffness and damping (critically damped; a stiffness per
#: unit mass, so it has to be high for the wall's 0.3 g vertices) and an impedance near one
#: within 0.3 mm keep the wall within about 0.7 mm of the liver surface while it slides over it
#: pressed by the retraction's tension (with a time constant of two steps, MuJoCo's default
#: floor, or a ten times lower stiffness, it sank 1 mm now and then).
CONTACT_SOLREF = (-1e7, -6300.0)
CONTACT_SOLIMP = (0.995, 0.9999, 0.0003, 0.5, 2.0)
#: Impedance of the attachment springs (constant): the spring's stiffness is
#: ``d / (1 - d) * m * k`` for a vertex of mass m and MuJoCo's direct stiffness k.
ATTACH_IMPEDANCE = 0.9
#: Direct stiffness and damping of the grasp: rigid at these forces (the force the wrist
#: measures is the tissue's own).
GRASP_SOLREF = (-1e7, -1e4)


@dataclass(frozen=True)
class SceneConfig:
    """Discretisation and numerics of the scene.

    Attributes
    ----------
    n_across : int
        Grid columns across the gallbladder (odd, so one column is the midline).
    n_rows : int
        Grid rows from the neck (row 0) to the fundus; progress 0 and 1 lie on rows for the
        default 17 (see :data:`dkmp.sim.anatomy.LINE_V_AT_START`).
    timestep : float
        Physics step in seconds.
    grasper_mass : float
        Moving mass of the default grasper in kg.
    grasper_kp : float
        Position-servo stiffness of the default grasper in N/m.
    jaw_neighbours : bool
        A grasp holds the grasped vertex's four grid neighbours too (a jaw about two cells
        wide).
    self_collision : bool
        Wall vertices collide with each other (grid neighbours excluded).
    """

    n_across: int = 7
    n_rows: int = 17
    timestep: float = 0.005
    grasper_mass: float = 0.2
    grasper_kp: float = 4000.0
    jaw_neighbours: bool = True
    self_collision: bool = True

    def __post_init__(self) -> None:
        if self.n_across < 5 or self.n_across % 2 == 0:
            raise InputError(f"n_across: expected an odd number >= 5, got {self.n_across}")
        if self.n_rows < 9:
            raise InputError(f"n_rows: expected at least 9, got {self.n_rows}")
        if not self.timestep > 0:
            raise InputError(f"timestep: expected > 0 s, got {self.timestep}")


#: The default configuration (frozen, safe to share).
DEFAULT_SCENE_CONFIG = SceneConfig()


@dataclass(eq=False)
class Layout:
    """The geometry a scene was built from.

    Attributes
    ----------
    anatomy : Anatomy
    material : Material
    appearance : Appearance
    uv : ndarray, shape (V, 2)
        Grid coordinates (u across in [-1, 1], v along in [0, 1]) of the wall vertices,
        row-major (vertex ``r * n_cols + c``).
    rest : ndarray, shape (V, 3)
        Resting (built) vertex positions.
    triangles : ndarray of int, shape (E, 3)
    vertex_area : ndarray, shape (V,)
        Wall area each vertex stands for (m^2).
    vertex_mass : ndarray, shape (V,)
    n_rows, n_cols : int
    hfield : ndarray, shape (nrow, ncol)
        Normalised liver heights.
    """

    anatomy: Anatomy
    material: Material
    appearance: Appearance
    uv: np.ndarray
    rest: np.ndarray
    triangles: np.ndarray
    vertex_area: np.ndarray
    vertex_mass: np.ndarray
    n_rows: int
    n_cols: int
    hfield: np.ndarray

    def row_col(self, vertex: int) -> tuple[int, int]:
        return divmod(int(vertex), self.n_cols)


def grid_uv(cfg: SceneConfig) -> np.ndarray:
    """Grid (u, v) of the wall vertices, shape (n_rows * n_across, 2), row-major."""
    cols = np.linspace(-1.0, 1.0, cfg.n_across)
    rows = np.linspace(0.0, 1.0, cfg.n_rows)
    vv, uu = np.meshgrid(rows, cols, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


def triangles(n_rows: int, n_cols: int) -> np.ndarray:
    """Two triangles per grid cell, shape (2 (R-1)(C-1), 3), consistently oriented."""
    tris = []
    for r in range(n_rows - 1):
        for c in range(n_cols - 1):
            a = r * n_cols + c
            b, d = a + 1, a + n_cols
            tris += [(a, b, d + 1), (a, d + 1, d)]
    return np.asarray(tris, dtype=int)


def vertex_areas(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """A third of the area of every triangle around each vertex, shape (V,)."""
    a, b, c = (points[tris[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    out = np.zeros(len(points))
    for k in range(3):
        np.add.at(out, tris[:, k], area / 3.0)
    return out


def liver_hfield(
    anatomy: Anatomy, cell: float = HFIELD_CELL
) -> tuple[np.ndarray, list[float], list[float]]:
    """Liver height field: normalised data (nrow, ncol), MuJoCo size (4,), geom position (3,)."""
    cx, cy, tray = anatomy.liver_center
    cx, cy = cx + anatomy.offset[0], cy + anatomy.offset[1]
    rx, ry, _ = anatomy.liver_radii
    half_x, half_y = rx + 0.01, ry + 0.01
    ncol = int(round(2 * half_x / cell)) + 1
    nrow = int(round(2 * half_y / cell)) + 1
    xs = np.linspace(cx - half_x, cx + half_x, ncol)
    ys = np.linspace(cy - half_y, cy + half_y, nrow)
    xx, yy = np.meshgrid(xs, ys)
    floor = tray - HFIELD_FLOOR
    height = np.clip(anatomy.liver_height(xx, yy) - floor, 0.0, None)
    top = float(height.max())
    return height / top, [half_x, half_y, top, 0.002], [cx, cy, floor]


@functools.lru_cache(maxsize=32)
def _texture_bytes(look: SurfaceLook, seed_name: str) -> bytes:
    return texture_image(look, seed_name).tobytes()


def _add_looks(spec: object, appearance: Appearance, specimen: str) -> dict[str, str]:
    """One MuJoCo material per surface (textured where the look says so); name per surface."""
    mujoco = _mujoco.load()
    names = {}
    for surface in (
        "liver",
        "gallbladder",
        "tray",
        "dissection_line",
        "grasper",
        "grasper_tip",
        "instrument",
        "instrument_tip",
    ):
        look: SurfaceLook = getattr(appearance, surface)
        mat = spec.add_material(
            name=f"look_{surface}",
            rgba=list(look.rgb) + [1.0],
            specular=look.specular,
            shininess=look.shininess,
        )
        if look.texture is not None:
            tex = spec.add_texture(
                name=f"tex_{surface}",
                type=mujoco.mjtTexture.mjTEXTURE_2D,
                width=TEXTURE_SIZE,
                height=TEXTURE_SIZE,
                nchannel=3,
            )
            tex.data = _texture_bytes(look, f"{specimen}/{surface}")
            mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
            mat.texrepeat = [look.texrepeat, look.texrepeat]
            mat.rgba = [1.0, 1.0, 1.0, 1.0]  # the texture carries the colour
        names[surface] = mat.name
    return names


def build_spec(
    anatomy: Anatomy,
    material: Material,
    appearance: Appearance,
    config: SceneConfig,
    camera: CameraConfig,
    attached_from_row: int,
    tool: Tool,
    tool_start: np.ndarray | None = None,
) -> tuple[object, Layout]:
    """The scene's ``MjSpec`` and the geometry it was made from (not yet compiled).

    Parameters
    ----------
    anatomy, material, appearance
        The specimen.
    config : SceneConfig
    camera : CameraConfig
    attached_from_row : int
        Vertices of this row and cranial to it start attached (a straight dissection line).
    tool : Tool
        The tool that will hold the gallbladder (added to the spec here).
    tool_start : ndarray, shape (3,), optional
        Where the tool tip starts (default: above the neck).

    Returns
    -------
    spec : mujoco.MjSpec
    layout : Layout
    """
    mujoco = _mujoco.load()
    spec = mujoco.MjSpec()
    spec.modelname = f"gallbladder-{anatomy.name}"
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE  # flex elasticity needs it
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.visual.global_.offwidth = max(camera.width, 640)
    spec.visual.global_.offheight = max(camera.height, 480)
    spec.visual.quality.shadowsize = 0
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 5.0
    spec.visual.headlight.ambient = [0.15, 0.15, 0.15]
    spec.visual.headlight.diffuse = [0.25, 0.25, 0.25]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    looks = _add_looks(spec, appearance, anatomy.name)

    uv = grid_uv(config)
    rest = anatomy.surface(uv[:, 0], uv[:, 1])
    tris = triangles(config.n_rows, config.n_across)
    area = vertex_areas(rest, tris)
    mass = material.mass * area / area.sum()

    _add_liver_and_tray(spec, anatomy, looks)
    hdata, _, _ = liver_hfield(anatomy)
    _add_wall(spec, rest, tris, uv, mass, material, config, looks)
    _add_attachment(spec, rest, area, mass, material, attached_from_row, config)
    if tool_start is None:
        tool_start = anatomy.surface(np.array(0.0), np.array(0.0)) + np.array([0.0, 0.0, 0.03])
    tool.add_to(spec, np.asarray(tool_start, float), looks)
    add_grasp_constraints(spec, tool.tip_body, len(rest))
    _add_instrument(spec, rest[len(rest) // 2], looks)
    _add_line_band(spec, config.n_across - 1, looks)
    _add_camera_and_lights(spec, camera)
    spec.add_key(name="retraction_start")
    layout = Layout(
        anatomy=anatomy,
        material=material,
        appearance=appearance,
        uv=uv,
        rest=rest,
        triangles=tris,
        vertex_area=area,
        vertex_mass=mass,
        n_rows=config.n_rows,
        n_cols=config.n_across,
        hfield=hdata,
    )
    return spec, layout


def _add_liver_and_tray(spec: object, anatomy: Anatomy, looks: dict[str, str]) -> None:
    mujoco = _mujoco.load()
    for name, cell, visual in (
        ("liver", HFIELD_CELL, True),
        ("liver_collision", COLLISION_HFIELD_CELL, False),
    ):
        hdata, hsize, hpos = liver_hfield(anatomy, cell)
        hf = spec.add_hfield(name=name, nrow=hdata.shape[0], ncol=hdata.shape[1], size=hsize)
        hf.userdata = hdata.ravel().tolist()
        geom = spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname=name,
            pos=hpos,
            contype=0 if visual else LIVER_CONTYPE,
            conaffinity=0 if visual else LIVER_CONTYPE,
            solref=list(CONTACT_SOLREF),
            solimp=list(CONTACT_SOLIMP),
        )
        if visual:
            geom.material = looks["liver"]
        else:
            geom.group = 3
    cx, cy, tray = anatomy.liver_center
    thickness = tray - TABLE_Z
    spec.worldbody.add_geom(
        name="tray",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[anatomy.offset[0] + cx, anatomy.offset[1] + cy, TABLE_Z + thickness / 2 - 0.0005],
        size=[TRAY_HALF[0], TRAY_HALF[1], thickness / 2],
        material=looks["tray"],
        contype=LIVER_CONTYPE,
        conaffinity=LIVER_CONTYPE,
        solref=list(CONTACT_SOLREF),
        solimp=list(CONTACT_SOLIMP),
    )


def _add_wall(
    spec: object,
    rest: np.ndarray,
    tris: np.ndarray,
    uv: np.ndarray,
    mass: np.ndarray,
    material: Material,
    cfg: SceneConfig,
    looks: dict[str, str],
) -> None:
    mujoco = _mujoco.load()
    names = []
    for j, p in enumerate(rest):
        body = spec.worldbody.add_body(name=f"{VERTEX_BODY}{j}", pos=list(p))
        body.mass = float(mass[j])
        body.inertia = [1e-10, 1e-10, 1e-10]
        body.explicitinertial = True
        for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1]):
            body.add_joint(type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, damping=VERTEX_DAMPING)
        body.add_geom(
            name=f"{VERTEX_GEOM}{j}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[VERTEX_RADIUS, 0, 0],
            contype=WALL_CONTYPE,
            conaffinity=WALL_CONTYPE if cfg.self_collision else 0,
            friction=[material.friction, 0.005, 0.0001],
            solref=list(CONTACT_SOLREF),
            solimp=list(CONTACT_SOLIMP),
            group=3,
            mass=0,
        )
        names.append(body.name)
    flex = spec.add_flex()
    flex.name = "gallbladder"
    flex.dim = 2
    flex.radius = FLEX_RADIUS
    flex.vertbody = names
    flex.vert = [0.0] * (3 * len(rest))
    flex.elem = tris.ravel().tolist()
    flex.texcoord = np.stack([(uv[:, 0] + 1) / 2, uv[:, 1]], axis=1).ravel().tolist()
    flex.material = looks["gallbladder"]
    flex.young = material.young
    flex.poisson = material.poisson
    flex.thickness = material.thickness
    flex.damping = material.damping
    flex.elastic2d = 2  # stretch only: bending costs 3x the step time and adds little here
    flex.contype = 0  # contacts go through the vertex spheres (cheaper than element contacts)
    flex.conaffinity = 0
    flex.selfcollide = mujoco.mjtFlexSelf.mjFLEXSELF_NONE
    if cfg.self_collision:
        # Grid neighbours (and diagonal neighbours) touch at the narrow ends: never collide.
        n_cols = cfg.n_across
        pairs = set()
        for a, b, c in tris:
            pairs |= {(min(a, b), max(a, b)), (min(b, c), max(b, c)), (min(a, c), max(a, c))}
        for r in range(cfg.n_rows - 1):
            for c in range(n_cols - 1):
                a = r * n_cols + c
                pairs.add((a + 1, a + n_cols))
        for a, b in sorted(pairs):
            spec.add_exclude(bodyname1=f"{VERTEX_BODY}{a}", bodyname2=f"{VERTEX_BODY}{b}")


def _add_attachment(
    spec: object,
    rest: np.ndarray,
    area: np.ndarray,
    mass: np.ndarray,
    material: Material,
    attached_from_row: int,
    cfg: SceneConfig,
) -> None:
    mujoco = _mujoco.load()
    d = ATTACH_IMPEDANCE
    gain = d / (1.0 - d)
    for j in range(len(rest)):
        stiffness = material.attachment_stiffness * area[j]  # N/m
        k = stiffness / (mass[j] * gain)
        # Damping ratio zeta: the spring's dynamics are r'' = -gain (k r + b r').
        b = 2.0 * material.attachment_damping * np.sqrt(gain * k) / gain
        eq = spec.add_equality(
            name=f"{ATTACH_EQ}{j}",
            type=mujoco.mjtEq.mjEQ_CONNECT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            name1=f"{VERTEX_BODY}{j}",
            name2="world",
        )
        eq.solref = [-k, -b]
        eq.solimp = [d, d, 0.001, 0.5, 2.0]
        eq.active = j // cfg.n_across >= attached_from_row


def add_grasp_constraints(spec: object, tip_body: str, n_vertices: int) -> None:
    """Add one inactive grasp ``connect`` from ``tip_body`` to each wall vertex.

    A grasp (:meth:`dkmp.sim.scene.Scene.grasp`) switches on the constraints of the jaw's
    vertices and sets their anchors to the current pose, so the grasp is made wherever the tip
    is. Call this with a robot's tool-tip body name after attaching the robot to the spec, to
    make the robot's tip take the default grasper's place.

    Parameters
    ----------
    spec : mujoco.MjSpec
    tip_body : str
        Name of the body whose origin is the grasp point.
    n_vertices : int
        Number of wall vertices (bodies ``gb_0`` ... ``gb_{n-1}``).
    """
    mujoco = _mujoco.load()
    for j in range(n_vertices):
        eq = spec.add_equality(
            name=f"{GRASP_EQ}{j}",
            type=mujoco.mjtEq.mjEQ_CONNECT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            name1=tip_body,
            name2=f"{VERTEX_BODY}{j}",
        )
        eq.solref = list(GRASP_SOLREF)
        eq.active = False


def _add_instrument(spec: object, position: np.ndarray, looks: dict[str, str]) -> None:
    mujoco = _mujoco.load()
    body = spec.worldbody.add_body(name=INSTRUMENT_BODY, pos=list(position), mocap=True)
    body.add_geom(
        name="instrument_tip",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[INSTRUMENT_TIP_RADIUS, 0, 0],
        contype=0,
        conaffinity=0,
        material=looks["instrument_tip"],
    )
    shaft = np.asarray(INSTRUMENT_SHAFT_DIR, float)
    shaft /= _exact.norm(shaft)
    body.add_geom(
        name="instrument",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=list(shaft * INSTRUMENT_TIP_RADIUS * 1.5) + list(shaft * SHAFT_LENGTH),
        size=[SHAFT_RADIUS * 0.7, 0, 0],
        contype=0,
        conaffinity=0,
        material=looks["instrument"],
    )


def _add_line_band(spec: object, n_segments: int, looks: dict[str, str]) -> None:
    mujoco = _mujoco.load()
    for k in range(n_segments):
        spec.worldbody.add_geom(
            name=f"dissection_line_{k}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            pos=[0.0, 0.0, -1.0],
            size=[LINE_RADIUS, 0.001, 0],
            contype=0,
            conaffinity=0,
            material=looks["dissection_line"],
        )


def _add_camera_and_lights(spec: object, camera: CameraConfig) -> None:
    mujoco = _mujoco.load()
    rot = camera.rotation()
    cam = spec.worldbody.add_camera(name=CAMERA_NAME, pos=list(camera.position))
    cam.fovy = camera.fovy_deg
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = list(rot[:, 0]) + list(rot[:, 1])
    spec.worldbody.add_light(
        name="key",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0.0, 0.0, 1.0],
        dir=[0.3, 0.4, -0.85],
        diffuse=[0.7, 0.7, 0.7],
        specular=[0.35, 0.35, 0.35],
        castshadow=False,
    )
    spec.worldbody.add_light(
        name="fill",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0.0, 0.0, 1.0],
        dir=[-0.2, 0.3, -0.93],
        diffuse=[0.2, 0.2, 0.2],
        specular=[0.0, 0.0, 0.0],
        castshadow=False,
    )
