"""How the two scenarios look: surface colours, gloss, procedural textures and lighting.

The paper's phantom (silicone liver, latex gallbladder, in a plastic housing) and its ex vivo
porcine livers (on a tray under a surgical drape) look very different; a method that reads the
image (DeepMP) sees that difference. Here:

* **Phantom**: matte, uniformly coloured silicone (no texture, no gloss), a pale latex
  gallbladder, a light grey housing.
* **Ex vivo**: darker, wet (specular) liver with a lobular texture (polygonal lobules with pale
  borders and mottling); a dark green, glossy gallbladder with a vessel-like texture; a blue
  drape. Every liver has its own colour, texture pattern and gloss (:data:`APPEARANCES`).
* **Lighting** varies from one demonstration to the next within a scenario (key-light
  direction and strength, ambient level; :func:`sample_lighting`), as the room light and the
  camera arm's position did.

Textures are made with numpy from a seed derived from the specimen's name, so they are the same
in every run.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from dkmp import _exact

#: Texture side length in texels (square RGB textures).
TEXTURE_SIZE = 256


@dataclass(frozen=True)
class SurfaceLook:
    """Colour and gloss of one surface.

    Attributes
    ----------
    rgb : tuple of 3 float
        Base colour (linear RGB, 0..1).
    specular, shininess : float
        MuJoCo material gloss (0..1 each); wet tissue is specular, silicone is not.
    texture : str or None
        ``None`` (uniform), ``"lobular"`` (liver lobules) or ``"vessels"`` (gallbladder wall).
    contrast : float
        Texture contrast (fraction of the base colour).
    texrepeat : float
        How often the texture repeats across the surface.
    """

    rgb: tuple[float, float, float]
    specular: float = 0.0
    shininess: float = 0.0
    texture: str | None = None
    contrast: float = 0.0
    texrepeat: float = 1.0


@dataclass(frozen=True)
class Appearance:
    """The looks of one specimen and its surroundings."""

    liver: SurfaceLook
    gallbladder: SurfaceLook
    tray: SurfaceLook
    dissection_line: SurfaceLook
    grasper: SurfaceLook = SurfaceLook((0.12, 0.12, 0.13), 0.3, 0.3)
    grasper_tip: SurfaceLook = SurfaceLook((0.55, 0.56, 0.58), 0.8, 0.8)
    instrument: SurfaceLook = SurfaceLook((0.08, 0.08, 0.09), 0.3, 0.3)
    instrument_tip: SurfaceLook = SurfaceLook((0.70, 0.70, 0.72), 0.9, 0.9)


_PHANTOM = Appearance(
    liver=SurfaceLook((0.66, 0.30, 0.26)),
    gallbladder=SurfaceLook((0.80, 0.74, 0.42)),
    tray=SurfaceLook((0.78, 0.79, 0.80)),
    dissection_line=SurfaceLook((0.96, 0.95, 0.90)),
)

APPEARANCES: dict[str, Appearance] = {
    "phantom-1": _PHANTOM,
    "liver-a": Appearance(
        liver=SurfaceLook((0.30, 0.07, 0.05), 0.55, 0.75, "lobular", 0.35, 2.0),
        gallbladder=SurfaceLook((0.12, 0.26, 0.12), 0.7, 0.85, "vessels", 0.30, 1.0),
        tray=SurfaceLook((0.10, 0.22, 0.45)),
        dissection_line=SurfaceLook((0.85, 0.78, 0.62), 0.3, 0.5),
    ),
    "liver-b": Appearance(
        liver=SurfaceLook((0.36, 0.10, 0.08), 0.45, 0.65, "lobular", 0.45, 2.5),
        gallbladder=SurfaceLook((0.10, 0.22, 0.16), 0.6, 0.8, "vessels", 0.35, 1.0),
        tray=SurfaceLook((0.10, 0.22, 0.45)),
        dissection_line=SurfaceLook((0.82, 0.74, 0.60), 0.3, 0.5),
    ),
}


@dataclass(frozen=True)
class LightingRange:
    """Ranges from which one demonstration's lighting is drawn (uniformly).

    Attributes
    ----------
    azimuth_deg, elevation_deg : (float, float)
        Direction the key light shines from (azimuth from +x towards +y; elevation above the
        table plane).
    key : (float, float)
        Key-light diffuse intensity.
    ambient : (float, float)
        Ambient (headlight) level.
    """

    azimuth_deg: tuple[float, float] = (200.0, 340.0)
    elevation_deg: tuple[float, float] = (45.0, 75.0)
    key: tuple[float, float] = (0.55, 0.8)
    ambient: tuple[float, float] = (0.12, 0.22)


#: Lighting per scenario: the phantom stood in a lab under ceiling light; the ex vivo setup had
#: a surgical lamp (brighter, more variable in direction).
LIGHTING: dict[str, LightingRange] = {
    "phantom": LightingRange(),
    "ex-vivo": LightingRange(
        azimuth_deg=(180.0, 360.0),
        elevation_deg=(40.0, 80.0),
        key=(0.6, 0.95),
        ambient=(0.08, 0.18),
    ),
}


@dataclass(frozen=True)
class Lighting:
    """One demonstration's lighting (stored in its ``extra``)."""

    direction: tuple[float, float, float]
    key: float
    ambient: float

    def to_dict(self) -> dict[str, object]:
        return {"direction": list(self.direction), "key": self.key, "ambient": self.ambient}


def sample_lighting(scenario: str, rng: np.random.Generator) -> Lighting:
    """Draw a lighting of ``scenario`` (direction is where the light travels, unit vector)."""
    rng_range = LIGHTING[scenario]
    az = math.radians(rng.uniform(*rng_range.azimuth_deg))
    el = math.radians(rng.uniform(*rng_range.elevation_deg))
    towards_light = np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )
    direction = tuple(float(v) for v in -towards_light)
    return Lighting(
        direction=direction,  # type: ignore[arg-type]
        key=float(rng.uniform(*rng_range.key)),
        ambient=float(rng.uniform(*rng_range.ambient)),
    )


def texture_image(look: SurfaceLook, seed_name: str, size: int = TEXTURE_SIZE) -> np.ndarray:
    """Procedural RGB texture of ``look``, shape (size, size, 3), uint8.

    The pattern's seed is derived from ``seed_name`` (e.g. ``"liver-a/liver"``), so every
    specimen has its own pattern and the same one in every run.
    """
    rng = np.random.default_rng(zlib.crc32(seed_name.encode()))
    base = np.asarray(look.rgb, dtype=float)
    if look.texture is None:
        shade = np.zeros((size, size))
    elif look.texture == "lobular":
        shade = _lobules(rng, size)
    elif look.texture == "vessels":
        shade = _vessels(rng, size)
    else:
        raise ValueError(f"unknown texture kind {look.texture!r}")
    img = base[None, None, :] * (1.0 + look.contrast * shade[..., None])
    return (np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth periodic noise in [-1, 1] from a coarse random grid, shape (size, size)."""
    coarse = rng.uniform(-1.0, 1.0, (cells, cells))
    spectrum = np.fft.fft2(coarse)
    padded = np.zeros((size, size), dtype=complex)
    h = cells // 2
    padded[:h, :h] = spectrum[:h, :h]
    padded[:h, -h:] = spectrum[:h, -h:]
    padded[-h:, :h] = spectrum[-h:, :h]
    padded[-h:, -h:] = spectrum[-h:, -h:]
    field = np.real(np.fft.ifft2(padded))
    return field / max(np.abs(field).max(), 1e-12)


def _lobules(rng: np.random.Generator, size: int) -> np.ndarray:
    """Liver lobules: Voronoi cells with pale borders and darker centres, plus mottling."""
    n_cells = 180
    seeds = rng.uniform(0, size, (n_cells, 2))
    yy, xx = np.mgrid[0:size, 0:size]
    pix = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(float)
    best = np.full(len(pix), np.inf)
    second = np.full(len(pix), np.inf)
    for offset in ((0, 0), (size, 0), (-size, 0), (0, size), (0, -size)):
        for s in seeds + np.asarray(offset, float):
            d = np.hypot(pix[:, 0] - s[0], pix[:, 1] - s[1])
            closer = d < best
            second = np.where(closer, best, np.minimum(second, d))
            best = np.where(closer, d, best)
    border = _exact.exp(-(((second - best) / 1.5) ** 2))  # 1 on the lobule borders
    centre = _exact.exp(-((best / 7.0) ** 2))  # 1 at the central veins
    mottle = _smooth_noise(rng, size, 12)
    shade = 0.9 * border - 0.5 * centre + 0.5 * mottle.ravel()
    return (shade.reshape(size, size) - shade.mean()) / max(np.abs(shade).max(), 1e-12)


def _vessels(rng: np.random.Generator, size: int) -> np.ndarray:
    """Gallbladder wall: a few branching dark vessels over a mottled background."""
    shade = 0.5 * _smooth_noise(rng, size, 10)
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    for _ in range(9):
        x0, y0 = rng.uniform(0, size, 2)
        angle = rng.uniform(0, np.pi)
        bend = rng.uniform(-0.01, 0.01)
        # Distance to a gently curved line through (x0, y0).
        c, s = math.cos(angle), math.sin(angle)
        along = (xx - x0) * c + (yy - y0) * s
        across = -(xx - x0) * s + (yy - y0) * c - bend * along**2
        width = rng.uniform(1.0, 2.5)
        shade -= 0.9 * _exact.exp(-((across / width) ** 2))
    return shade / max(np.abs(shade).max(), 1e-12)
