"""Pixel footprints: where a pixel's value comes from, as sub-pixel rays and their weights.

Masselus et al. 2002, section 5 gives every sphere pixel one normal; ffls samples each pixel's
normal by sub-pixel rays (`Footprint`), so that the shading model can average over the pixel as
the sensor does: a box-filtered sensor pixel (`box_footprint`), a renderer's Gaussian
reconstruction filter (`gaussian_footprint`), or the one ray through its centre (``"center"``).
The rays themselves are cast by `ffls.lights.sphere_pixels`.

Offsets in pixels from the pixel centre (u right, v down); the weights sum to 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Footprint:
    """Where a pixel's value comes from: sub-pixel offsets and their weights.

    Attributes
    ----------
    offsets : (S, 2) float — (du, dv) in pixels from the pixel centre.
    weights : (S,) float — sum to 1.
    name : str — e.g. ``"box4"``, for cache keys and reports.
    """

    offsets: FloatArray
    weights: FloatArray
    name: str

    @property
    def reach(self) -> float:
        """Largest distance (pixels) of a sub-ray from the pixel centre."""
        return float(np.max(np.abs(self.offsets))) if len(self.offsets) else 0.0


def box_footprint(n: int = 4) -> Footprint:
    """n × n sub-rays on a regular grid over the pixel square (a box-filtered sensor pixel)."""
    g = (np.arange(n) + 0.5) / n - 0.5
    du, dv = np.meshgrid(g, g, indexing="xy")
    offsets = np.stack([du.ravel(), dv.ravel()], axis=-1)
    return Footprint(offsets, np.full(n * n, 1.0 / (n * n)), f"box{n}")


def gaussian_footprint(sigma: float = 0.5, n: int = 6, radius: float | None = None) -> Footprint:
    """n × n sub-rays over ±radius (default 2σ) weighted by a Gaussian of std σ pixels.

    Matches a renderer's Gaussian reconstruction filter (Mitsuba's default has σ = 0.5 px).
    """
    radius = 2.0 * sigma if radius is None else radius
    g = ((np.arange(n) + 0.5) / n - 0.5) * 2.0 * radius
    du, dv = np.meshgrid(g, g, indexing="xy")
    offsets = np.stack([du.ravel(), dv.ravel()], axis=-1)
    w = np.exp(-0.5 * np.sum(offsets**2, axis=1) / sigma**2)
    return Footprint(offsets, w / w.sum(), f"gauss{sigma:g}x{n}")


def footprint_from_name(name: str) -> Footprint:
    """``"box4"``, ``"center"`` (one ray) or ``"gauss0.5x6"`` → `Footprint`."""
    try:
        if name == "center":
            return Footprint(np.zeros((1, 2)), np.ones(1), "center")
        if name.startswith("box"):
            return box_footprint(int(name[3:]))
        if name.startswith("gauss"):
            sigma, n = name[5:].split("x")
            return gaussian_footprint(float(sigma), int(n))
    except ValueError:
        pass
    raise ValueError(f"unknown pixel footprint {name!r} (use box4, center or gauss0.5x6)")
