"""Each sphere's depth from its silhouette in every photo, along the shading's line of sight.

Equation (1) (Masselus et al. 2002, §5) fits a centre to the silhouette in three dimensions.
Where the rim shows on one side only — the side towards the floor is never lit, and its edge
is lost against a dark floor — the radius and a shift of the centre towards the lit arc trade
against each other, and the depth (R / sin of the outline's half-angle) is poor: on issue 10's
stage A, 13–19 mm off for the 15 px front spheres, whatever their light.  The shading pins the
line of sight to a hundredth of a pixel (`ffls.lights.calibration`); along it the silhouette
leaves one unknown, the depth: R / sin α, α the mean angle between the edge rays and the line
of sight (`depth_along`).

The half-level edge (`ffls.lights.spheres.radial_edges`) of a lit sphere is itself biased by
the limb's shading.  Just inside the rim the normal turns towards the camera as √(2δ/r) (δ
pixels in from the rim, r the radius): a light with a component l·v towards the camera (v the
unit vector from the sphere towards the camera) brightens the inside as √δ, steeper than the
straight line the edge detector extrapolates to the rim, and the edge comes out inside the
outline — the sphere too far; a light from behind the rim's plane (l·v < 0) darkens it, and
the sphere comes out too near.  Measured photo by photo on issue stage A: 10–20 mm of depth
per unit of l·v, on every sphere (`docs/benchmarks.md`, stop 11).  At l·v = 0 the √ term is
gone, so the depth is the intercept at l·v = 0 of a robust straight line through each photo's
depth against its l·v (`limb_intercept`).  Its standard error comes from the photos' own
scatter about that line, and so includes what each photo's edges get wrong.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize, pixels_to_rays, rays_to_pixels
from ffls.display import luminance
from ffls.lights.silhouette import (
    outline_circle,
    profile_half_width,
    radial_edges,
    silhouette_outline,
)

FloatArray = NDArray[np.float64]

# Fewer edge points than this in a photo leave its depth to the others (as `fit_sphere`).
MIN_EDGE_POINTS = 12
# The intercept needs at least this many photos' depths, spread over l·v by at least
# `MIN_LIMB_SPREAD` (standard deviation): otherwise the line is extrapolated, not measured.
MIN_PHOTOS = 5
MIN_LIMB_SPREAD = 0.15
# At most this many edge profiles a photo (`photo_depths`).
MAX_PROFILES = 1500
# Where the robust losses turn linear: the edge points' (pixels) and the photos' depths (in
# units of their median absolute deviation).
EDGE_LOSS_PX = 0.3
PHOTO_LOSS_MAD = 1.5


def depth_along(edge_px: ArrayLike, line_of_sight: ArrayLike, radius: float, K: ArrayLike,
                distortion: ArrayLike | None = None) -> float:
    """Depth of the sphere whose centre lies on `line_of_sight` from its silhouette points.

    Every silhouette ray makes the angle asin(R / d) with the ray to the centre (eq. (1)); with
    that ray given, d = R / sin α, α the mean angle of the edge rays from it (soft-L1 weights
    at `EDGE_LOSS_PX`, so that a few stray edge points count little).

    Parameters
    ----------
    edge_px : (P, 2) — sub-pixel silhouette points (u, v).
    line_of_sight : (3,) — direction from the camera to the centre, camera frame.
    radius : float — capture units; K : (3, 3); distortion : (5,) or None.

    Returns
    -------
    float — distance of the centre from the camera, capture units.
    """
    rays = pixels_to_rays(np.asarray(edge_px, dtype=np.float64).reshape(-1, 2), K, distortion)
    axis = normalize(np.asarray(line_of_sight, dtype=np.float64))
    ang = np.arccos(np.clip(rays @ axis, -1.0, 1.0))
    focal = 0.5 * (float(np.asarray(K)[0, 0]) + float(np.asarray(K)[1, 1]))
    alpha = float(np.median(ang))
    for _ in range(10):
        w = 1.0 / np.sqrt(1.0 + (focal * (ang - alpha) / EDGE_LOSS_PX) ** 2)
        alpha = float(np.sum(w * ang) / np.sum(w))
    return float(radius / np.sin(alpha))


def limb_intercept(depths: ArrayLike, limb: ArrayLike) -> tuple[float, float, float] | None:
    """Robust straight line depth ≈ d₀ + β (l·v) through the photos; (d₀, its standard error,
    β), or None when the photos are too few or too alike in l·v to fix it.

    Iteratively reweighted least squares with Cauchy weights at `PHOTO_LOSS_MAD` × the
    residuals' median absolute deviation (a photo whose edges met the object or a shadow —
    tens of millimetres off — counts for next to nothing); the standard error is the weighted
    residuals' scatter propagated to d₀.
    """
    z = np.asarray(depths, dtype=np.float64)
    x = np.asarray(limb, dtype=np.float64)
    ok = np.isfinite(z) & np.isfinite(x)
    z, x = z[ok], x[ok]
    if len(z) < MIN_PHOTOS or np.std(x) < MIN_LIMB_SPREAD:
        return None
    A = np.stack([np.ones_like(x), x], axis=1)
    w = np.ones_like(z)
    coef = np.zeros(2)
    for _ in range(20):
        sw = np.sqrt(w)
        coef = np.linalg.lstsq(A * sw[:, None], z * sw, rcond=None)[0]
        res = z - A @ coef
        scale = max(1.4826 * float(np.median(np.abs(res))), 1e-12 * max(abs(coef[0]), 1.0))
        w = 1.0 / (1.0 + (res / (PHOTO_LOSS_MAD * scale)) ** 2)
    res = z - A @ coef
    dof = max(len(z) - 2, 1)
    sigma2 = float(np.sum(w * res ** 2) / dof)
    cov = sigma2 * np.linalg.inv((A * w[:, None]).T @ A)
    return float(coef[0]), float(np.sqrt(max(cov[0, 0], 0.0))), float(coef[1])


def photo_depths(
    images: Sequence[ArrayLike],
    lights: Sequence[ArrayLike | None],
    center: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Each photo's silhouette depth along the line of sight through `center`, and its l·v.

    Parameters
    ----------
    images : J luminance images (H, W), or objects indexable by integer (rows, cols) arrays
        (`ffls.imaging.windows.PixelImage`): only a window around the outline is read.
    lights : J unit directions from the sphere towards each photo's light, camera frame
        (None: the photo has no light; skipped).
    center : (3,) — the calibrated centre, camera frame; radius : float.

    Returns
    -------
    depths : (J,) float — NaN where the photo's rim gives too few edge points.
    limb : (J,) float — l·v.
    """
    c = np.asarray(center, dtype=np.float64)
    u, v, r = outline_circle(c, radius, K, distortion)
    # Four profiles per pixel of outline as `fit_sphere`, up to `MAX_PROFILES`: a depth from
    # 1500 edge points is as good as from 7500, and costs a fifth at 12 MP.
    outline = silhouette_outline(c, radius, K, distortion,
                                 n=max(96, min(int(8 * np.pi * r), MAX_PROFILES)))
    centre_px = rays_to_pixels(c[None], K, distortion)[0]
    to_camera = -normalize(c)
    reach = r + profile_half_width(r) + 3.0
    depths = np.full(len(images), np.nan)
    limb = np.full(len(images), np.nan)
    window = None
    for j, (img, light) in enumerate(zip(images, lights, strict=True)):
        if light is None:
            continue
        if window is None:
            h, w = np.asarray(img.shape[:2])
            j0, j1 = max(0, int(v - reach)), min(int(h), int(np.ceil(v + reach)) + 1)
            i0, i1 = max(0, int(u - reach)), min(int(w), int(np.ceil(u + reach)) + 1)
            rows, cols = np.mgrid[j0:j1, i0:i1]
            window = (rows, cols, i0, j0)
        rows, cols, i0, j0 = window
        lum = np.asarray(luminance(np.asarray(img[rows, cols])), dtype=np.float64)
        pts, _ = radial_edges(lum, (u - i0, v - j0, r),
                              center_px=(centre_px[0] - i0, centre_px[1] - j0),
                              outline=outline - np.array([i0, j0]))
        limb[j] = float(np.dot(normalize(np.asarray(light, dtype=np.float64)), to_camera))
        if len(pts) >= MIN_EDGE_POINTS:
            depths[j] = depth_along(pts + np.array([i0, j0]), c, radius, K, distortion)
    return depths, limb


def outline_ring_pixels(circles: Sequence[Sequence[float]], shape: tuple[int, int],
                        margin_px: float = 3.0) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) of the band around each image circle (u, v, r) that `photo_depths`
    samples — the edge profiles' reach either side of the outline, bilinear neighbours and
    `margin_px` for the calibration's move of the centre included."""
    H, W = shape
    rows, cols = [], []
    for u0, v0, r in np.asarray(circles, dtype=np.float64).reshape(-1, 3):
        half = profile_half_width(r) + 2.0 + margin_px
        outer = r + half
        jj, ii = np.mgrid[max(0, int(v0 - outer)):min(H, int(np.ceil(v0 + outer)) + 1),
                          max(0, int(u0 - outer)):min(W, int(np.ceil(u0 + outer)) + 1)]
        d = np.hypot(ii - u0, jj - v0)
        keep = np.abs(d - r) <= half
        rows.append(jj[keep])
        cols.append(ii[keep])
    if not rows:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    return (np.concatenate(rows).astype(np.intp), np.concatenate(cols).astype(np.intp))
