"""What a stereo camera does to depth: disparity noise, holes and flying pixels.

A stereo camera measures disparity ``d = f B / z`` (focal length f in px, baseline B in m) and
reports ``z = f B / d``. Its errors, modelled here on the exact rendered depth:

* **Disparity noise**: a white part and a spatially smooth part (block matching errs alike over
  neighbouring pixels), each with std :attr:`StereoNoise.disparity_std_px`; so the depth error
  grows with the square of the distance (about 1 mm at 0.35 m for the ZED2 at HD720). In
  weakly textured regions (silicone is uniform) the noise is larger, up to
  ``1 + textureless_gain`` times.
* **Holes at grazing angles**: where the surface is seen nearly edge-on the two views do not
  match; the chance of a hole rises from 0 at :attr:`grazing_start_deg` to 1 at
  :attr:`grazing_full_deg` between the surface normal and the line of sight.
* **Holes at specular spots**: a highlight sits at a different place on the surface for each
  lens, so saturated pixels (luminance above :attr:`specular_luminance`) mostly have no depth.
* **Flying pixels** at depth edges: where the depth jumps by more than about
  :attr:`edge_jump` between neighbouring pixels (a jump in inverse depth, so that a steep
  plane is no edge), a pixel often gets a depth between the foreground and the background of
  its 3 x 3 window, a point floating in the air.
* A few random dropouts.

Nothing here is fitted to a real ZED2; the numbers are plausible magnitudes, stated so that
they can be changed in one place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dkmp import _exact


@dataclass(frozen=True)
class StereoNoise:
    """Parameters of the stereo error model (see the module docstring)."""

    disparity_std_px: float = 0.35
    smooth_cell_px: int = 8
    textureless_gain: float = 1.0
    texture_scale: float = 0.02
    grazing_start_deg: float = 70.0
    grazing_full_deg: float = 84.0
    specular_luminance: float = 0.93
    specular_hole_probability: float = 0.85
    edge_jump: float = 0.006
    flying_probability: float = 0.6
    dropout_probability: float = 0.01


def _smooth_field(rng: np.random.Generator, shape: tuple[int, int], cell: int) -> np.ndarray:
    """Unit-variance noise, smooth over about ``cell`` pixels (bilinear from a coarse grid)."""
    h, w = shape
    gh, gw = h // cell + 2, w // cell + 2
    coarse = rng.normal(0.0, 1.0, (gh, gw))
    ry = np.arange(h) / cell
    rx = np.arange(w) / cell
    y0, x0 = ry.astype(int), rx.astype(int)
    fy, fx = (ry - y0)[:, None], (rx - x0)[None, :]
    top = coarse[y0][:, x0] * (1 - fx) + coarse[y0][:, x0 + 1] * fx
    bottom = coarse[y0 + 1][:, x0] * (1 - fx) + coarse[y0 + 1][:, x0 + 1] * fx
    field = top * (1 - fy) + bottom * fy
    # Bilinear interpolation of unit-variance noise has a variance below one: rescale.
    return field / max(field.std(), 1e-12)


def _window_range(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of every 3 x 3 window (edge pixels use the available neighbours)."""
    padded = np.pad(depth, 1, mode="edge")
    h, w = depth.shape
    stack = np.stack([padded[r : r + h, c : c + w] for r in range(3) for c in range(3)])
    return stack.min(axis=0), stack.max(axis=0)


def _inverse_depth_jump(z: np.ndarray) -> np.ndarray:
    """Largest second difference of 1/z along rows and columns at each pixel (0 at borders)."""
    inv = np.where(np.isnan(z), 0.0, 1.0 / np.where(np.isnan(z), 1.0, z))
    out = np.zeros_like(inv)
    d2x = np.abs(inv[:, 2:] - 2 * inv[:, 1:-1] + inv[:, :-2])
    d2y = np.abs(inv[2:, :] - 2 * inv[1:-1, :] + inv[:-2, :])
    out[:, 1:-1] = d2x
    out[1:-1, :] = np.maximum(out[1:-1, :], d2y)
    return out


def noisy_depth(
    depth: np.ndarray,
    rgb: np.ndarray,
    rays: np.ndarray,
    focal_px: float,
    baseline: float,
    noise: StereoNoise,
    rng: np.random.Generator,
) -> np.ndarray:
    """Depth as the stereo camera reports it; holes are NaN.

    Parameters
    ----------
    depth : ndarray, shape (H, W)
        Exact depth along the optical axis (m); values <= 0 or huge are background.
    rgb : ndarray, shape (H, W, 3), uint8
        The rendered colours (for specular spots and texture).
    rays : ndarray, shape (H, W, 3)
        Ray directions scaled to unit depth (:meth:`CameraConfig.pixel_rays`).
    focal_px, baseline : float
        Focal length (px) and stereo baseline (m).
    noise : StereoNoise
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (H, W), float
    """
    z = np.asarray(depth, dtype=float).copy()
    background = ~(z > 0) | (z > 1e3)
    z[background] = np.nan
    points = rays * z[..., None]
    # Surface normals from neighbouring back-projected points; the angle to the line of sight.
    du = np.gradient(points, axis=1)
    dv = np.gradient(points, axis=0)
    normal = np.cross(du, dv)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    sight = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    cos_view = np.abs(np.einsum("hwk,hwk->hw", normal, sight))
    cos_start = math.cos(math.radians(noise.grazing_start_deg))
    cos_full = math.cos(math.radians(noise.grazing_full_deg))
    p_grazing = np.clip((cos_start - cos_view) / (cos_start - cos_full), 0.0, 1.0)
    p_grazing = np.nan_to_num(p_grazing, nan=0.0)

    grey = rgb.astype(float).mean(axis=-1) / 255.0
    luminance = rgb.astype(float).max(axis=-1) / 255.0
    gy, gx = np.gradient(grey)
    texture = np.hypot(gx, gy)
    gain = 1.0 + noise.textureless_gain * _exact.exp(-texture / noise.texture_scale)

    disparity = focal_px * baseline / z
    sigma = noise.disparity_std_px * gain
    white = rng.normal(0.0, 1.0, z.shape)
    smooth = _smooth_field(rng, z.shape, noise.smooth_cell_px)
    disparity = disparity + sigma * (white + smooth) / np.sqrt(2.0)
    measured = focal_px * baseline / np.maximum(disparity, 1e-6)

    # Flying pixels: at depth edges, a mix of the foreground and background depths. An edge is
    # a jump in inverse depth (which is linear in the pixel coordinates on any plane, so a
    # steep but flat surface is no edge).
    lo, hi = _window_range(np.where(np.isnan(z), 1e3, z))
    at_edge = (_inverse_depth_jump(z) > noise.edge_jump / np.nan_to_num(z, nan=1.0) ** 2) & (
        ~background
    )
    flying = at_edge & (rng.uniform(size=z.shape) < noise.flying_probability)
    far = np.where(hi >= 1e3, lo + 5 * noise.edge_jump, hi)  # background edge: fly outwards
    mix = rng.uniform(size=z.shape)
    measured = np.where(flying, lo + mix * (far - lo), measured)

    # A depth edge is not a grazing surface (its finite differences only look like one).
    hole = (rng.uniform(size=z.shape) < p_grazing) & ~at_edge
    hole |= (luminance > noise.specular_luminance) & (
        rng.uniform(size=z.shape) < noise.specular_hole_probability
    )
    hole |= rng.uniform(size=z.shape) < noise.dropout_probability
    measured[hole | background] = np.nan
    return measured
