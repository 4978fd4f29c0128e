"""The light's angular size, from how its shadows' edges blur with their distance from the sphere.

A sphere's shadow outline (`ffls.lights.shadows.shadow_outline`) is a point source's.  A source
of angular spread σ_L (standard deviation of its directions, radians: a uniform square of
side a has a/√12) blurs each outline point by σ_L·G, where G (pixels per radian) is how far the
point moves, across the outline, when the light turns (`outline_sensitivity`): near the
sphere's foot G is small, along a long shadow cast by a low light it is hundreds.  The image's
own blur σ_0 adds in quadrature, so the edges' widths (`edge_widths`) follow

    σ_i² = σ_0² + σ_L² G_i²                                                       (1)

and a robust fit of (1) over a capture's edges gives σ_L (`source_spread`): the spread of the
Gaussian source whose penumbrae match the edges' error-function widths.  A uniform square's
penumbra is a linear ramp, to which an error function fits 1.108 times as wide as its standard
deviation: 1.108 a/(√12 D) for a square of side a at D (measured 1.05–1.18 times that on the
tests' analytic stage, 1.15 times a/(√12 D) on the grid's Mitsuba area light).

Why: the shadow edges are found at their half level over a few pixels' reach
(`ffls.lights.silhouette.radial_edges`), a point source's step.  Under the grid's 10 cm area
light at 2 m (σ_L = 0.0144 rad) the edges 200–400 px/rad from their sphere's foot were 4 px
wide, found 0.44 px inside the outline, and the lights of the photos low over the floor came
0.1–0.5° too high from them; under a hand-held point lamp every edge was 0.5 px wide and within
0.1 px.  An edge point whose penumbra σ_L·G is wider than `SHARP_PENUMBRA_PX` is no step at
that reach and is left out (`sharp_edges`).

Camera frame, pixels, radians (`ffls.conventions`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize, rays_to_pixels, tangent_basis
from ffls.lights.shadows import shadow_outline

FloatArray = NDArray[np.float64]

# A shadow edge point is used while its penumbra (σ_L·G, one standard deviation, pixels) lies
# within the inner part of the edge profile (the levels are fitted 2–3.5 px out, so ±2σ of
# blur stays inside 2 px).
SHARP_PENUMBRA_PX = 1.0
# The edge widths are measured over this reach either side of the predicted outline (pixels);
# wider than any penumbra `SHARP_PENUMBRA_PX` lets through, so that (1) is fitted on both.
WIDTH_REACH_PX = 10.0


def outline_sensitivity(center: ArrayLike, radius: float, light: ArrayLike, n: ArrayLike,
                        d: float, K: ArrayLike, distortion: ArrayLike | None = None,
                        position: ArrayLike | None = None, count: int = 180,
                        turn: float = 1e-4) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    """A sphere's shadow outline in the image with its outward normals and G, the outline's
    motion across itself (pixels per radian) as the light turns about the sphere's centre.

    Parameters
    ----------
    center : (3,) — the sphere's centre; radius : capture units; light : (3,) unit — towards
        the light from the centre; n, d : the floor n·X = d (`ffls.lights.shadows.floor_plane`);
        K, distortion : the camera; position : (3,), optional — a point light (else distant).
    count : outline points; turn : the finite-difference angle (radians).

    Returns
    -------
    (points (count, 2) px, normals (count, 2) unit, outward from the shadow's centre,
    G (count,) px/rad) or None when the light is below the floor's horizon.
    """
    C = np.asarray(center, dtype=np.float64)
    L = normalize(np.asarray(light, dtype=np.float64))
    n = np.asarray(n, dtype=np.float64)
    got = shadow_outline(C, radius, L, n, d, count=count, position=position)
    if got is None:
        return None
    X, x0 = got
    if np.any(X[:, 2] <= 0) or x0[2] <= 0:
        return None
    px = rays_to_pixels(X, K, distortion)
    c0 = rays_to_pixels(x0[None], K, distortion)[0]
    tangent = np.roll(px, -1, axis=0) - np.roll(px, 1, axis=0)
    normals = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-12)[:, None]
    normals *= np.where(np.sum((px - c0) * normals, axis=1) < 0, -1.0, 1.0)[:, None]
    far = None if position is None else float(np.linalg.norm(np.asarray(position) - C))
    moves = []
    for e in tangent_basis(L):
        L2 = normalize(L + turn * e)
        got2 = shadow_outline(C, radius, L2, n, d, count=count,
                              position=None if far is None else C + far * L2)
        if got2 is None:
            return None
        moves.append(np.sum((rays_to_pixels(got2[0], K, distortion) - px) * normals, axis=1)
                     / turn)
    return px, normals, np.hypot(*moves)


def penumbra_px(points: ArrayLike, outline: tuple[FloatArray, FloatArray, FloatArray],
                source_sigma: float) -> FloatArray:
    """Each edge point's penumbra (pixels, one standard deviation): σ_L·G at the nearest
    point of the `outline` (`outline_sensitivity`)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not len(p):
        return np.zeros(0)
    px, _, G = outline
    nearest = np.argmin(np.linalg.norm(p[:, None, :] - px[None, :, :], axis=2), axis=1)
    return float(source_sigma) * G[nearest]


def sharp_edges(points: ArrayLike, outline: tuple[FloatArray, FloatArray, FloatArray],
                source_sigma: float) -> NDArray[np.bool_]:
    """Which edge points' penumbra is within `SHARP_PENUMBRA_PX` (a step at the edge
    detector's reach), for a source of angular spread `source_sigma` (radians)."""
    return penumbra_px(points, outline, source_sigma) <= SHARP_PENUMBRA_PX


def edge_widths(image: NDArray, points: ArrayLike, normals: ArrayLike,
                reach: float = WIDTH_REACH_PX, step: float = 0.5, iterations: int = 12
                ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The blur of a dark-to-bright edge at each point: an error-function step on a slope,
    a + b·Φ((t − t₀)/σ) + c·t, fitted along the normal (Gauss–Newton, all profiles at once).

    Parameters
    ----------
    image : (H, W) float — linear luminance.
    points : (M, 2) px — the predicted edge; normals : (M, 2) unit — towards the bright side.
    reach : px either side; step : sample spacing (px).

    Returns
    -------
    sigma : (M,) px — the edge's blur; offset : (M,) px — t₀, the edge's position along the
    normal from the point; ok : (M,) bool — a clean step (a rising edge of at least twenty
    times the residual scatter, centred within the reach's middle half).
    """
    from scipy.special import erf

    from ffls.lights.silhouette import bilinear_samples

    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 2)
    m = len(p)
    if m == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool)
    t = np.arange(-reach, reach + step / 2, step)
    q = p[:, None, :] + t[None, :, None] * nrm[:, None, :]
    y = bilinear_samples(image, q[..., 0].ravel(), q[..., 1].ravel()).reshape(m, len(t))
    edge = max(2, len(t) // 6)
    a = y[:, :edge].mean(axis=1)
    b = y[:, -edge:].mean(axis=1) - a
    theta = np.stack([a, b, np.zeros(m), np.ones(m), np.zeros(m)], axis=1)
    for _ in range(iterations):
        a, b, t0, s, c = theta.T
        z = (t[None, :] - t0[:, None]) / s[:, None]
        phi = 0.5 * (1.0 + erf(z / np.sqrt(2.0)))
        g = np.exp(-0.5 * z ** 2) / np.sqrt(2.0 * np.pi)
        r = y - (a[:, None] + b[:, None] * phi + c[:, None] * t[None, :])
        J = np.stack([np.ones_like(z), phi, -b[:, None] * g / s[:, None],
                      -b[:, None] * g * z / s[:, None], np.broadcast_to(t, z.shape)], axis=2)
        JtJ = np.einsum("mti,mtj->mij", J, J) + 1e-9 * np.eye(5)
        delta = np.linalg.solve(JtJ, np.einsum("mti,mt->mi", J, r)[..., None])[..., 0]
        theta = theta + delta
        # Keep the width and the edge's place where the profile can tell them.
        theta[:, 3] = np.clip(np.abs(theta[:, 3]), 0.1 * step, reach)
        theta[:, 2] = np.clip(theta[:, 2], -reach, reach)
    a, b, t0, s, c = theta.T
    z = (t[None, :] - t0[:, None]) / s[:, None]
    fit = a[:, None] + b[:, None] * 0.5 * (1.0 + erf(z / np.sqrt(2.0))) + c[:, None] * t
    scatter = np.sqrt(np.mean((y - fit) ** 2, axis=1))
    ok = (np.all(np.isfinite(theta), axis=1) & (b > 20.0 * scatter)
          & (np.abs(t0) < 0.5 * reach) & (s < 0.5 * reach))
    return s, t0, ok


def source_spread(widths: ArrayLike, sensitivity: ArrayLike) -> tuple[float, float]:
    """The source's angular spread σ_L (radians) and the image's own blur σ_0 (px) from edge
    widths σ_i (px) at sensitivities G_i (px/rad), eq. (1) of this module fitted robustly
    (soft-L1 on σ_i², so that a few edges blurred by something else do not make the source
    wide).  (0, σ_0) when the widths do not grow with G."""
    from scipy.optimize import least_squares

    s = np.asarray(widths, dtype=np.float64)
    G = np.asarray(sensitivity, dtype=np.float64)
    keep = np.isfinite(s) & np.isfinite(G)
    s, G = s[keep], G[keep]
    if len(s) < 10:
        return 0.0, float(np.median(s)) if len(s) else float("nan")
    s0 = float(np.percentile(s, 25))
    scale = max(float(np.median(np.abs(s ** 2 - np.median(s ** 2)))), 1e-6)
    Gs = max(float(np.percentile(G, 90)), 1e-9)

    def residuals(x):
        return (x[0] ** 2 + (x[1] * G / Gs) ** 2 - s ** 2) / scale

    sol = least_squares(residuals, [s0, 0.1], loss="soft_l1", f_scale=1.0,
                        bounds=([0.0, 0.0], [np.inf, np.inf]))
    return float(sol.x[1] / Gs), float(sol.x[0])


def photo_edge_widths(image: NDArray, centers: ArrayLike, radius: float, lights: ArrayLike,
                      n: ArrayLike, d: float, K: ArrayLike, distortion: ArrayLike | None = None,
                      position: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """The widths (px) and sensitivities G (px/rad) of every clean shadow edge point of one
    photo (`edge_widths` on `outline_sensitivity`'s outlines), where the floor is in view:
    inside the image and off every sphere's disc, beyond the widths' reach.

    Parameters
    ----------
    image : (H, W) float — the photo's linear luminance.
    centers : (K, 3) — the spheres' centres, camera frame; radius : capture units.
    lights : (K, 3) unit — towards the light from each centre; position : (3,) or None.
    n, d : the floor; K, distortion : the camera.
    """
    from ffls.lights.silhouette import outline_circle

    C = np.asarray(centers, dtype=np.float64)
    h, w = image.shape
    margin = WIDTH_REACH_PX + 1.0
    discs = [outline_circle(c, radius, K, distortion) for c in C]
    widths, sens = [], []
    for k in range(len(C)):
        got = outline_sensitivity(C[k], radius, lights[k], n, d, K, distortion, position)
        if got is None:
            continue
        px, normals, G = got
        ok = ((px[:, 0] > margin) & (px[:, 0] < w - 1 - margin) & (px[:, 1] > margin)
              & (px[:, 1] < h - 1 - margin))
        for u, v, r in discs:
            ok &= np.hypot(px[:, 0] - u, px[:, 1] - v) > r + 2.0 + margin
        if not ok.any():
            continue
        s, _, clean = edge_widths(image, px[ok], normals[ok])
        widths.append(s[clean])
        sens.append(G[ok][clean])
    if not widths:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(widths), np.concatenate(sens)
