"""Light layouts of the virtual light stage: where the lamp is for each photo.

A layout is a list of unit directions from the scene centre towards the light, in the stage
frame (``docs/conventions.md``), and a distance per direction (used by point and area lights;
a directional light uses the direction only).

``grid``
    The virtual set-up of the paper's table 1 (Masselus et al. 2002, §5): θ = 0, 10, …, 70° from
    the zenith × φ = 0, 20, …, 180° from the camera direction — 80 photos, φ-major (one table row
    after the other), so the θ = 0 column repeats the zenith ten times, as the table does.
``fibonacci N``
    N directions spread uniformly over the upper hemisphere: the spherical Fibonacci lattice
    (González 2010, "Measurement of areas on a sphere using Fibonacci and latitude–longitude
    lattices"), cos θ_i = 1 − (i + ½)/N, φ_i = i · π(3 − √5).
``handheld N``
    A person walking around the table with the lamp (§4, "the light source is moved freely"):
    a smooth path that circles the object three or four times (for 200 photos; ∝ √N) while
    the lamp's height sweeps up and down (elevations spread evenly over 10–80°) and its
    distance wanders (1.4–2.5 m), photographed at irregular intervals with
    occasional long pauses, and never between the camera and the object (the photographer
    would be in the picture).
    The gaps it leaves are the under-sampled regions the paper warns about.  Deterministic by
    seed.
``custom``
    Directions (and optionally distances) given by the caller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import ndtr

from ffls import conventions as cv

LAYOUT_NAMES = ("grid", "fibonacci", "handheld", "custom")

GRID_THETA_DEG = tuple(range(0, 71, 10))
GRID_PHI_DEG = tuple(range(0, 181, 20))

# The hand-held path's limits (issue 2): shells of 1.4–2.5 m, elevations 10–80°.
HANDHELD_DISTANCE_M = (1.4, 2.5)
HANDHELD_ELEVATION_DEG = (10.0, 80.0)
# No photo with the lamp between camera and object — |φ| < 25°, below 40° of elevation and
# nearer than 1.9 m (the camera is at 1.6 m): the photographer would be in the picture.  From
# behind the tripod the lamp may shine past the camera.
HANDHELD_FRONT_GAP = (25.0, 40.0, 1.9)


@dataclass(frozen=True)
class LightLayout:
    """Where the light is for each photo.

    Attributes
    ----------
    name : str — the layout's name (one of `LAYOUT_NAMES`).
    directions : (N, 3) float — unit vectors, stage frame, from the scene centre to the light.
    distances : (N,) float — distance of the light from the scene centre (capture units);
        ignored by directional lights.
    """

    name: str
    directions: NDArray[np.float64]
    distances: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.directions.shape[0])

    @property
    def positions(self) -> NDArray[np.float64]:
        """(N, 3) float — light positions, stage frame (direction × distance)."""
        return self.directions * self.distances[:, None]


def grid_directions() -> NDArray[np.float64]:
    """(80, 3) the table-1 grid (paper §5), φ-major, stage frame."""
    phi, theta = np.meshgrid(GRID_PHI_DEG, GRID_THETA_DEG, indexing="ij")
    return cv.direction_from_angles(theta.ravel(), phi.ravel())


def fibonacci_directions(count: int) -> NDArray[np.float64]:
    """(N, 3) the spherical Fibonacci lattice on the upper hemisphere, stage frame.

    Equal-area in cos θ (uniform over the hemisphere): cos θ_i = 1 − (i + ½)/N and
    φ_i = i · π(3 − √5) (the golden angle).
    """
    if count < 1:
        raise ValueError("fibonacci layout needs at least one light")
    i = np.arange(count, dtype=np.float64)
    z = 1.0 - (i + 0.5) / count
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    s = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)


def _smooth_noise(rng: np.random.Generator, t: NDArray, cycles: tuple[float, float],
                  terms: int = 6) -> NDArray:
    """A smooth random function of t ∈ [0, 1] with zero mean and unit standard deviation.

    A sum of sinusoids with random frequencies in `cycles` (per unit t) and amplitudes ∝ 1/f,
    which is what a hand's slow wandering looks like: a few dominant slow swings.
    """
    freqs = rng.uniform(cycles[0], cycles[1], terms)
    phases = rng.uniform(0.0, 2 * np.pi, terms)
    amps = 1.0 / freqs
    f = np.sum(amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * t[None, :] + phases[:, None]),
               axis=0)
    return (f - f.mean()) / max(float(f.std()), 1e-12)


def handheld_layout(count: int, seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A smooth, irregular hand-held path over the upper hemisphere.

    Parameters
    ----------
    count : int — number of photos N.
    seed : int — the path, the shutter times and the gaps follow from it alone.

    Returns
    -------
    directions : (N, 3) float — unit vectors, stage frame.
    distances : (N,) float — metres, within `HANDHELD_DISTANCE_M`.
    """
    if count < 1:
        raise ValueError("handheld layout needs at least one light")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x48414E44]))
    dense = max(64 * count, 4096)
    t = np.linspace(0.0, 1.0, dense)
    # Walking round the table three to four times for 200 photos (a longer shoot walks more:
    # ∝ √N), now faster, now slower (a smooth warp of time), either way round.
    pace = np.sqrt(max(count, 50) / 200.0)
    turns = rng.uniform(3.0, 4.0) * pace * rng.choice([-1.0, 1.0])
    warp = t + 0.04 * _smooth_noise(rng, t, (1.0, 4.0)) * np.sin(np.pi * t)
    phi = rng.uniform(0.0, 360.0) + 360.0 * turns * warp + 12.0 * _smooth_noise(rng, t, (3.0, 12.0))
    # The lamp's height sweeps slowly up and down with a wobble.  The normal CDF of that
    # (about unit-variance) signal is roughly uniform on [0, 1], so elevations spread evenly
    # over 10–80° (a person's reach, not an even cover of the hemisphere's area).
    sweep = np.sin(2 * np.pi * rng.uniform(0.8, 1.6) * pace * t + rng.uniform(0, 2 * np.pi))
    level = ndtr(1.1 * sweep + 0.6 * _smooth_noise(rng, t, (4.0, 14.0)))
    lo, hi = HANDHELD_ELEVATION_DEG
    elev = lo + (hi - lo) * level
    dlo, dhi = HANDHELD_DISTANCE_M
    # tanh keeps the distance smoothly inside its bounds.
    dist = (dlo + dhi) / 2 + (dhi - dlo) / 2 * np.tanh(0.9 * _smooth_noise(rng, t, (1.0, 6.0)))
    phi_wrapped = (phi + 180.0) % 360.0 - 180.0
    gap_phi, gap_elev, gap_dist = HANDHELD_FRONT_GAP
    allowed = ~((np.abs(phi_wrapped) < gap_phi) & (elev < gap_elev) & (dist < gap_dist))
    usable = np.flatnonzero(allowed)
    if usable.size < count:
        usable = np.arange(dense)
    # Shutter times: irregular intervals and, now and then, a long pause (a gap in the path).
    intervals = rng.gamma(2.0, 1.0, count) * np.where(rng.random(count) < 0.04, 6.0, 1.0)
    times = np.cumsum(intervals)
    times = (times - times[0]) / max(float(times[-1] - times[0]), 1e-12)
    # Strictly increasing sample indices: no two photos at exactly the same place.
    idx = np.round(times * (usable.size - count)).astype(int) + np.arange(count)
    pick = usable[np.clip(idx, 0, usable.size - 1)]
    directions = cv.direction_from_angles(90.0 - elev[pick], phi[pick])
    return directions, dist[pick].astype(np.float64)


def light_layout(name: str, count: int | None = None, seed: int = 0, distance: float = 2.0,
                 directions: ArrayLike | None = None,
                 distances: ArrayLike | None = None) -> LightLayout:
    """Build a light layout by name.

    Parameters
    ----------
    name : str — ``"grid"``, ``"fibonacci"``, ``"handheld"`` or ``"custom"``.
    count : int, optional — number of lights; required for fibonacci and handheld, must be
        absent or 80 for grid.
    seed : int — for ``handheld``.
    distance : float — light distance for grid, fibonacci and custom (capture units).
    directions : (N, 3) array_like, optional — for ``custom``: stage frame, towards the light
        (normalised here).
    distances : (N,) array_like, optional — for ``custom``: per-light distances.

    Returns
    -------
    LightLayout
    """
    if name == "grid":
        if count is not None and count != len(GRID_THETA_DEG) * len(GRID_PHI_DEG):
            raise ValueError("the grid layout has 80 lights; give no count")
        d = grid_directions()
        r = np.full(len(d), float(distance))
    elif name == "fibonacci":
        if count is None:
            raise ValueError("the fibonacci layout needs a count")
        d = fibonacci_directions(int(count))
        r = np.full(len(d), float(distance))
    elif name == "handheld":
        if count is None:
            raise ValueError("the handheld layout needs a count")
        d, r = handheld_layout(int(count), seed)
    elif name == "custom":
        if directions is None:
            raise ValueError("the custom layout needs directions")
        d = cv.normalize(np.atleast_2d(np.asarray(directions, dtype=np.float64)))
        if d.ndim != 2 or d.shape[1] != 3 or len(d) == 0:
            raise ValueError("custom directions must be an (N, 3) array with N ≥ 1")
        if np.any(np.linalg.norm(d, axis=1) == 0):
            raise ValueError("custom directions must be non-zero")
        if count is not None and count != len(d):
            raise ValueError(f"count {count} differs from the {len(d)} custom directions")
        if distances is None:
            r = np.full(len(d), float(distance))
        else:
            r = np.broadcast_to(np.asarray(distances, dtype=np.float64), (len(d),)).copy()
    else:
        raise ValueError(f"unknown layout {name!r} (choose from {', '.join(LAYOUT_NAMES)})")
    if np.any(r <= 0) or not np.all(np.isfinite(r)):
        raise ValueError("light distances must be positive")
    return LightLayout(name, np.ascontiguousarray(d), np.ascontiguousarray(r))
