"""The floor bounce's shape on a sphere (see `ffls.lights.model`): the view factor of the lit
floor from each pixel's footprint, less the sphere's own shadow."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import normalize
from ffls.lights.spheres import SpherePixels

FloatArray = NDArray[np.float64]


def _tangent_basis(d: FloatArray) -> tuple[FloatArray, FloatArray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = normalize(np.cross(d, helper))
    return e1, np.cross(d, e1)


def bounce_factor(
    sp: SpherePixels,
    up: NDArray,
    center: NDArray | None = None,
    radius: float | None = None,
    light: NDArray | None = None,
    n_rings: int = 6,
    n_sectors: int = 16,
) -> FloatArray:
    """(M,) how much of the lit floor each pixel's footprint sees (the floor bounce's shape).

    The view factor of the whole floor plane below from a surface point with normal N is
    (1 − N·up)/2 (the sphere-to-plane form factor, Sillion & Puech 1994).  When `light` is
    given, the part of the floor in the sphere's own shadow sends nothing back, and its form
    factor is subtracted: the shadow of a sphere resting on the floor under a light from L
    is the ellipse where the cylinder of radius R about the axis through C along L meets the
    floor (semi-axes R/(L·up) along L's horizontal direction and R across), integrated by
    equal-area samples, dF = max(0, N·(x − P)) ((P − x)·up) / (π |x − P|⁴) dA.  The shadow is
    what the lower half of a sphere sees most of, so a uniform floor overstates the bounce
    there by up to a half.

    Parameters
    ----------
    sp : SpherePixels; up : (3,) — camera frame.
    center, radius : the sphere (needed with `light`).
    light : (3,) unit direction towards the light from the sphere, camera frame, optional.
    """
    up = np.asarray(up, dtype=np.float64)
    uniform = np.einsum("ms,s->m", 0.5 * (1.0 - sp.normals @ up), sp.weights)
    if light is None or center is None or radius is None:
        return uniform
    L = normalize(light)
    lu = float(L @ up)
    if lu <= 0.02:
        return uniform  # a light at the horizon lights no floor (and the factor is unused)
    C = np.asarray(center, dtype=np.float64)
    S0 = C - (radius / lu) * L  # shadow centre on the floor plane (x − C)·up = −R
    horizontal = L - lu * up
    u1 = normalize(horizontal) if np.linalg.norm(horizontal) > 1e-9 else _tangent_basis(up)[0]
    u2 = np.cross(up, u1)
    a, b = radius / lu, radius
    rho = np.sqrt((np.arange(n_rings) + 0.5) / n_rings)
    phi = 2 * np.pi * (np.arange(n_sectors) + 0.5) / n_sectors
    rr, pp = np.meshgrid(rho, phi, indexing="ij")
    X = (S0[None] + (a * rr * np.cos(pp)).reshape(-1, 1) * u1[None]
         + (b * rr * np.sin(pp)).reshape(-1, 1) * u2[None])          # (Q, 3)
    dA = np.pi * a * b / X.shape[0]
    P = np.einsum("msk,s->mk", sp.points, sp.weights)                # (M, 3)
    N = normalize(np.einsum("msk,s->mk", sp.normals, sp.weights))
    # With v = X − P: ‖v‖² = ‖X‖² − 2 P·X + ‖P‖², N·v = N·X − N·P, −v·up = P·up − X·up — two
    # (M, 3) × (3, Q) products instead of (M, Q) arrays per component (the light fits call
    # this a score of times a photo).
    r2 = (P * P).sum(axis=1)[:, None] - 2.0 * (P @ X.T) + (X * X).sum(axis=1)[None, :]
    cos_p = N @ X.T
    cos_p -= (N * P).sum(axis=1)[:, None]
    np.maximum(cos_p, 0.0, out=cos_p)
    cos_x = np.maximum((P @ up)[:, None] - (X @ up)[None, :], 0.0)
    cos_p *= cos_x
    cos_p /= r2 * r2
    shadow = cos_p.sum(axis=1) * (dA / np.pi)
    return np.maximum(uniform - shadow, 0.0)


class BounceShapes:
    """`bounce_factor` of each sphere, computed once for lights within `tol_deg` of one another.

    The shadow part moves with the light, but over a fraction of a degree (the single-sphere
    fit, the joint fit and its second pass of one photo) it moves the bounce by a few 10⁻⁴ of
    itself, far below the bounce's own model error; the integral is the light fits' largest
    cost at 12 MP.  One instance per photo (a handful of spheres, a few lights each).
    """

    def __init__(self, tol_deg: float = 0.25) -> None:
        self.cos_tol = float(np.cos(np.radians(tol_deg)))
        self._known: list[tuple[SpherePixels, FloatArray, FloatArray]] = []

    def get(self, sp: SpherePixels, up: NDArray, center: NDArray | None, radius: float | None,
            light: NDArray | None) -> FloatArray:
        """`bounce_factor(sp, up, center, radius, light)`, reused when already known."""
        if light is None or center is None or radius is None:
            return bounce_factor(sp, up)
        L = normalize(np.asarray(light, dtype=np.float64))
        for held, L0, F in self._known:
            if held is sp and float(L0 @ L) >= self.cos_tol:
                return F
        F = bounce_factor(sp, up, center, radius, L)
        self._known.append((sp, L, F))
        return F
