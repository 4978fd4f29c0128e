"""Ordinary kriging on the sphere of light directions, and the lamp's intensity per photo.

*Kriging* (``--filter kriging``, the default of ``ffls relight --direction``).  The image under a
light from direction q is predicted as Σᵢ wᵢ Iᵢ, with the weights of ordinary kriging
(Matheron, "Principles of geostatistics", Econ. Geol. 58, 1963; Cressie, "Statistics for
spatial data", 1993, §3.2) for the variogram γ(θ) = θ, θ the great-circle angle between two
light directions:

    [ Γ  1 ] [ w ]   [ γ(q) ]
    [ 1ᵀ 0 ] [ μ ] = [  1   ],     Γᵢⱼ = θ(dᵢ, dⱼ),  γ(q)ᵢ = θ(dᵢ, q).

This is the limit ℓ → ∞ of the exponential covariance exp(−θ/ℓ), which is positive definite
on the sphere with the great-circle distance for every ℓ (Gneiting, "Strictly and
non-strictly positive definite functions on spheres", Bernoulli 19(4), 2013, table 1), so θ is
conditionally negative definite there and the system is regular for distinct directions.  The
weights do not depend on a scale of γ: the method has no parameter.  They sum to 1 (a
constant is reproduced), the prediction at a photo's own direction is that photo, and they are
one N-vector per direction shared by every pixel — linear in the photos.  Unlike a blend of
the nearest photos (idw) the weights may be negative, which lets a highlight peak between
photos instead of being averaged away.

*Level and pattern.*  The photos' overall brightness varies far more with the light's
direction (and a hand-held lamp's distance) than their pattern does, and negative weights
would extrapolate that variation.  So the method interpolates each photo divided by its
level ℓᵢ (`photo_levels`) and multiplies by the level at q, interpolated the same way in
log: image(q) = exp(Σᵢ wᵢ(q) log ℓᵢ) · Σᵢ wᵢ(q) Iᵢ / ℓᵢ.  Once the levels are known this is
still one weight per photo, wᵢ(q) ℓ(q) / ℓᵢ, and at a photo's own direction it is that photo.

*Leave-one-out* weights of kriging come in closed form from one inverse (Rippa, "An algorithm
for selecting a good value for the parameter c in radial basis function interpolation", Adv.
Comput. Math. 11, 1999): with B the top-left N×N block of the inverse of the system matrix,
the prediction of photo i from the others is Iᵢ − (B I)ᵢ / Bᵢᵢ.

*Levels.*  Each photo i is given a gain sᵢ (a hand-held lamp's intensity times the image's
overall response to that direction).  With u = 1/s the
photos u_j I_j should be predictable from each other; the gains minimise the total
leave-one-out residual Σᵢ ‖uᵢ Iᵢ − Σⱼ Wᵢⱼ uⱼ Iⱼ‖² subject to Σᵢ uᵢ² ‖Iᵢ‖² = 1 — a quadratic form
in u whose minimiser is the eigenvector of the smallest eigenvalue of the generalised
symmetric problem M u = λ D u, M = ((1 − W)ᵀ(1 − W)) ∘ (I Iᵀ), D = diag(‖Iᵢ‖²).  W is a
*smooth* predictor, Shepard's inverse-square-angle blend of all the other photos (Shepard, "A
two-dimensional interpolation function for irregularly-spaced data", ACM 1968): a gain has
to be told apart from the response's own variation between neighbours, and a smooth W leaves
the sharp variation (highlights) out of the gains.  Measured in docs/benchmarks.md (RTI).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize

KRIGING_METHODS = ("kriging",)
SHEPARD_POWER = 2.0


def _angles(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.arccos(np.clip(a @ b.T, -1.0, 1.0))


def _system(lights: NDArray[np.float64]) -> NDArray[np.float64]:
    n = len(lights)
    a = np.zeros((n + 1, n + 1))
    a[:n, :n] = _angles(lights, lights)
    a[:n, n] = a[n, :n] = 1.0
    return a


def _units(directions: ArrayLike) -> NDArray[np.float64]:
    d = normalize(np.atleast_2d(np.asarray(directions, dtype=np.float64)))
    if d.ndim != 2 or d.shape[1] != 3 or len(d) < 2:
        raise ValueError(f"kriging needs (N ≥ 2, 3) directions, got shape {d.shape}")
    return d


def kriging_weights(light_directions: ArrayLike,
                    query_directions: ArrayLike) -> NDArray[np.float64]:
    """(Q, N) ordinary-kriging weights of N photos for Q directions (module docstring).

    Parameters
    ----------
    light_directions : (N, 3) — the photos' light directions (any frame, any length > 0).
    query_directions : (Q, 3) — directions to predict, same frame.

    Returns
    -------
    (Q, N) float64 — rows sum to 1; a query on a photo's direction gives that photo alone.
    Photos with the same direction share its weight (least-squares solve of the then singular
    system).
    """
    lights = _units(light_directions)
    q = normalize(np.atleast_2d(np.asarray(query_directions, dtype=np.float64)))
    n = len(lights)
    rhs = np.ones((n + 1, len(q)))
    rhs[:n] = _angles(lights, q)
    a = _system(lights)
    try:
        sol = np.linalg.solve(a, rhs)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(a, rhs, rcond=None)[0]
    return sol[:n].T


def kriging_loo_weights(light_directions: ArrayLike) -> NDArray[np.float64]:
    """(N, N) W: row i predicts photo i by kriging from the others (W[i, i] = 0; Rippa 1999)."""
    lights = _units(light_directions)
    n = len(lights)
    b = np.linalg.pinv(_system(lights))[:n, :n]
    return np.eye(n) - b / np.diag(b)[:, None]


def shepard_loo_weights(light_directions: ArrayLike,
                        power: float = SHEPARD_POWER) -> NDArray[np.float64]:
    """(N, N) W: row i blends all the other photos by 1 / angleᵖ (Shepard 1968), W[i, i] = 0."""
    lights = _units(light_directions)
    ang = _angles(lights, lights)
    np.fill_diagonal(ang, np.inf)
    w = 1.0 / np.maximum(ang, 1e-9) ** power
    return w / w.sum(axis=1, keepdims=True)


def joint_intensities(values: ArrayLike, directions: ArrayLike,
                      loo: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """(N,) relative intensity of each photo (geometric mean 1), see the module docstring.

    Parameters
    ----------
    values : (N, P) — the photos' linear values (e.g. the mean of RGB), any pixel subset.
    directions : (N, 3) — their light directions.
    loo : (N, N) leave-one-out predictor (default: `shepard_loo_weights` of `directions`).
    """
    x = np.asarray(values, dtype=np.float64)
    w = shepard_loo_weights(directions) if loo is None else loo
    a = np.eye(len(x)) - w
    gram = x @ x.T
    d = np.diag(gram).copy()
    if np.any(d <= 0):
        raise ValueError("every photo needs some signal to estimate its intensity")
    _, vecs = scipy.linalg.eigh((a.T @ a) * gram, np.diag(d), subset_by_index=[0, 0])
    u = np.abs(vecs[:, 0])
    u = np.maximum(u, 1e-12 * u.max())  # a photo the fit cannot place keeps a finite gain
    log_s = -np.log(u)
    return np.exp(log_s - log_s.mean())


def photo_levels(values: ArrayLike, directions: ArrayLike) -> NDArray[np.float64]:
    """(N,) each photo's level ℓ (geometric mean 1): `joint_intensities` with Shepard's blend."""
    return joint_intensities(values, directions)


def level_kriging_weights(light_directions: ArrayLike, levels: ArrayLike,
                          query_directions: ArrayLike) -> NDArray[np.float64]:
    """(Q, N) weights wᵢ(q) ℓ(q) / ℓᵢ of the level-and-pattern kriging (module docstring).

    Parameters
    ----------
    light_directions : (N, 3) — the photos' light directions.
    levels : (N,) — their levels (`photo_levels`), > 0.
    query_directions : (Q, 3).
    """
    w = kriging_weights(light_directions, query_directions)
    lv = np.asarray(levels, dtype=np.float64)
    return w * np.exp(w @ np.log(lv))[:, None] / lv[None, :]


def disc_kriging_weights(light_directions: ArrayLike, levels: ArrayLike, direction: ArrayLike,
                         light_size_deg: float = 0.0) -> NDArray[np.float64]:
    """(N,) `level_kriging_weights` for one distant light of unit irradiance from `direction`.

    With ``light_size_deg > 0`` a disc light of that angular radius and constant radiance
    1 / (π sin² radius), as `ffls.relight.weights.light_weights_for` does for the other methods.
    """
    from ffls.relight.smooth import disc_samples

    if light_size_deg <= 0:
        return level_kriging_weights(light_directions, levels,
                                     np.asarray(direction, float)[None])[0]
    dirs, omega = disc_samples(direction, light_size_deg)
    radiance = 1.0 / (np.pi * np.sin(np.radians(light_size_deg)) ** 2)
    return (radiance * omega) @ level_kriging_weights(light_directions, levels, dirs)
