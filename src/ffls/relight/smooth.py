"""Weights of the photos for single light directions: one N-vector per direction.

Every method here is *linear in the photos*: the image under a unit-irradiance light from d is
``Σᵢ wᵢ(d) · photoᵢ / Eᵢ`` with the same weights for every pixel, so relighting stays one pass
over the field, and a map's weights are ``Σ_texels L Ω w(d_texel)``
(`ffls.relight.weights.map_weights`).

Methods (`DIRECTION_METHODS`):

``voronoi``
    the nearest photo (the paper's box filter, section 6, for a single direction).
``linear``
    barycentric interpolation between the three photos around d (in `ffls.relight.weights`,
    whose `direction_weights`, `light_weights_for` and `map_weights` take every method).
``idw``
    inverse-distance weighting of the k nearest photos by angle, wᵢ ∝ 1 / angleᵢᵖ (Shepard,
    "A two-dimensional interpolation function for irregularly-spaced data", ACM 1968).
``rbf``
    Gaussian radial-basis interpolation on the sphere, w = (K + λI)⁻¹ k(d) with
    K_ij = exp(−∠(dᵢ, d_j)² / 2σ²) (kernel ridge regression).
``ptm``
    least-squares polynomial texture map: the biquadratic in the light's projection (lu, lv)
    of Malzbender, Gelb & Wolters, "Polynomial Texture Maps", SIGGRAPH 2001, eq. 2.
``hsh``
    least-squares hemispherical harmonics of order 3 (9 terms; Gautron, Křivánek, Pattanaik &
    Bouatouch, "A novel hemispherical basis for accurate modeling of light and reflectance
    functions", EGSR 2004), the basis RTIBuilder's ``.rti`` files use.

Smooth bases are evaluated in the RTI (``.lp``) frame, `ffls.conventions.stage_to_rti`, so that
their coefficients are those RTI viewers expect.
"""

from __future__ import annotations

from math import factorial, pi, sqrt

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import lpmv

from ffls.conventions import normalize, stage_to_rti, tangent_basis

DIRECTION_METHODS = ("voronoi", "linear", "idw", "rbf", "ptm", "hsh")
IDW_NEIGHBOURS = 6
IDW_POWER = 3.0
RBF_SIGMA_DEG = 15.0
RBF_RIDGE = 1e-2
LSQ_RIDGE = 1e-3  # relative to the mean diagonal of BᵀB: keeps a thin light set solvable


# --------------------------------------------------------------------------------------------
# Bases (RTI frame)
# --------------------------------------------------------------------------------------------


def ptm_terms(directions_rti: ArrayLike) -> NDArray[np.float64]:
    """(Q, 6) PTM terms (lu², lv², lu·lv, lu, lv, 1) of unit RTI-frame directions (Malzbender
    et al. 2001, eq. 2: L(u, v; lu, lv) = a0 lu² + a1 lv² + a2 lu lv + a3 lu + a4 lv + a5)."""
    d = np.atleast_2d(np.asarray(directions_rti, dtype=np.float64))
    u, v = d[:, 0], d[:, 1]
    return np.stack([u * u, v * v, u * v, u, v, np.ones_like(u)], axis=1)


def hsh_terms(directions_rti: ArrayLike, order: int = 3) -> NDArray[np.float64]:
    """(Q, order²) hemispherical harmonics H_l^m, l < order, of unit RTI-frame directions.

    H_l^m(θ, φ) = K_l^m P_l^|m|(2 cos θ − 1) · (cos |m|φ for m < 0, 1 for m = 0, sin mφ for
    m > 0), K_l^m = sqrt((2l + 1)(l − |m|)! / (2π (l + |m|)!)), times √2 for m ≠ 0 (Gautron et
    al. 2004, eq. 5), term l² + l + m, with the signs of RTIViewer's HSH ``.rti`` evaluation
    (no Condon–Shortley phase; −1 for even m ≠ 0), so coefficients read and written in ``.rti``
    files mean the same.  θ from the RTI z (the camera), φ = atan2(y, x); directions below the
    horizon are taken at θ = 90°.
    """
    d = np.atleast_2d(np.asarray(directions_rti, dtype=np.float64))
    x = np.clip(d[:, 2], 0.0, 1.0)
    phi = np.arctan2(d[:, 1], d[:, 0])
    cols = []
    for ell in range(order):
        for m in range(-ell, ell + 1):
            am = abs(m)
            k = sqrt((2 * ell + 1) * factorial(ell - am) / (2 * pi * factorial(ell + am)))
            p = lpmv(am, ell, 2 * x - 1) * (-1.0) ** am  # scipy includes the (−1)^m phase
            trig = np.cos(am * phi) if m < 0 else np.sin(am * phi) if m > 0 else 1.0
            sign = -1.0 if am and am % 2 == 0 else 1.0  # the signs RTIViewer evaluates
            cols.append(sign * k * (sqrt(2.0) if m else 1.0) * p * trig)
    return np.stack(cols, axis=1)


def basis_terms(name: str, directions_stage: ArrayLike) -> NDArray[np.float64]:
    """(Q, M) terms of basis ``"ptm"`` or ``"hsh"`` (order 3) at stage-frame directions."""
    d = stage_to_rti(normalize(np.atleast_2d(np.asarray(directions_stage, dtype=np.float64))))
    if name == "ptm":
        return ptm_terms(d)
    if name == "hsh":
        return hsh_terms(d, 3)
    raise ValueError(f"unknown basis {name!r}; expected 'ptm' or 'hsh'")


def least_squares_operator(terms: NDArray[np.float64],
                           ridge: float = LSQ_RIDGE) -> NDArray[np.float64]:
    """(M, N) F with coefficients = F @ values: ridge least squares (BᵀB + λ tr/M I)⁻¹ Bᵀ."""
    a = terms.T @ terms
    a = a + ridge * np.trace(a) / len(a) * np.eye(len(a))
    return np.linalg.solve(a, terms.T)


# --------------------------------------------------------------------------------------------
# Weights for directions
# --------------------------------------------------------------------------------------------


def _angles(lights: NDArray[np.float64], queries: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.arccos(np.clip(queries @ lights.T, -1.0, 1.0))  # (Q, N) radians


def direction_weights(light_directions: ArrayLike, query_directions: ArrayLike,
                      method: str = "linear") -> NDArray[np.float64]:
    """(Q, N) weights of N photos for Q single light directions.

    Parameters
    ----------
    light_directions : (N, 3) array_like — the photos' light directions, stage frame.
    query_directions : (Q, 3) array_like — directions to render, stage frame.
    method : one of `DIRECTION_METHODS` but ``"linear"`` (whose triangulation lives in
        `ffls.relight.weights`; `ffls.relight.weights.direction_weights` takes every method).

    Returns
    -------
    (Q, N) float64 — row q gives the image under a unit-irradiance light from query q as
    ``Σᵢ w[q, i] · photoᵢ / Eᵢ``.  Rows of voronoi / linear / idw sum to 1.
    """
    lights = normalize(np.atleast_2d(np.asarray(light_directions, dtype=np.float64)))
    q = normalize(np.atleast_2d(np.asarray(query_directions, dtype=np.float64)))
    n = len(lights)
    if method == "voronoi":
        w = np.zeros((len(q), n))
        w[np.arange(len(q)), np.argmax(q @ lights.T, axis=1)] = 1.0
        return w
    if method == "idw":
        ang = _angles(lights, q)
        k = min(IDW_NEIGHBOURS, n)
        near = np.argsort(ang, axis=1)[:, :k]
        a = np.take_along_axis(ang, near, axis=1)
        raw = 1.0 / np.maximum(a, 1e-9) ** IDW_POWER
        exact = a[:, :1] < 1e-9  # a query on a photo's direction is that photo
        raw = np.where(exact, np.eye(1, k), raw)
        w = np.zeros((len(q), n))
        np.put_along_axis(w, near, raw / raw.sum(axis=1, keepdims=True), axis=1)
        return w
    if method == "rbf":
        s2 = 2 * np.radians(RBF_SIGMA_DEG) ** 2
        kmat = np.exp(-_angles(lights, lights) ** 2 / s2)
        kq = np.exp(-_angles(lights, q) ** 2 / s2)
        return np.linalg.solve(kmat + RBF_RIDGE * np.eye(n), kq.T).T
    if method in ("ptm", "hsh"):
        return basis_terms(method, q) @ least_squares_operator(basis_terms(method, lights))
    raise ValueError(f"unknown method {method!r}; expected one of {DIRECTION_METHODS}")


def disc_samples(direction: ArrayLike, radius_deg: float, count: int = 64,
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Directions filling a disc light (a cone of half-angle `radius_deg` around `direction`)
    and their solid angles, for a light of constant radiance over the disc.

    Returns
    -------
    directions : (S, 3) float — unit vectors, the frame of `direction` (spiral points, equal
        solid angle each: uniform in cos of the angle from the axis).
    solid_angles : (S,) float — steradians; they sum to 2π (1 − cos radius).
    """
    axis = normalize(np.asarray(direction, dtype=np.float64))
    alpha = np.radians(radius_deg)
    i = np.arange(count) + 0.5
    cos_t = 1.0 - (i / count) * (1.0 - np.cos(alpha))
    sin_t = np.sqrt(np.clip(1.0 - cos_t * cos_t, 0.0, None))
    phi = i * pi * (3.0 - sqrt(5.0))  # golden angle
    e1, e2 = tangent_basis(axis)
    dirs = (cos_t[:, None] * axis + sin_t[:, None] * (np.cos(phi)[:, None] * e1
                                                        + np.sin(phi)[:, None] * e2))
    return dirs, np.full(count, 2 * pi * (1.0 - np.cos(alpha)) / count)
