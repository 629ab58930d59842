"""Anatomy of the simulated specimens: liver surface, gallbladder shape, dissection line.

Every length is in metres in the world frame (x lateral, +x towards the right end of the
dissection line; y cranial; z ventral). The gallbladder lies in the liver bed with its long axis
along y: the neck (caudal, small y) is dissected first, the fundus (cranial) last. The gallbladder
is parametrised by ``u`` in [-1, 1] across (``-1`` = left edge, ``+1`` = right edge) and ``v`` in
[0, 1] along (``0`` = neck, ``1`` = fundus). Dissection progress ``p`` in [0, 1] puts the
dissection line at ``v = v_line(p)``: everything caudal to the line is separated (free), the
rest is still attached to the liver bed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dkmp import _exact
from dkmp.errors import InputError

#: Dissection line position along the gallbladder (fraction of its length) at progress 0
#: ("fully attached": only the neck is free, enough to grasp) and at progress 1 ("nearly
#: separated": only the fundus is still attached). Chosen on rows of the default 17-row grid
#: (v = k / 16), so that a straight line at progress 0 or 1 lies exactly on a row.
LINE_V_AT_START = 0.375
LINE_V_AT_END = 0.875

#: Gallbladder half-width at its two ends, as a fraction of the widest half-width; the outline
#: is a rounded, slightly pear-shaped lens between them.
END_WIDTH_FRACTION = 0.2
#: Pear asymmetry: the fundus half is this much wider than the neck half (fraction).
PEAR_ASYMMETRY = 0.25
#: Relative amplitudes of the liver outline's two lobes and caudal notch.
LOBE_AMPLITUDE = 0.06
NOTCH_AMPLITUDE = 0.05
#: Exponent of the liver dome profile (< 1 keeps the top broad and the edge rounded).
DOME_EXPONENT = 0.4
#: Slope (m per unit of squared normalised radius) at which the surface falls outside the
#: liver's outline, so that the drape hides the height field's edge.
EDGE_FALL = 0.2
#: Lift of the gallbladder's rim above the liver surface (m): the radius of the wall's collision
#: spheres (:data:`dkmp.sim.objects` ``VERTEX_RADIUS``) plus 0.1 mm, so that the resting wall
#: touches the liver without pressing into it.
RIM_LIFT = 0.0011


@dataclass(frozen=True)
class Anatomy:
    """Geometry of one specimen (phantom or liver).

    Attributes
    ----------
    name : str
    material : str
        Name of the gallbladder wall preset in :mod:`dkmp.sim.materials`.
    gb_length : float
        Gallbladder length along y (m).
    gb_half_width : float
        Largest gallbladder half-width (m).
    gb_height : float
        Largest height of the gallbladder above the liver bed (m).
    neck_y : float
        y of the gallbladder neck, the caudal end of the liver bed (m).
    liver_center : tuple of 3 float
        Centre of the liver's outline (x, y) and the tray height z (m).
    liver_radii : tuple of 3 float
        Liver half-extent in x and y, and its height above the tray (m).
    liver_tilt : float
        Rise of the liver surface per metre of y (dimensionless); makes the neck end of the
        liver bed its lowest point.
    fossa_depth : float
        Depth of the gallbladder fossa (the bed) below the liver's dome (m).
    fossa_width : float
        Half-width (1/e) of the fossa (m).
    offset : tuple of 2 float
        Where the specimen was laid on the table: a shift (x, y) of the whole specimen in the
        world frame (m). Varies from one surgery (episode) to the next.
    """

    name: str
    material: str
    gb_length: float
    gb_half_width: float
    gb_height: float
    neck_y: float
    liver_center: tuple[float, float, float]
    liver_radii: tuple[float, float, float]
    liver_tilt: float
    fossa_depth: float
    fossa_width: float
    offset: tuple[float, float] = (0.0, 0.0)

    # -- liver ---------------------------------------------------------------------------------

    def liver_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Liver surface height z at (x, y); below the tray outside the liver.

        Parameters
        ----------
        x, y : ndarray, same shape (...)

        Returns
        -------
        ndarray, shape (...)
        """
        # Local coordinates of the specimen (it may lie shifted on the table).
        x = np.asarray(x, dtype=float) - self.offset[0]
        y = np.asarray(y, dtype=float) - self.offset[1]
        cx, cy, tray = self.liver_center
        rx, ry, hz = self.liver_radii
        theta = _exact.arctan2(y - cy, x - cx)
        # Lobed outline: the radius varies with the angle (two lobes, a caudal notch).
        lobes = (
            1.0 + LOBE_AMPLITUDE * _exact.cos(2 * theta) + NOTCH_AMPLITUDE * _exact.cos(3 * theta)
        )
        r2 = ((x - cx) ** 2 / rx**2 + (y - cy) ** 2 / ry**2) / lobes**2
        # A flattened dome; beyond the outline the surface keeps falling (below the tray).
        inside = np.clip(1.0 - r2, 0.0, None)
        domed = _exact.power(inside, DOME_EXPONENT)
        dome = hz * domed - EDGE_FALL * np.clip(r2 - 1.0, 0.0, None)
        tilt = self.liver_tilt * (y - self.neck_y) * domed
        fossa = self.fossa_depth * _exact.exp(-((x / self.fossa_width) ** 2)) * inside
        return tray + dome + tilt - fossa

    # -- gallbladder ---------------------------------------------------------------------------

    def half_width(self, v: np.ndarray) -> np.ndarray:
        """Gallbladder half-width (m) at fraction ``v`` of its length, shape like ``v``."""
        v = np.asarray(v, dtype=float)
        body = _exact.power(_exact.sin(np.pi * np.clip(v, 0.0, 1.0)), 0.6)
        pear = 1.0 - PEAR_ASYMMETRY / 2 + PEAR_ASYMMETRY * v
        return self.gb_half_width * pear * (END_WIDTH_FRACTION + (1 - END_WIDTH_FRACTION) * body)

    def surface(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Points of the (resting) gallbladder's upper surface.

        Parameters
        ----------
        u, v : ndarray, same shape (...)
            Across (-1..1) and along (0..1) coordinates.

        Returns
        -------
        ndarray, shape (..., 3)
        """
        u = np.asarray(u, dtype=float)
        v = np.asarray(v, dtype=float)
        x = u * self.half_width(v) + self.offset[0]
        y = self.neck_y + v * self.gb_length + self.offset[1]
        bulge = np.sqrt(np.clip(1.0 - u**2, 0.0, None)) * np.sqrt(
            _exact.sin(np.pi * np.clip(v, 0, 1))
        )
        z = self.liver_height(x, y) + RIM_LIFT + self.gb_height * bulge
        return np.stack([x, y, z], axis=-1)

    def placed(self, offset: tuple[float, float]) -> Anatomy:
        """This specimen laid on the table shifted by ``offset`` (x, y) in metres."""
        return replace(self, offset=(float(offset[0]), float(offset[1])))

    def line_v(self, progress: float) -> float:
        """Position ``v`` of the dissection line for dissection ``progress`` in [0, 1]."""
        p = check_progress(progress)
        return LINE_V_AT_START + (LINE_V_AT_END - LINE_V_AT_START) * p

    def start_point(self) -> np.ndarray:
        """``p_start``: the lowest point of the liver bed (the neck end of the fossa), (3,)."""
        x, y = self.offset[0], self.neck_y + self.offset[1]
        # One-element arrays, not 0-d ones: numpy computes 0-d arithmetic as scalars, whose
        # ``** 2`` is the C library's pow, not the exact square of an array's ``** 2``.
        z = self.liver_height(np.array([x]), np.array([y]))[0]
        return np.array([x, y, float(z)])


def check_progress(progress: float) -> float:
    """Return ``progress`` as float; raise :class:`InputError` unless it lies in [0, 1]."""
    p = float(progress)
    if not (0.0 <= p <= 1.0):
        raise InputError(f"progress: expected a dissection progress in [0, 1], got {progress!r}")
    return p


#: Specimens per scenario. The phantom is one model; the two ex vivo livers differ in size,
#: shape and tissue (the paper's two porcine livers).
SPECIMENS: dict[str, dict[str, Anatomy]] = {
    "phantom": {
        "phantom-1": Anatomy(
            name="phantom-1",
            material="latex-phantom",
            gb_length=0.085,
            gb_half_width=0.020,
            gb_height=0.007,
            neck_y=-0.045,
            liver_center=(0.0, 0.0, -0.035),
            liver_radii=(0.12, 0.085, 0.030),
            liver_tilt=0.12,
            fossa_depth=0.006,
            fossa_width=0.03,
        )
    },
    "ex-vivo": {
        "liver-a": Anatomy(
            name="liver-a",
            material="porcine-a",
            gb_length=0.075,
            gb_half_width=0.018,
            gb_height=0.0065,
            neck_y=-0.040,
            liver_center=(0.005, 0.005, -0.035),
            liver_radii=(0.125, 0.080, 0.032),
            liver_tilt=0.15,
            fossa_depth=0.005,
            fossa_width=0.028,
        ),
        "liver-b": Anatomy(
            name="liver-b",
            material="porcine-b",
            gb_length=0.068,
            gb_half_width=0.021,
            gb_height=0.0085,
            neck_y=-0.036,
            liver_center=(-0.008, 0.008, -0.035),
            liver_radii=(0.11, 0.075, 0.036),
            liver_tilt=0.10,
            fossa_depth=0.007,
            fossa_width=0.032,
        ),
    },
}


def get_anatomy(scenario: str, specimen: str | None = None) -> Anatomy:
    """The anatomy of ``specimen`` in ``scenario`` (the first specimen when ``None``)."""
    if scenario not in SPECIMENS:
        raise InputError(f"scenario: expected one of {', '.join(SPECIMENS)}, got {scenario!r}")
    table = SPECIMENS[scenario]
    if specimen is None:
        return next(iter(table.values()))
    if specimen not in table:
        raise InputError(
            f"specimen: expected one of {', '.join(table)} for {scenario}, got {specimen!r}"
        )
    return table[specimen]
