"""Named tissue presets: the one place where the simulated tissue's stiffness is defined.

The gallbladder wall is a MuJoCo 2D ``flex`` membrane (linear elastic, plane stress, Saint
Venant-Kirchhoff in MuJoCo's discrete integrator). Each preset fixes the membrane's Young's
modulus, Poisson ratio, wall thickness, damping and mass, and the scenario's force limit.

Force-displacement behaviour
----------------------------
Measured with :func:`dkmp.sim.calibration.force_displacement` on the reference scene (the
specimen's own anatomy, dissection progress 0.5, grasp on the flap's midline near the neck,
grasper moved quasi-statically at 10 mm/s along the unit direction ``(0.5, 0.3, 1)`` normalised,
i.e. ventrally, a little cranially and to the right, then settled 0.3 s). Tissue force
magnitude in newtons (:data:`REFERENCE_CURVES`; the tests accept +-:data:`REFERENCE_BAND`):

==============  =========  ======  ======  ======  ======  ===========
preset          specimen   10 mm   20 mm   30 mm   40 mm   force limit
==============  =========  ======  ======  ======  ======  ===========
latex-phantom   phantom-1  0.040   0.160   0.387   0.886   4.0 N
porcine-a       liver-a    0.061   0.283   0.708   1.684   2.5 N
porcine-b       liver-b    0.149   0.565   1.519   3.397   2.5 N
==============  =========  ======  ======  ======  ======  ===========

The force rises with stretch, faster than linearly (a lifted membrane stiffens as it
straightens); in-plane (lateral) pulls are stiffer than lifts. The ex vivo presets give more
force than the phantom at the same displacement, so the phantom's expert pulls farther (its
trajectories are more spread out) although its force limit is higher. (The curves include the
specimens' different anatomy, not only the modulus.)
"""

from __future__ import annotations

from dataclasses import dataclass

from dkmp.errors import InputError


@dataclass(frozen=True)
class Material:
    """Elastic membrane parameters of one gallbladder wall.

    Attributes
    ----------
    name : str
    young : float
        Young's modulus in Pa.
    poisson : float
        Poisson ratio, dimensionless, in [0, 0.5).
    thickness : float
        Membrane (wall) thickness in metres.
    damping : float
        Flex elasticity damping in seconds (MuJoCo's Rayleigh-like stiffness damping).
    mass : float
        Total mass of the modelled wall in kg (only inertia; gravity is off in the scene).
    force_limit : float
        Safety force limit of the scenario in newtons (paper, Sec. III.E).
    """

    name: str
    young: float
    poisson: float
    thickness: float
    damping: float
    mass: float
    force_limit: float

    def __post_init__(self) -> None:
        for field_name in ("young", "thickness", "mass", "force_limit"):
            value = getattr(self, field_name)
            if not value > 0:
                raise InputError(f"material {self.name}: {field_name} must be > 0, got {value}")
        if not 0 <= self.poisson < 0.5:
            raise InputError(
                f"material {self.name}: poisson must be in [0, 0.5), got {self.poisson}"
            )
        if self.damping < 0:
            raise InputError(f"material {self.name}: damping must be >= 0, got {self.damping}")


#: Phantom force limit and ex vivo force limit in newtons (paper, Sec. III.E).
PHANTOM_FORCE_LIMIT = 4.0
EX_VIVO_FORCE_LIMIT = 2.5

MATERIALS: dict[str, Material] = {
    # Latex gallbladder of the phantom: soft and loose (low modulus, thin wall).
    "latex-phantom": Material(
        name="latex-phantom",
        young=1.0e5,
        poisson=0.45,
        thickness=1.0e-3,
        damping=2.0e-3,
        mass=0.02,
        force_limit=PHANTOM_FORCE_LIMIT,
    ),
    # Porcine gallbladder wall, two livers from the abattoir: stiffer, and not the same.
    "porcine-a": Material(
        name="porcine-a",
        young=1.6e5,
        poisson=0.45,
        thickness=1.0e-3,
        damping=2.0e-3,
        mass=0.02,
        force_limit=EX_VIVO_FORCE_LIMIT,
    ),
    "porcine-b": Material(
        name="porcine-b",
        young=2.2e5,
        poisson=0.45,
        thickness=1.0e-3,
        damping=2.0e-3,
        mass=0.02,
        force_limit=EX_VIVO_FORCE_LIMIT,
    ),
}


#: Reference force-displacement curves (see the module docstring): displacements in metres and
#: force magnitudes in newtons per specimen.
REFERENCE_DISPLACEMENTS: tuple[float, ...] = (0.01, 0.02, 0.03, 0.04)
REFERENCE_CURVES: dict[str, tuple[float, ...]] = {
    "phantom-1": (0.040, 0.160, 0.387, 0.886),
    "liver-a": (0.061, 0.283, 0.708, 1.684),
    "liver-b": (0.149, 0.565, 1.519, 3.397),
}
#: Relative tolerance of the stated curves (covers small numerical changes across MuJoCo 4.0.x
#: patch releases, not a change of the tissue model).
REFERENCE_BAND = 0.2


def get_material(name: str) -> Material:
    """The preset called ``name`` (one of :data:`MATERIALS`)."""
    try:
        return MATERIALS[name]
    except KeyError:
        raise InputError(
            f"material: expected one of {', '.join(MATERIALS)}, got {name!r}"
        ) from None
