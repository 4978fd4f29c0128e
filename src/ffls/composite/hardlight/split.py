"""The hard light split off a light map: its small bright sources as discs.

Texels much brighter than the map's median whose connected group covers less solid angle than
one capture cell (2π / N) are the hard light (`split_concentrated`); the rest of the map is
relit as before.  Each group becomes a uniform disc with its energy, centroid and second
moment (`source_discs`), sampled by `ffls.relight.smooth.disc_samples` (`source_samples`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ffls import conventions as cv
from ffls.relight.envmap import EnvMap

DEFAULT_RADIANCE_RATIO = 20.0


@dataclass
class HardLight:
    """The concentrated part of a light map.

    Attributes
    ----------
    directions : (T, 3) float64 — its texels' unit directions, stage frame.
    energy : (T, 3) float64 — their radiance × solid angle (RGB).
    solid_angles : (T,) float64 — steradians.
    group : (T,) int — which source (connected group of texels) each texel belongs to.
    rest : EnvMap — the map with those texels set to zero.
    fraction : float — the hard light's share of the map's (upper hemisphere) energy.
    """

    directions: NDArray[np.float64]
    energy: NDArray[np.float64]
    solid_angles: NDArray[np.float64]
    group: NDArray[np.int64]
    rest: EnvMap
    fraction: float


def split_concentrated(env: EnvMap, max_solid_angle: float,
                       radiance_ratio: float = DEFAULT_RADIANCE_RATIO,
                       domain: str = "upper") -> HardLight:
    """Split `env` into its small bright sources and the rest.

    A texel belongs to a hard light when its radiance (RGB sum) exceeds `radiance_ratio` × the
    median over the domain and its 8-connected group of such texels subtends less than
    `max_solid_angle` (e.g. one capture cell, 2π / N, so that only sources the capture cannot
    resolve are taken out; a ceiling panel larger than a cell stays in the map).

    Parameters
    ----------
    env : the light map (any layout; groups are found in its pixel grid).
    max_solid_angle : steradians.
    """
    from scipy import ndimage

    frac = env.domain_mask(domain)
    lum = env.pixels.sum(axis=-1) * (frac > 0)
    inside = lum[frac > 0]
    med = float(np.median(inside)) if inside.size else 0.0
    bright = lum > radiance_ratio * max(med, 1e-12)
    labels, n = ndimage.label(bright, structure=np.ones((3, 3)))
    omega = env.solid_angles * frac
    keep = np.zeros_like(bright)
    if n:
        area = ndimage.sum(omega, labels, index=np.arange(1, n + 1))
        small = np.flatnonzero(area < max_solid_angle) + 1
        keep = np.isin(labels, small)
    energy = env.pixels.astype(np.float64) * omega[..., None]
    total = float(energy.sum())
    rest_px = env.pixels.copy()
    rest_px[keep] = 0.0
    rest = dataclasses.replace(env, pixels=rest_px)
    e = energy[keep]
    _, group = np.unique(labels[keep], return_inverse=True)
    return HardLight(env.directions[keep].copy(), e, omega[keep].copy(), group.ravel(), rest,
                     float(e.sum() / total) if total > 0 else 0.0)


@dataclass
class Source:
    """One hard light as a disc: centre (3,), angular radius (degrees), energy (3,) = ∫ L dΩ."""

    centre: NDArray[np.float64]
    radius_deg: float
    energy: NDArray[np.float64]


def source_discs(light: HardLight) -> list[Source]:
    """Each group of texels as a uniform disc with the same energy, centroid and spread.

    The map's texels are coarser than a sun, so the disc is estimated from them: its centre
    is the energy-weighted mean direction, and its radius ρ from the energy-weighted second
    moment of the texel centres about it, σ², less what grouping into texels adds to it
    (Sheppard's correction, Δ²/12 per axis for texels of solid angle Δ²): a uniform disc
    has a second moment ρ²/2.
    """
    out = []
    for g in np.unique(light.group):
        sel = light.group == g
        d, e, om = light.directions[sel], light.energy[sel], light.solid_angles[sel]
        wt = e.sum(axis=1)
        c = cv.normalize(wt @ d)
        theta2 = np.radians(cv.angle_between_deg(d, c[None])) ** 2
        tot = max(float(wt.sum()), 1e-300)
        second = max(float(wt @ theta2) / tot - float(wt @ (om / 6.0)) / tot, 0.0)
        out.append(Source(c, float(np.degrees(np.sqrt(2.0 * second))), e.sum(axis=0)))
    return out


def source_samples(light: HardLight, count: int = 32
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Directions (S, 3) filling each source's disc (`source_discs`) and their energies (S, 3)."""
    from ffls.relight.smooth import disc_samples

    dirs, energy = [], []
    for src in source_discs(light):
        d, om = disc_samples(src.centre, max(src.radius_deg, 1e-3), count)
        dirs.append(d)
        energy.append(np.repeat(src.energy[None] / count, count, axis=0))
    return np.concatenate(dirs), np.concatenate(energy)
