"""The spheres' silhouettes: the projected outline and its sub-pixel edges.

Masselus et al. 2002, section 5: edge detection finds each sphere's silhouette, whose rays give
its centre by equation (1) (`ffls.lights.spheres.fit_center`).  A sphere's outline is the image of
its tangent cone, whose rays make the angle asin(R/‖C‖) with C (`silhouette_outline`; the circle
that best matches it, `outline_circle`).  ffls adds what the paper leaves to the reader:

* **sub-pixel edges**: half-level crossings along radial profiles of the percentile image,
  between the local levels inside and outside the outline, so that a dim rim still yields an
  unbiased edge (`radial_edges`), refined about the projected outline of the fitted sphere
  (`outline_edges`), optionally freed of the blur's second-order bias (`blur_shift`);
* **circles refined** on those edges (`refine_circle`, Kåsa's algebraic fit `fit_circle`), for
  the candidates of `ffls.lights.candidates`.

Edges and circles in pixels (u right, v down); centres in the camera frame (x right, y down,
z forward), lengths in capture units.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize, rays_to_pixels

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# The projected outline
# --------------------------------------------------------------------------------------------


def silhouette_outline(
    center: ArrayLike, radius: float, K: ArrayLike, distortion: ArrayLike | None = None,
    n: int = 360,
) -> FloatArray:
    """(n, 2) pixel coordinates of the sphere's outline (the tangent cone's image).

    The tangent rays make the angle α = asin(R/‖C‖) with Ĉ (eq. (1) holds on each).
    """
    c = np.asarray(center, dtype=np.float64)
    dist = float(np.linalg.norm(c))
    if dist <= radius:
        raise ValueError("the camera is inside the sphere")
    axis = c / dist
    alpha = np.arcsin(radius / dist)
    e1 = normalize(np.cross(axis, [0.0, 1.0, 0.0]) if abs(axis[1]) < 0.9
                   else np.cross(axis, [1.0, 0.0, 0.0]))
    e2 = np.cross(axis, e1)
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rays = (np.cos(alpha) * axis[None] + np.sin(alpha) * (np.cos(ang)[:, None] * e1
                                                           + np.sin(ang)[:, None] * e2))
    return rays_to_pixels(rays, K, distortion)


def outline_circle(center: ArrayLike, radius: float, K: ArrayLike,
                   distortion: ArrayLike | None = None) -> tuple[float, float, float]:
    """(u, v, r) of the circle that best matches the projected outline (pixels)."""
    pts = silhouette_outline(center, radius, K, distortion, n=180)
    uv = pts.mean(axis=0)
    r = float(np.mean(np.linalg.norm(pts - uv, axis=1)))
    return float(uv[0]), float(uv[1]), r


def fit_circle(pts: FloatArray) -> tuple[float, float, float]:
    """Kåsa algebraic circle fit: x² + y² + D x + E y + F = 0 by linear least squares."""
    x, y = pts[:, 0], pts[:, 1]
    A = np.stack([x, y, np.ones_like(x)], axis=1)
    b = -(x * x + y * y)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    u, v = -D / 2, -E / 2
    return float(u), float(v), float(np.sqrt(max(u * u + v * v - F, 0.0)))


# --------------------------------------------------------------------------------------------
# Sub-pixel silhouette edges
# --------------------------------------------------------------------------------------------


def bilinear_samples(image: NDArray, x: ArrayLike, y: ArrayLike) -> FloatArray:
    """Bilinear samples of `image` at (x, y) pixel coordinates (edge-clamped)."""
    from scipy.ndimage import map_coordinates

    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.size == 0:
        return np.zeros(x.shape)
    # Only the block the samples fall in (a 12-MP image would be converted whole otherwise);
    # clamping at the block's edge is clamping at the image's, where the block meets it.
    h, w = np.shape(image)[:2]
    x0 = int(np.clip(np.floor(np.nanmin(x)) - 1, 0, w - 1))
    x1 = int(np.clip(np.ceil(np.nanmax(x)) + 2, x0 + 1, w))
    y0 = int(np.clip(np.floor(np.nanmin(y)) - 1, 0, h - 1))
    y1 = int(np.clip(np.ceil(np.nanmax(y)) + 2, y0 + 1, h))
    block = np.asarray(image[y0:y1, x0:x1], dtype=np.float64)
    return map_coordinates(block, [y.ravel() - y0, x.ravel() - x0],
                           order=1, mode="nearest").reshape(x.shape)


def radial_edges(
    image: NDArray,
    circle: Sequence[float],
    center_px: Sequence[float] | None = None,
    outline: FloatArray | None = None,
    half_width: float | None = None,
    step: float | None = None,
    min_contrast: float = 0.3,
    max_rim_falloff: float = 0.1,
    blur_corrected: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """Sub-pixel silhouette points along radial profiles (a one-dimensional edge detector).

    Each profile runs through the outline from the inside to the outside (bilinear samples
    every `step` px); the edge is where it crosses the level halfway between the local inside
    level and the local outside level — straight lines fitted to the samples 2–3.5 px inside
    and outside, extrapolated to the crossing.  For a blurred or anti-aliased step this
    half-level point is the edge itself, whatever the brightness on either side, so the dim
    side of a sphere gives edges as unbiased as the bright side, only noisier.  (Canny's
    detector, which the paper uses, marks whole pixels at the gradient maximum; the half-level
    crossing needs no threshold and is sub-pixel by construction.)

    Parameters
    ----------
    image : (H, W) float — linear percentile image.
    circle : (u, v, r) — the outline's approximate circle (pixels).
    center_px : (u, v), optional — the point profiles radiate from (default the circle centre).
    outline : (M, 2) float, optional — points of the expected outline, one profile through
        each (default: 4 profiles per pixel of circumference on the circle).
    half_width : float, optional — profile reach each side (default `profile_half_width`);
        the inside and outside levels are fitted over its outer three sevenths.
    step : float, optional — sample spacing (default half_width / 28).
    min_contrast : float — profiles whose step is below this fraction of the brightest
        profile's are dropped (hidden or unlit parts of the rim).
    max_rim_falloff : float — profiles whose inside darkens towards the rim by more than this
        fraction per pixel are dropped: there the terminator meets the rim (the side never lit
        by a light above the floor), the edge profile is not a step, and its half-level point
        lies inside the true outline.
    blur_corrected : bool — move each crossing by the second-order terms of the blurred edge
        (`blur_shift`): the blur's interaction with the levels' slopes and the outline's
        curvature, which put the plain half-level point a few hundredths of a pixel inside.

    Returns
    -------
    points : (P, 2) float — (u, v) edge points.
    contrast : (P,) float — |inside − outside| level of each.
    """
    u, v, r = (float(x) for x in circle)
    cu, cv = (u, v) if center_px is None else (float(center_px[0]), float(center_px[1]))
    if outline is None:
        n = max(48, int(8 * np.pi * r))
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        outline = np.stack([u + r * np.cos(ang), v + r * np.sin(ang)], axis=-1)
    dirs = outline - np.array([cu, cv])
    rad = np.linalg.norm(dirs, axis=1)
    dirs = dirs / np.maximum(rad, 1e-9)[:, None]
    # Large spheres come from high-resolution photos, whose edges are blurred over more pixels
    # (optics, demosaicing): the profile's reach grows with the radius.
    half_width = profile_half_width(r) if half_width is None else float(half_width)
    step = half_width / 28 if step is None else float(step)
    t = np.arange(-half_width, half_width + step / 2, step)
    xs = outline[:, 0:1] + dirs[:, 0:1] * t[None]
    ys = outline[:, 1:2] + dirs[:, 1:2] * t[None]
    h, w = image.shape
    inside_img = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    prof = bilinear_samples(image, xs, ys)
    # Local levels as straight lines fitted inside (2–3.5 px in) and outside (2–3.5 px out),
    # extrapolated to the edge: near the rim the shading still changes (a dim rim under a
    # brighter interior), and a flat inside level would pull the half-level point inwards.
    inner = t <= -half_width * 4 / 7
    outer = t >= half_width * 4 / 7
    lin = _line_fit(t[inner], prof[:, inner])
    lout = _line_fit(t[outer], prof[:, outer])
    level_t = 0.5 * ((lin[0] + lout[0])[:, None] + (lin[1] + lout[1])[:, None] * t[None])
    contrast = np.abs(lin[0] - lout[0])  # step height at the outline
    valid = np.all(inside_img, axis=1) & (contrast > 0)
    if not np.any(valid):
        return np.zeros((0, 2)), np.zeros(0)
    valid &= contrast >= min_contrast * np.max(contrast[valid])
    with np.errstate(divide="ignore", invalid="ignore"):
        falloff = -sign_step(lin, lout) * lin[1] / np.abs(lin[0] - lout[0])
    valid &= falloff * (half_width / 3.5) <= max_rim_falloff  # per pixel at the 3.5 px reach
    sign = np.sign(lin[0] - lout[0])[:, None]
    above = (prof - level_t) * sign > 0  # True on the sphere's side of the level
    # One crossing from above (inside) to below (outside) and no other: a second crossing
    # close by means noise or a structure, not a clean step.  (All profiles at once: a sphere
    # of 200 px radius has 5000 of them.)
    down = above[:, :-1] & ~above[:, 1:]
    flips = np.count_nonzero(above[:, :-1] != above[:, 1:], axis=1)
    good = np.nonzero(valid & (flips == 1) & down.any(axis=1))[0]
    if len(good) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    k = np.argmax(down[good], axis=1)
    p0 = prof[good, k] - level_t[good, k]
    p1 = prof[good, k + 1] - level_t[good, k + 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(p0 != p1, p0 / (p0 - p1), 0.5)
    tc = t[k] + frac * step
    if blur_corrected:
        tc = tc + blur_shift(t, prof[good], tc, (lin[0][good], lin[1][good]),
                             (lout[0][good], lout[1][good]), r, half_width * 4 / 7)
    return outline[good] + dirs[good] * tc[:, None], contrast[good].astype(np.float64)


def edge_blur_variance(t: FloatArray, profiles: FloatArray, crossings: FloatArray,
                       lin: tuple[FloatArray, FloatArray], lout: tuple[FloatArray, FloatArray],
                       reach: float) -> float:
    """The blur's variance (px²) along the profiles: the median over them of the second
    moment, about each crossing, of the step's own density — minus the profile's derivative
    less the local slopes, over the step height — within `reach` px of the crossing.

    It is all the edge's spread: the optics' and the sensor's, a renderer's pixel filter, and
    the bilinear sampling of the profile (1/6 px² on average over sub-pixel positions).
    """
    mid = 0.5 * (t[1:] + t[:-1])
    derivative = np.diff(profiles, axis=1) / np.diff(t)[None]
    height = lin[0] - lout[0]
    slope = np.where(mid[None] < crossings[:, None], lin[1][:, None], lout[1][:, None])
    density = -(derivative - slope) / height[:, None]
    offset = mid[None] - crossings[:, None]
    density = np.where(np.abs(offset) <= reach, density, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        variance = np.sum(density * offset ** 2, axis=1) / np.sum(density, axis=1)
    variance = variance[np.isfinite(variance) & (variance > 0)]
    return float(np.median(variance)) if len(variance) else 0.0


def blur_shift(t: FloatArray, profiles: FloatArray, crossings: FloatArray,
               lin: tuple[FloatArray, FloatArray], lout: tuple[FloatArray, FloatArray],
               radius_px: float, reach: float) -> FloatArray:
    """(P,) px to add to each half-level crossing (outwards) for the blur's second-order terms.

    A step of height Δ = a_in − a_out at t = 0 (t outwards along the profile) with straight
    levels a_in + b_in t inside and a_out + b_out t outside, blurred by a kernel of variance
    σ², crosses the half-level line at t* = −σ² (b_in − b_out) / Δ: the blurred slope inside
    leaks across the edge (to first order in σ² and the slopes; a Taylor expansion of the
    blurred profile about the edge).  A lit rim at l·v = 0 is brightest at the outline and
    dims inwards as 1 − δ/r, so b_in = a_in / r and the crossing lies σ²/r inside.  The
    outline's curvature adds σ²/(2r): the half-level contour of a blurred disc of radius r is
    r − σ²/(2r).  On exact renders of a 14–16 px sphere (σ² ≈ 0.3 px²) the two put the
    half-level crossing 0.02–0.03 px inside — a depth 1.5–2 mm too far at 1.2 m — and a
    sphere's error grows as its depth over its radius squared, so a stage of spheres at
    different distances tilts by it.  σ² is the profiles' own (`edge_blur_variance`).
    """
    var = edge_blur_variance(t, profiles, crossings, lin, lout, reach)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope_term = (lin[1] - lout[1]) / (lin[0] - lout[0])
    return var * (np.nan_to_num(slope_term) + 0.5 / max(radius_px, 1e-9))


def sign_step(lin: tuple[FloatArray, FloatArray], lout: tuple[FloatArray, FloatArray]
              ) -> FloatArray:
    """+1 where the sphere is brighter than its surroundings at the outline, −1 where darker."""
    return np.where(lin[0] >= lout[0], 1.0, -1.0)


def profile_half_width(radius_px: float) -> float:
    """Reach (pixels) of the edge profiles on either side of a sphere's outline: 3.5 px up to a
    35 px radius, then a tenth of the radius.

    Not capped: a photo's edge blur grows with its resolution (optics, demosaicing, a
    resampled image), and the inside and outside levels must be fitted beyond it.  Capped at
    15 px, the 12-MP renders of issue 10 (edges spread over ~10 px) put the silhouette centres
    9–14 mm off (edge residual 1.4–1.6 px); at a tenth of the radius (34 px) 4 mm (0.8 px).
    """
    return float(max(0.1 * radius_px, 3.5))


def _line_fit(t: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares lines y ≈ a + b t for each row of `y`; returns (a, b)."""
    tm = t.mean()
    dt = t - tm
    b = (y - y.mean(axis=1, keepdims=True)) @ dt / np.sum(dt * dt)
    a = y.mean(axis=1) - b * tm
    return a, b


def refine_circle(image: NDArray, circle: Sequence[float],
                  iterations: int = 10, tol_px: float = 0.05
                  ) -> tuple[float, float, float] | None:
    """Re-fit a rough circle to sub-pixel edges along radial profiles (algebraic circle fit).

    Each profile reaches a tenth of the radius about the circle, so a start 15 % off the disc
    (a Hough circle from a 1/8 decode: 212 px for 253) finds only part of the outline and
    gets there in several steps, not always monotonically (measured: 168, 227, 229, 197, 247,
    252.5 px).  It iterates until the circle moves by less than `tol_px`, and returns the
    fit of the profiles that found the most edges (the whole outline: 3396 of them there,
    against 182–982 on the way).
    """
    cur = tuple(float(x) for x in circle)
    best: tuple[int, tuple[float, float, float]] | None = None
    # The profiles' rules, as `fit_sphere` relaxes them: a rim that darkens towards the edge
    # all round (every light in front, as DiLiGenT's) or a few glossy profiles far brighter
    # than the rest leave fewer than 12 edges under the first; the rule found at the start is
    # kept, so that the iterations' edge counts compare.
    rules = [(0.1, 0.3), (np.inf, 0.3), (np.inf, 0.02)]
    for falloff, contrast in rules:
        if len(radial_edges(image, cur, max_rim_falloff=falloff, min_contrast=contrast)[0]) >= 12:
            break
    for _ in range(iterations):
        pts, _ = radial_edges(image, cur, max_rim_falloff=falloff, min_contrast=contrast)
        if len(pts) < 12:
            break
        fitted = fit_circle(pts)
        if not (np.isfinite(fitted[2]) and fitted[2] > 1.0):
            break
        if best is None or len(pts) > best[0]:
            best = (len(pts), fitted)  # the fit of the profiles that found the most edges
        moved = max(abs(a - b) for a, b in zip(fitted, cur, strict=True))
        cur = fitted
        if moved < tol_px:
            break
    return None if best is None else best[1]


def outline_edges(image: NDArray, center: ArrayLike, radius: float, K: ArrayLike,
                  distortion: ArrayLike | None, circle_radius_px: float, **edge_options: Any
                  ) -> tuple[FloatArray, FloatArray]:
    """`radial_edges` across the exact projected outline of the sphere at `center` (an ellipse
    off the optical axis, bent by any lens distortion), `circle_radius_px` setting how many
    profiles (8π r, at least 96); `edge_options` go to `radial_edges`."""
    c = np.asarray(center, dtype=np.float64)
    outline = silhouette_outline(c, radius, K, distortion,
                                 n=max(96, int(8 * np.pi * circle_radius_px)))
    u, v, r = outline_circle(c, radius, K, distortion)
    centre_px = rays_to_pixels(c[None], K, distortion)[0]
    return radial_edges(image, (u, v, r), center_px=centre_px, outline=outline, **edge_options)
