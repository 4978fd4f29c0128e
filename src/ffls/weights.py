"""Weights of the linear combination: ∫ L dΩ over each light direction's angular Voronoi cell.

Paper section 6: every texel of the light map is given to the closest light direction by *angle*
(the angular Voronoi diagram on the sphere), and the weight of a photo is the incident light
integrated over its cell, each texel counted with its own solid angle.  We do exactly that, per
texel and on the sphere: nearest-by-angle equals nearest-by-chord on unit vectors, so a KD-tree on
the unit vectors (scipy ``cKDTree``) finds every texel's cell, and the weights are sums of
L · Ω per RGB channel (``numpy.bincount``).  There is no planar Voronoi diagram in pixel space,
hence no seam at the lat-long wrap and no distortion at the poles, and the weights sum to the
map's integral over the domain (energy is conserved).

The assignment is kept separate from the integration (`assign_texels` → `integrate`) so that a
smooth kernel — the Gaussian filters the paper's conclusion suggests — can later replace the
one-hot assignment behind the same `light_weights` signature.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ffls.envmap import DOMAINS, EnvMap

METHODS = ("voronoi",)


@dataclass(frozen=True)
class Assignment:
    """Which light direction's cell each texel of a domain falls in.

    Attributes
    ----------
    labels : (M,) int64 — index of the nearest light (by angle) for each domain texel.
    texel_index : (M,) int64 — flat index of those texels in the map (row-major H×W).
    solid_angles : (M,) float64 — steradians of each texel inside the domain.
    n_lights : int
    shape : (H, W) of the map.
    """

    labels: NDArray[np.int64]
    texel_index: NDArray[np.int64]
    solid_angles: NDArray[np.float64]
    n_lights: int
    shape: tuple[int, int]

    def cell_solid_angles(self) -> NDArray[np.float64]:
        """(N,) float64 — solid angle of each cell within the domain (sr)."""
        return np.bincount(self.labels, weights=self.solid_angles, minlength=self.n_lights)

    def label_image(self, fill: int = -1) -> NDArray[np.int64]:
        """(H, W) int64 — cell index of each texel, `fill` outside the domain."""
        out = np.full(self.shape[0] * self.shape[1], fill, dtype=np.int64)
        out[self.texel_index] = self.labels
        return out.reshape(self.shape)


def _unit_lights(light_directions: ArrayLike) -> NDArray[np.float64]:
    d = np.atleast_2d(np.asarray(light_directions, dtype=np.float64))
    if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] == 0:
        raise ValueError(f"light directions must be (N, 3) with N ≥ 1, got shape {d.shape}")
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    if not np.all(np.isfinite(d)) or np.any(norm == 0):
        raise ValueError("light directions must be finite and non-zero")
    return d / norm


def assign_texels(light_directions: ArrayLike, env: EnvMap, domain: str = "upper") -> Assignment:
    """Give every texel of the domain to its nearest light direction by angle.

    Parameters
    ----------
    light_directions : (N, 3) array_like — stage frame, need not be unit length.
    env : EnvMap
    domain : ``"upper"`` (z > 0, the default, as in the paper) or ``"full"``.

    Returns
    -------
    Assignment

    Notes
    -----
    For unit vectors ‖a − b‖² = 2 − 2 cos∠(a, b), so the Euclidean nearest neighbour is the
    angular one.  Equal directions share their cell: the first gets it, the others weight 0.
    """
    if domain not in DOMAINS:
        raise ValueError(f"domain must be one of {DOMAINS}, got {domain!r}")
    lights = _unit_lights(light_directions)
    texel_index, dirs, omega = env.domain_texels(domain)
    _, labels = cKDTree(lights).query(dirs, k=1, workers=-1)
    return Assignment(labels.astype(np.int64), texel_index, omega, len(lights), env.shape)


def integrate(assignment: Assignment, env: EnvMap) -> NDArray[np.float64]:
    """(N, 3) float64 — ∫ L dΩ over each cell, per RGB channel (radiance × sr)."""
    values = env.pixels.reshape(-1, 3)[assignment.texel_index]
    return np.stack([np.bincount(assignment.labels, minlength=assignment.n_lights,
                                 weights=values[:, c] * assignment.solid_angles)
                     for c in range(3)], axis=1)


def voronoi_weights(light_directions: ArrayLike, env: EnvMap,
                    domain: str = "upper") -> NDArray[np.float64]:
    """The paper's weights: the light map integrated over each angular Voronoi cell.

    Parameters
    ----------
    light_directions : (N, 3) array_like — unit vectors (or any length), stage frame, towards
        the light; one per accepted photo.
    env : EnvMap — the light map (its rotation already applied).
    domain : ``"upper"`` (default) or ``"full"`` sphere.

    Returns
    -------
    (N, 3) float64 — weight of each photo per RGB channel, in radiance × steradians.  They sum to
    ``env.integral(domain)``.  For a photo taken under a distant light of irradiance E the relit
    image is Σᵢ wᵢ · photoᵢ / Eᵢ.
    """
    return integrate(assign_texels(light_directions, env, domain), env)


def light_weights(light_directions: ArrayLike, env: EnvMap, domain: str = "upper",
                  method: str = "voronoi") -> NDArray[np.float64]:
    """(N, 3) weights of the photos for a light map by the named method (see `METHODS`)."""
    if method == "voronoi":
        return voronoi_weights(light_directions, env, domain)
    raise ValueError(f"unknown weighting method {method!r}; expected one of {METHODS}")


def weights_batch(light_directions: ArrayLike, envs: Sequence[EnvMap], domain: str = "upper",
                  method: str = "voronoi") -> NDArray[np.float64]:
    """(K, N, 3) float64 — the weights of several maps (or rotations of one) at once."""
    return np.stack([light_weights(light_directions, e, domain, method) for e in envs])


def resampled_map(assignment: Assignment, env: EnvMap) -> NDArray[np.float32]:
    """(H, W, 3) float32 — each domain texel replaced by its cell's mean radiance (fig. 8 right).

    This is the light map as the capture can reproduce it; texels outside the domain are zero.
    """
    cell = integrate(assignment, env)
    area = assignment.cell_solid_angles()
    mean = np.divide(cell, area[:, None], out=np.zeros_like(cell), where=area[:, None] > 0)
    out = np.zeros((assignment.shape[0] * assignment.shape[1], 3), dtype=np.float32)
    out[assignment.texel_index] = mean[assignment.labels]
    return out.reshape(assignment.shape + (3,))
