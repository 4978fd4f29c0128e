"""The object's own pixels under the hard light: visibility interpolated between the photos.

Blending the three photos around the sun's direction (`ffls.relight.weights`) gives every
object pixel the *share* of those photos that light it: where a self-shadow's edge (the arch's
on the base, the post's on the blob) passes between their directions, the pixel comes out at a
third or two thirds of its lit value — a shadow drawn two or three times, blurred and in the
wrong place — while under the sun it is either lit or not (bar the sun's own penumbra).

Here a pixel's value under a direction ω is modelled as

    I(ω) = V(ω) · L(ω) + (1 − V(ω)) · D(ω),

with V ∈ {0, 1} the pixel's visibility of the light, L the smooth radiance it has where lit
(shading) and D the level it keeps in the shadow (light bounced onto it).  Each of the K photos
nearest the source classifies the pixel as lit or shadowed (`lit_labels`: its value against a
robust log-linear fit of the pixel's lit values in the tangent plane of directions, an upper
envelope; highlights are taken out first, `ffls.composite.hardlight.highlights`; the label is
fractional where the value lies between the shadow level and the lit fit, a pixel the shadow's
edge crosses).  The boundary between the two classes is taken to be a straight line in the
gnomonic tangent plane (a great circle), and V at each of the source's sample directions is its
posterior probability of lying on the lit side over all lines, each weighted by how well it
explains the photos' labels (`posterior_visibility`) — the squared-error optimal estimate; a
single fitted line (logistic regression) is sure of its side next to the boundary, and wrong
there about half the time.  L and D are the barycentric blends of the photos' lit and shadow
levels, each photo's missing one filled from the others (`relight_pixels`).  This is the
"interpolate visibility, not radiance" idea of shadow fields (Zhou, Hu, Liu, Chen, Guo & Shum
2005, "Precomputed shadow fields for dynamic scenes", SIGGRAPH), where a shadow is a binary
function of direction, applied per pixel to captured photos instead of to geometry.  Where the K
photos agree (the pixel wholly lit or wholly in shadow around the source) the result is the
blend.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls import conventions as cv

DEFAULT_NEIGHBOURS = 12
DEFAULT_SHADOW_RATIO = 0.6
DEFAULT_FLIP = 0.1
DEFAULT_WIDTH = 1.0
DEFAULT_CONTRAST = 0.25


def tangent_coordinates(directions: ArrayLike, centre: ArrayLike) -> NDArray[np.float64]:
    """(K, 2) gnomonic coordinates of unit `directions` (K, 3) about the unit `centre` (3,).

    The gnomonic projection ``x = (ω · e₁, ω · e₂) / (ω · c)`` maps great circles to straight
    lines (Snyder 1987, "Map projections — a working manual", USGS PP 1395, §22), so a
    shadow boundary that is locally a great circle is a line in these coordinates.  Units:
    radians near the centre.  Directions ≥ 90° from the centre are not representable (NaN).
    """
    c = cv.normalize(np.asarray(centre, dtype=np.float64))
    helper = np.array([0.0, 0.0, 1.0]) if abs(c[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = cv.normalize(np.cross(c, helper))
    e2 = np.cross(c, e1)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    den = d @ c
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.stack([d @ e1, d @ e2], axis=1) / den[:, None]
    x[den <= 1e-6] = np.nan
    return x


def _weighted_lstsq(phi: NDArray, z: NDArray, wt: NDArray, ridge: NDArray) -> NDArray:
    """Per-row weighted least squares with a ridge: ``argmin Σ_k wt (φ_k·β − z)² + βᵀΛβ``.

    phi : (K, P) features; z : (M, K) targets; wt : (M, K) weights; ridge : (P,) diagonal Λ.
    Returns (M, P).
    """
    a = np.einsum("mk,kp,kq->mpq", wt, phi, phi) + np.diag(ridge)[None]
    b = np.einsum("mk,kp,mk->mp", wt, phi, z)
    return np.linalg.solve(a, b[..., None])[..., 0]


def lit_labels(values: NDArray, x: NDArray, weights: NDArray,
               shadow_ratio: float = DEFAULT_SHADOW_RATIO, iterations: int = 4,
               floor: float = 1e-6) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Which of K photos light each pixel, and the pixel's lit level under each.

    The lit radiance of a pixel is smooth in direction (Lambert's cosine, a broad highlight),
    and a cast shadow multiplies it by the bounced fraction (≪ 1), so a photo is shadowed
    where its value is below `shadow_ratio` × a smooth fit of the pixel's *lit* values.  The
    fit is log-linear in the tangent coordinates, ``log y ≈ β₀ + β·x``, weighted by
    `weights`, refitted on the photos it calls lit (`iterations` times; the first fit is a
    constant at the upper quartile, an upper envelope, so a mostly shadowed neighbourhood does
    not pull it down).

    Parameters
    ----------
    values : (M, K) — each pixel's value (RGB sum) in the K photos (the same exposure).
    x : (K, 2) — tangent coordinates of the photos' directions (`tangent_coordinates`).
    weights : (K,) — the photos' weight in the fits (their nearness to the source).

    Returns
    -------
    lit : (M, K) bool.
    level : (M, K) float — the fitted lit value (RGB sum) under each photo's direction.
    """
    y = np.maximum(np.asarray(values, dtype=np.float64), floor)
    m, k = y.shape
    z = np.log(y)
    # Features scaled to O(1) so that one small ridge suits all captures.
    scale = max(float(np.sqrt(np.average(np.sum(x ** 2, axis=1), weights=weights))), 1e-9)
    phi = np.concatenate([np.ones((k, 1)), x / scale], axis=1)
    ridge = np.array([1e-9, 1e-2, 1e-2]) * float(np.sum(weights))
    fit = np.repeat(np.quantile(z, 0.75, axis=1)[:, None], k, axis=1)
    lit = z >= fit + np.log(shadow_ratio)
    for _ in range(iterations):
        wt = weights[None] * lit
        # Fewer than three lit photos cannot place a plane: a constant (their weighted mean).
        few = lit.sum(axis=1) < 3
        beta = _weighted_lstsq(phi, z, wt + 1e-12, ridge)
        fit = beta @ phi.T
        if few.any():
            mean = (wt[few] * z[few]).sum(1) / np.maximum(wt[few].sum(1), 1e-12)
            fit[few] = mean[:, None]
        new = z >= fit + np.log(shadow_ratio)
        new[~new.any(axis=1)] = lit[~new.any(axis=1)]  # keep the envelope's when none remain
        if np.array_equal(new, lit):
            break
        lit = new
    return lit, np.exp(fit)


def posterior_visibility(lit: NDArray, x: NDArray, weights: NDArray,
                         samples: NDArray, flip: float = DEFAULT_FLIP, angles: int = 72,
                         offsets: int = 41, chunk: int = 512) -> NDArray[np.float64]:
    """(M, S) expected visibility of S sample directions given each pixel's K photo labels.

    The boundary near the source is taken to be a straight line in the tangent plane (a
    great circle), every line of a grid (`angles` normal directions over 2π × `offsets`
    distances across the photos' extent) equally likely a priori, and each photo's label
    wrong with probability `flip` (noise, a pixel on the shadow's edge), its evidence
    weighted by its nearness (`weights` ∈ (0, 1]): the likelihood of a line is
    ``Π_k ((1 − flip)^{[agree]} · flip^{[disagree]})^{w_k}``.  A label may be fractional
    (ℓ_k ∈ [0, 1]: a pixel the shadow's edge crosses is partly lit): it then counts as ℓ_k of
    a lit label and 1 − ℓ_k of a shadowed one.  A sample's visibility is the
    posterior probability that it lies on the lit side — the mean that minimises the squared
    error, where a single fitted line would put a sample next to the boundary wholly on one
    side (Bayesian model averaging, Hoeting, Madigan, Raftery & Volinsky 1999, Stat. Sci. 14).

    Parameters
    ----------
    lit : (M, K) bool or float in [0, 1] — the labels; x : (K, 2) tangent coordinates;
    weights : (K,); samples : (S, 2).
    """
    lit = np.clip(np.asarray(lit, dtype=np.float64), 0.0, 1.0)
    m = len(lit)
    ext = float(np.nanmax(np.linalg.norm(x, axis=1))) * 1.05 + 1e-9
    th = np.arange(angles) * (2 * np.pi / angles)
    n = np.stack([np.cos(th), np.sin(th)], axis=1)  # (A, 2)
    rho = np.linspace(-ext, ext, offsets)
    # Lines (A·O): photo k lit iff n·x_k > ρ; the samples likewise.
    side_k = ((x @ n.T)[:, :, None] > rho[None, None]).reshape(len(x), -1)  # (K, L)
    side_s = ((samples @ n.T)[:, :, None] > rho[None, None]).reshape(len(samples), -1)
    logp = np.log(flip / (1 - flip))
    out = np.empty((m, len(samples)))
    for s0 in range(0, m, chunk):
        lb = lit[s0:s0 + chunk]  # (C, K)
        # Weighted disagreements: Σ_k w_k [label ≠ side] = Σ w lb (1 − side) + Σ w (1 − lb) side.
        wl = lb * weights[None]
        wd = (1 - lb) * weights[None]
        dis = wl @ (1.0 - side_k) + wd @ side_k  # (C, L)
        ll = dis * logp
        ll -= ll.max(axis=1, keepdims=True)
        post = np.exp(ll)
        post /= post.sum(axis=1, keepdims=True)
        out[s0:s0 + chunk] = post @ side_s.T.astype(np.float64)
    return out


def relight_pixels(values: NDArray, directions: ArrayLike, centre: ArrayLike,
                   sample_directions: ArrayLike, sample_energy: ArrayLike,
                   around: NDArray[np.int64], shares: NDArray,
                   shadow_ratio: float = DEFAULT_SHADOW_RATIO, flip: float = DEFAULT_FLIP,
                   width: float = DEFAULT_WIDTH, contrast: float = DEFAULT_CONTRAST,
                   spacing_rad: float | None = None) -> tuple[NDArray[np.float64],
                                                              NDArray[np.bool_]]:
    """Pixels under one small source from K photos around it, visibility interpolated.

    ``Σ_s e_s [V_s L_s + (1 − V_s) D_s]`` over the source's S sample directions (module
    docstring): V_s from `posterior_visibility`; ``L_s = Σ_j b_sj L_j`` with L_j photo j's
    value where it lights the pixel and, where it does not, the lit fit there in the colour of
    the lit photos; ``D_s = Σ_j b_sj D_j`` likewise with the shadowed photos' values and, for a
    lit photo, the weighted mean of the shadowed ones.  Where the K photos agree, and where
    the pixel's lit level is below `contrast` × the median pixel's (a dark pixel's labels are
    its noise), this is the barycentric blend of the photos.

    Parameters
    ----------
    values : (K, M, 3) — the M pixels in the K photos (one exposure, e.g. per unit
        irradiance), without their highlights (`ffls.composite.hardlight.highlights`: a
        highlight is not the lit level).
    directions : (K, 3) — the photos' unit light directions, stage frame.
    centre : (3,) — the source's centre direction (the tangent plane's).
    sample_directions : (S, 3); sample_energy : (S, 3) — the source's samples and ∫ L dΩ each.
    around : (S, 3) — positions (into the K photos) of each sample's triangle; shares : (S, 3)
        its barycentric coordinates (`ffls.relight.weights.interpolation_weights`).
    width : the photos' weight in the fits is a Gaussian of their distance from the centre
        with σ = `width` × their spacing (`spacing_rad`; default the median distance from each
        photo to its nearest other among the K).

    Returns
    -------
    relit : (M, 3) float64.
    mixed : (M,) bool — pixels whose photos disagree (lit in some, shadowed in others).
    """
    v = np.asarray(values, dtype=np.float64)
    k = v.shape[0]
    x = tangent_coordinates(directions, centre)
    xs = tangent_coordinates(sample_directions, centre)
    if spacing_rad is None:
        dd = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.diag(np.full(k, np.inf))
        spacing_rad = float(np.median(dd.min(axis=1)))
    weights = np.exp(-0.5 * np.sum(x ** 2, axis=1) / max(width * spacing_rad, 1e-6) ** 2)
    y = v.sum(axis=-1).T  # (M, K)
    lit, level = lit_labels(y, x, weights, shadow_ratio)
    typical = (level * weights[None]).sum(axis=1) / weights.sum()
    lit[typical < contrast * float(np.median(typical))] = True
    mixed = lit.any(axis=1) & ~lit.all(axis=1)
    vis = np.repeat(lit[:, :1].astype(np.float64), len(xs), axis=1)  # (M, S)
    litw = weights[None] * lit
    darkw = weights[None] * ~lit
    if mixed.any():
        # Fractional labels: where between the shadow level and the lit fit each photo is.
        dark_y = (darkw * y).sum(axis=1) / np.maximum(darkw.sum(axis=1), 1e-12)
        frac = (y - dark_y[:, None]) / np.maximum(level - dark_y[:, None], 1e-12)
        vis[mixed] = posterior_visibility(frac[mixed], x, weights, xs, flip)
    vt = np.transpose(v, (1, 0, 2))  # (M, K, 3)
    # The lit photos' colour, and the shadowed photos' mean level (RGB).
    chroma = np.einsum("mk,mkc->mc", litw, vt) / np.maximum(
        np.einsum("mk,mk->m", litw, y), 1e-12)[:, None]
    dmean = np.einsum("mk,mkc->mc", darkw, vt) / np.maximum(darkw.sum(1), 1e-12)[:, None]
    lit_v = np.where(lit[..., None], vt, level[..., None] * chroma[:, None])
    dark_v = np.where(lit[..., None], dmean[:, None], vt)
    e = np.asarray(sample_energy, dtype=np.float64)
    b = np.asarray(shares, dtype=np.float64)
    out = np.zeros((v.shape[1], 3))
    for s in range(len(e)):
        j = np.asarray(around[s], dtype=np.int64)
        ls = np.einsum("k,mkc->mc", b[s], lit_v[:, j])
        ds = np.einsum("k,mkc->mc", b[s], dark_v[:, j])
        out += e[s] * (vis[:, s:s + 1] * ls + (1 - vis[:, s:s + 1]) * ds)
    return out, mixed
