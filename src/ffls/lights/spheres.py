"""The diffuse spheres' geometry: silhouette edges, centres by equation (1), per-pixel normals.

Masselus et al. 2002, section 5: a matte singles out each sphere, edge detection finds its
silhouette, the silhouette rays sᵢ give the centre C by minimising equation (1),

    ‖C‖² − R² − (sᵢ · C)² = 0,

with the known radius R, and every sphere pixel's ray intersected with the sphere gives its point
P and normal Nₚ = (P − C)/R.  ffls adds what the paper leaves to the reader:

* **detection** (`ffls.lights.detect`) finds the circles the spheres are seen at;
* **sub-pixel edges**: half-level crossings along radial profiles of the percentile image,
  between the local levels inside and outside the outline (so that a dim rim still yields an
  unbiased edge), refined about the projected outline of the fitted sphere;
* **centre fit** of eq. (1) in its angular form (every silhouette ray makes the angle
  asin(R/‖C‖) with C — the same zero set, with residuals in pixels), robust
  (`scipy.optimize.least_squares`, soft-L1 loss), rays through `conventions.pixels_to_rays` so
  lens distortion is undone;
* **pixel footprints**: each pixel's normal is sampled by sub-pixel rays (`Footprint`), so that
  the shading model can average over the pixel as the sensor does.

All geometry is in the camera frame (x right, y down, z forward), lengths in capture units.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import (
    StageFrame,
    normalize,
    pixels_to_rays,
    rays_to_pixels,
)

FloatArray = NDArray[np.float64]

# 5: candidates, evidence; 6: blob candidates, size range, lattice; 7: second-order bounce;
# 8: glossy spheres found without hints, sub-pixel peaks of small highlights;
# 9: refine_circle iterates to convergence
SPHERES_VERSION = 10
# From this outline radius (pixels) on, a sphere is fitted one ray a pixel, on a lattice
# capped at `LightsParams.one_ray_pixels` (`sphere_pixels`).
ONE_RAY_FROM_PX = 64.0
# A thinned pixel's cell spans at most this share of the sphere's radius (`sphere_pixels`).
MAX_CELL_SPAN = 1.0 / 16.0


# --------------------------------------------------------------------------------------------
# Pixel footprints
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Footprint:
    """Where a pixel's value comes from: sub-pixel offsets and their weights.

    Attributes
    ----------
    offsets : (S, 2) float — (du, dv) in pixels from the pixel centre.
    weights : (S,) float — sum to 1.
    name : str — e.g. ``"box4"``, for cache keys and reports.
    """

    offsets: FloatArray
    weights: FloatArray
    name: str

    @property
    def reach(self) -> float:
        """Largest distance (pixels) of a sub-ray from the pixel centre."""
        return float(np.max(np.abs(self.offsets))) if len(self.offsets) else 0.0


def box_footprint(n: int = 4) -> Footprint:
    """n × n sub-rays on a regular grid over the pixel square (a box-filtered sensor pixel)."""
    g = (np.arange(n) + 0.5) / n - 0.5
    du, dv = np.meshgrid(g, g, indexing="xy")
    offsets = np.stack([du.ravel(), dv.ravel()], axis=-1)
    return Footprint(offsets, np.full(n * n, 1.0 / (n * n)), f"box{n}")


def gaussian_footprint(sigma: float = 0.5, n: int = 6, radius: float | None = None) -> Footprint:
    """n × n sub-rays over ±radius (default 2σ) weighted by a Gaussian of std σ pixels.

    Matches a renderer's Gaussian reconstruction filter (Mitsuba's default has σ = 0.5 px).
    """
    radius = 2.0 * sigma if radius is None else radius
    g = ((np.arange(n) + 0.5) / n - 0.5) * 2.0 * radius
    du, dv = np.meshgrid(g, g, indexing="xy")
    offsets = np.stack([du.ravel(), dv.ravel()], axis=-1)
    w = np.exp(-0.5 * np.sum(offsets**2, axis=1) / sigma**2)
    return Footprint(offsets, w / w.sum(), f"gauss{sigma:g}x{n}")


def footprint_from_name(name: str) -> Footprint:
    """``"box4"``, ``"center"`` (one ray) or ``"gauss0.5x6"`` → `Footprint`."""
    try:
        if name == "center":
            return Footprint(np.zeros((1, 2)), np.ones(1), "center")
        if name.startswith("box"):
            return box_footprint(int(name[3:]))
        if name.startswith("gauss"):
            sigma, n = name[5:].split("x")
            return gaussian_footprint(float(sigma), int(n))
    except ValueError:
        pass
    raise ValueError(f"unknown pixel footprint {name!r} (use box4, center or gauss0.5x6)")


# --------------------------------------------------------------------------------------------
# Ray–sphere geometry
# --------------------------------------------------------------------------------------------


def intersect_sphere(
    rays: ArrayLike, center: ArrayLike, radius: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Nearest intersections of camera rays (from the origin) with a sphere.

    Parameters
    ----------
    rays : (..., 3) array_like — unit ray directions, camera frame.
    center : (3,) array_like — sphere centre, camera frame.
    radius : float

    Returns
    -------
    t : (...) float — distance along the ray (NaN where the ray misses).
    hit : (...) bool
    """
    s = np.asarray(rays, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    b = s @ c
    disc = b * b - (c @ c - radius * radius)
    hit = disc >= 0
    t = np.where(hit, b - np.sqrt(np.where(hit, disc, 0.0)), np.nan)
    return t, hit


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


def _fit_circle(pts: FloatArray) -> tuple[float, float, float]:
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


def _sample(image: NDArray, x: ArrayLike, y: ArrayLike) -> FloatArray:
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
    prof = _sample(image, xs, ys)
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
    return outline[good] + dirs[good] * tc[:, None], contrast[good].astype(np.float64)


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
        fitted = _fit_circle(pts)
        if not (np.isfinite(fitted[2]) and fitted[2] > 1.0):
            break
        if best is None or len(pts) > best[0]:
            best = (len(pts), fitted)  # the fit of the profiles that found the most edges
        moved = max(abs(a - b) for a, b in zip(fitted, cur, strict=True))
        cur = fitted
        if moved < tol_px:
            break
    return None if best is None else best[1]


# --------------------------------------------------------------------------------------------
# Equation (1): the sphere centre from silhouette rays
# --------------------------------------------------------------------------------------------


def center_from_circle(circle: Sequence[float], radius: float, K: ArrayLike,
                       distortion: ArrayLike | None = None) -> FloatArray:
    """Rough centre (camera frame) from an image circle: the ray through its centre, and the
    distance R / sin α with α the half-angle the circle subtends."""
    u, v, r = (float(x) for x in circle)
    c_ray = pixels_to_rays(np.array([[u, v]]), K, distortion)[0]
    rim = pixels_to_rays(np.array([[u + r, v], [u - r, v], [u, v + r], [u, v - r]]), K,
                         distortion)
    alpha = float(np.mean(np.arccos(np.clip(rim @ c_ray, -1.0, 1.0))))
    return c_ray * radius / np.sin(max(alpha, 1e-6))


def fit_center(
    edge_px: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
    initial: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    loss_scale_px: float = 0.3,
) -> tuple[FloatArray, FloatArray]:
    """Sphere centre from silhouette pixels by equation (1) (Masselus et al. 2002, §5).

    Every silhouette ray sᵢ is tangent to the sphere: ‖C‖² − R² − (sᵢ·C)² = 0.  Equivalently
    the angle between sᵢ and C equals asin(R/‖C‖); that angle difference times the focal
    length is the residual minimised here (pixels), with a soft-L1 loss so that stray edge
    points (an object touching the outline) count little.

    Parameters
    ----------
    edge_px : (M, 2) array_like — sub-pixel silhouette points (u, v).
    radius : float — sphere radius, capture units.
    K : (3, 3) array_like; distortion : (5,) array_like or None.
    initial : (3,) array_like, optional — starting centre (default from a circle fit).
    weights : (M,) array_like, optional — per-point weights (e.g. edge contrast).
    loss_scale_px : float — where the soft-L1 loss turns linear (pixels).

    Returns
    -------
    center : (3,) float — camera frame, capture units.
    residual_px : (M,) float — each point's distance from the fitted outline (pixels, signed,
        positive outside).
    """
    from scipy.optimize import least_squares

    pts = np.asarray(edge_px, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 5:
        raise ValueError("need at least 5 silhouette points")
    K = np.asarray(K, dtype=np.float64)
    s = pixels_to_rays(pts, K, distortion)
    focal = 0.5 * (K[0, 0] + K[1, 1])
    wts = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
    wts = np.sqrt(wts / np.mean(wts))
    if initial is None:
        initial = center_from_circle(_fit_circle(pts), radius, K, distortion)
    c0 = np.asarray(initial, dtype=np.float64)
    scale = float(np.linalg.norm(c0))

    def residual(x: FloatArray) -> FloatArray:
        c = x * scale
        dist = np.linalg.norm(c)
        ang = np.arccos(np.clip(s @ c / dist, -1.0, 1.0))
        return wts * focal * (ang - np.arcsin(min(radius / dist, 1.0)))

    sol = least_squares(residual, c0 / scale, loss="soft_l1", f_scale=loss_scale_px,
                        x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    c = sol.x * scale
    dist = np.linalg.norm(c)
    ang = np.arccos(np.clip(s @ c / dist, -1.0, 1.0))
    return c, focal * (ang - np.arcsin(min(radius / dist, 1.0)))


# --------------------------------------------------------------------------------------------
# Sphere pixels: normals under sub-pixel rays
# --------------------------------------------------------------------------------------------


@dataclass
class SpherePixels:
    """The pixels of one sphere that carry shading, with their sub-ray geometry.

    Attributes
    ----------
    rows, cols : (M,) int — pixel indices (v, u).
    rays : (M, S, 3) float — the unit sub-rays, camera frame.
    normals : (M, S, 3) float — unit normals under each sub-ray, camera frame.
    points : (M, S, 3) float — surface points under each sub-ray, camera frame.
    weights : (S,) float — the footprint's sub-ray weights (sum 1).
    cos_view : (M,) float — smallest cosine between a sub-ray's normal and the direction to
        the camera (1 at the disc centre, 0 at the grazing rim).
    cells : (M, Q, 2) int or None — for a thinned large sphere, the image samples (row, col)
        whose mean each pixel's value is (its lattice cell, `cell_offsets`); None: the pixel
        alone.  Read values through `read` / `reduce`.
    """

    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    rays: FloatArray
    normals: FloatArray
    points: FloatArray
    weights: FloatArray
    cos_view: FloatArray
    cells: NDArray[np.intp] | None = None

    def subset(self, index: NDArray) -> SpherePixels:
        """The pixels at `index` (an integer array or boolean mask)."""
        return SpherePixels(self.rows[index], self.cols[index], self.rays[index],
                            self.normals[index], self.points[index], self.weights,
                            self.cos_view[index],
                            None if self.cells is None else self.cells[index])

    @property
    def samples_per_pixel(self) -> int:
        """Q: how many image samples each pixel's value is read from (1: the pixel alone)."""
        return 1 if self.cells is None else self.cells.shape[1]

    @property
    def samples(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(M·Q,) rows and cols of every image sample the pixels are read from, pixel-major."""
        if self.cells is None:
            return self.rows, self.cols
        return self.cells[..., 0].ravel(), self.cells[..., 1].ravel()

    def reduce(self, values: ArrayLike, any_of: bool = False) -> NDArray:
        """(M·Q, ...) values at `samples` → (M, ...): each pixel's mean over its samples
        (`any_of`: whether any of them is True — a saturation mask)."""
        v = np.asarray(values)
        if self.cells is None:
            return v
        v = v.reshape(len(self.rows), self.samples_per_pixel, *v.shape[1:])
        return v.any(axis=1) if any_of else v.mean(axis=1)

    def read(self, image: Any, any_of: bool = False) -> NDArray:
        """The pixels' values in `image` — (H, W) or (H, W, C), or anything indexed by integer
        arrays (`ffls.imaging.windows.PixelImage`) — each the mean of its samples (`any_of`:
        any of them, for a boolean mask)."""
        rows, cols = self.samples
        return self.reduce(image[rows, cols], any_of)

    def moved(self, center: ArrayLike, radius: float) -> SpherePixels:
        """The same pixels and sub-rays on a sphere moved to `center` (for centre refinement;
        every sub-ray must still hit it)."""
        c = np.asarray(center, dtype=np.float64)
        b = self.rays @ c
        disc = np.maximum(b * b - (c @ c - radius * radius), 0.0)
        t = b - np.sqrt(disc)
        pts = self.rays * t[..., None]
        normals = (pts - c) / radius
        cosv = -np.einsum("msk,msk->ms", normals, self.rays).min(axis=1)
        return SpherePixels(self.rows, self.cols, self.rays, normals, pts, self.weights, cosv,
                            self.cells)

    @property
    def mean_normals(self) -> FloatArray:
        """(M, 3) footprint-weighted mean normal (not renormalised)."""
        return np.einsum("msk,s->mk", self.normals, self.weights)

    def __len__(self) -> int:
        return len(self.rows)


def _disc_lattice(u0: float, v0: float, r0: float, shape: tuple[int, int], max_pixels: int,
                  excluded: Sequence[tuple[int, int]] = (), grow_px: float = 0.0
                  ) -> tuple[NDArray[np.intp], NDArray[np.intp], int]:
    """(rows, cols) of the pixels within ``r0 − 0.5 + grow_px`` of (u0, v0), thinned on a
    stride lattice anchored at the image origin so that at most `max_pixels` of the ungrown
    disc remain.  Anchored, not at the disc's corner: a centre that moves by a pixel keeps the
    same lattice, so the pixels read for one geometry are still those of the next.  Returns
    (rows, cols, stride)."""
    h, w = shape
    pad = r0 * 1.05 + 2 + grow_px
    j0, j1 = max(0, int(np.floor(v0 - pad))), min(h, int(np.ceil(v0 + pad)) + 1)
    i0, i1 = max(0, int(np.floor(u0 - pad))), min(w, int(np.ceil(u0 + pad)) + 1)
    jj, ii = np.mgrid[j0:j1, i0:i1]
    jj, ii = jj.ravel(), ii.ravel()
    dist = np.hypot(ii - u0, jj - v0)
    near = dist < r0 - 0.5 + grow_px
    if len(excluded):
        ex = np.asarray(excluded, dtype=np.intp).reshape(-1, 2)
        inside = (ex[:, 0] >= j0) & (ex[:, 0] < j1) & (ex[:, 1] >= i0) & (ex[:, 1] < i1)
        bad = np.zeros((j1 - j0, i1 - i0), dtype=bool)
        bad[ex[inside, 0] - j0, ex[inside, 1] - i0] = True
        near &= ~bad.ravel()
    count = int(np.count_nonzero(near & (dist < r0 - 0.5)))
    stride = 1
    while count / (stride * stride) > max_pixels:
        stride += 1
    jj, ii = jj[near], ii[near]
    if stride > 1:
        keep = (jj % stride == 0) & (ii % stride == 0)
        jj, ii = jj[keep], ii[keep]
    return jj.astype(np.intp), ii.astype(np.intp), stride


def cell_offsets(stride: int, samples: int) -> NDArray[np.intp]:
    """(Q, 2) (row, col) offsets of the image samples a thinned pixel is read as: `samples` ×
    `samples` of them (fewer when the cell is smaller) spread evenly over the (2h + 1)-pixel
    square about it, h = (stride − 1) // 2 — within its lattice cell, so that no two pixels
    share a sample.  [[0, 0]] for an unthinned lattice or one sample."""
    h = (int(stride) - 1) // 2
    n = max(1, min(int(samples), 2 * h + 1))
    if n == 1:
        return np.zeros((1, 2), dtype=np.intp)
    g = np.unique(np.round(np.linspace(-h, h, n)).astype(np.intp))
    dr, dc = np.meshgrid(g, g, indexing="ij")
    return np.stack([dr.ravel(), dc.ravel()], axis=-1)


def cell_span(stride: int, radius_px: float) -> int:
    """Pixels a thinned pixel's cell spans: its lattice stride, at most `MAX_CELL_SPAN` of the
    sphere's radius (`sphere_pixels`)."""
    return int(min(stride, max(1, np.floor(MAX_CELL_SPAN * radius_px))))


def _cell_grid(rows: NDArray[np.intp], cols: NDArray[np.intp], offsets: NDArray[np.intp],
               shape: tuple[int, int]
               ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.bool_]]:
    """(M, Q) rows and cols of each pixel's samples (`offsets` about it), and which of them
    lie within the image."""
    rr = rows[:, None] + offsets[None, :, 0]
    cc = cols[:, None] + offsets[None, :, 1]
    return rr, cc, (rr >= 0) & (rr < shape[0]) & (cc >= 0) & (cc < shape[1])


def _with_cells(rows: NDArray[np.intp], cols: NDArray[np.intp], cell: NDArray[np.intp],
                shape: tuple[int, int]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Every sample (`cell` about each pixel) within the image, pixel-major."""
    rr, cc, inside = _cell_grid(rows, cols, cell, shape)
    return rr[inside], cc[inside]


def _cell_samples(rows: NDArray[np.intp], cols: NDArray[np.intp], offsets: NDArray[np.intp],
                  center: FloatArray, radius: float, K: ArrayLike, distortion: ArrayLike | None,
                  shape: tuple[int, int], min_cos_view: float
                  ) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """(M, Q, 2) samples of each pixel's cell, and (M,) whether every one of them sees the
    sphere as a kept pixel must (within the image, on the sphere, cos ≥ `min_cos_view`) —
    the rule of a footprint's sub-rays (`sphere_pixels`)."""
    rr, cc, inside = _cell_grid(rows, cols, offsets, shape)
    rays = pixels_to_rays(np.stack([cc.ravel(), rr.ravel()], axis=-1).astype(np.float64),
                          K, distortion)
    t, hit = intersect_sphere(rays, center, radius)
    normals = (rays * np.where(hit, t, 0.0)[:, None] - center) / radius
    cosv = np.where(hit, -np.einsum("ij,ij->i", normals, rays), -1.0)
    ok = np.all(inside & (cosv >= min_cos_view).reshape(rr.shape), axis=1)
    return np.stack([rr, cc], axis=-1).astype(np.intp), ok


def sphere_read_pixels(
    center: ArrayLike, radius: float, K: ArrayLike, distortion: ArrayLike | None,
    shape: tuple[int, int], max_pixels: int = 6000,
    excluded: Sequence[tuple[int, int]] = (), one_ray_from_px: float = ONE_RAY_FROM_PX,
    max_pixels_one_ray: int = 1000, grow_px: float = 2.0, cell_samples: int = 1,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) a fit must read so that `sphere_pixels` of this sphere moved by up to
    `grow_px` pixels finds every pixel it needs (the shading calibration moves centres); the
    same thinning as `sphere_pixels` (its defaults), on the same image-anchored lattice, and
    the same cells (`cell_samples`)."""
    u0, v0, r0 = outline_circle(np.asarray(center, dtype=np.float64), radius, K, distortion)
    one_ray = r0 >= one_ray_from_px
    if one_ray:
        max_pixels = min(max_pixels, max_pixels_one_ray)
    jj, ii, stride = _disc_lattice(u0, v0, r0, shape, max_pixels, excluded, grow_px)
    if one_ray and cell_samples > 1 and stride > 1:
        return _with_cells(jj, ii, cell_offsets(cell_span(stride, r0), cell_samples), shape)
    return jj, ii


def sphere_pixels(
    center: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None,
    shape: tuple[int, int],
    footprint: Footprint | None = None,
    min_cos_view: float = 0.2,
    max_pixels: int = 6000,
    excluded: Sequence[tuple[int, int]] = (),
    one_ray_from_px: float = ONE_RAY_FROM_PX,
    max_pixels_one_ray: int = 1000,
    cell_samples: int = 1,
) -> SpherePixels:
    """Intersect every sub-ray of the pixels inside a sphere's outline with the sphere.

    A pixel is kept when all its sub-rays hit the sphere and the most grazing of them still
    faces the camera with cos ≥ `min_cos_view` ("away from the grazing rim": there the normal
    turns fastest and a centre error hurts most).  Large spheres are thinned to at most
    `max_pixels` pixels on a regular stride (they have shading to spare).  From a radius of
    `one_ray_from_px` pixels on, each pixel is one ray through its centre — the normal turns by
    1/r radians across a pixel, so the footprint's average differs from the centre's shading
    by O(1/r²) (< 3·10⁻⁴ at 64 px) — and at most `max_pixels_one_ray` are kept: a 12-MP
    photo's sphere then costs the fits less than a 400 × 300 one's (whose ~2000 pixels carry
    16 sub-rays each), and the light fits of a photo cost about what its decoding does.

    A thinned pixel of such a sphere stands for its lattice cell: with `cell_samples` > 1 its
    value is read as the mean of `cell_samples`² image samples spread over the cell
    (`cell_offsets`, `SpherePixels.read`), modelled by the one ray at its centre.  Reading one
    pixel in s² throws away most of the photo's information: on issue 10's 12-MP recipe
    (1000 of ~200 000 pixels a sphere) the median error was 0.205° where the same renders'
    400 × 300 originals, whose fits see every pixel, gave 0.133° (`docs/benchmarks.md`,
    12 MP, stop 8).

    A cell spans its lattice stride s, at most `MAX_CELL_SPAN` r (`cell_span`): its mean
    departs from the shading at its centre by (s²/24) ∇², 1.6·10⁻⁴ of the scale at the
    disc's middle for s = r/16, more towards the rim and at the terminator's kink.  On
    analytic, noise-free spheres of 71 px (a crescent lit from behind, `tests/test_lights.py`)
    cells of s = 10 put the lights up to 0.70° off, of s = 4 0.05°; issue 10's 12-MP spheres
    (r 253–354 px, stride 14–20 px) are read on whole cells.

    A cell obeys the rule of a footprint's sub-rays — every sample on the sphere with cos ≥
    `min_cos_view` — or its pixel is left out.  Near the rim the normal turns by s/(r cos)
    across a cell and a blurred photo mixes the background in: taking the part of a rim cell
    on the sphere at its mean position put that median at 0.254°, and reading the rim's
    pixels alone between the cells at 0.24–0.32° (those single, noisy pixels also pulled the
    calibrated depths 6 mm nearer, where the cells alone put them within 0.5 mm).

    Parameters
    ----------
    center : (3,) array_like — camera frame; radius : float — capture units.
    shape : (H, W) — image size.
    """
    footprint = footprint or box_footprint(4)
    c = np.asarray(center, dtype=np.float64)
    u0, v0, r0 = outline_circle(c, radius, K, distortion)
    if r0 >= one_ray_from_px:
        footprint = footprint_from_name("center")
        max_pixels = min(max_pixels, max_pixels_one_ray)
    jj, ii, stride = _disc_lattice(u0, v0, r0, shape, max_pixels, excluded)
    cells = None
    if r0 >= one_ray_from_px and cell_samples > 1 and stride > 1:
        offsets = cell_offsets(cell_span(stride, r0), cell_samples)
        cells, cell_ok = _cell_samples(jj, ii, offsets, c, radius, K, distortion, shape,
                                       min_cos_view)
        if len(excluded):
            # No sample on a pixel that does not show the sphere (`occluded_pixels`: an object
            # in front of it, or where a photo set's percentile departs from a matte sphere —
            # DiLiGenT's highlights, speckled over the ball's middle).  Such a sample is read
            # as its cell's own pixel instead (visible: the lattice leaves hidden pixels out),
            # so the cell's mean is over what shows the sphere.  Leaving out every cell that
            # touches one dropped the ball's whole middle there: matte median 1.15° → 1.69°.
            ex = np.asarray(excluded, dtype=np.int64).reshape(-1, 2)
            flat = cells[..., 0].astype(np.int64) * shape[1] + cells[..., 1]
            hidden = np.isin(flat, ex[:, 0] * shape[1] + ex[:, 1])
            centre = np.stack([jj, ii], axis=-1).astype(cells.dtype)  # (M, 2) row, col
            cells = np.where(hidden[..., None], centre[:, None, :], cells)
    S = len(footprint.weights)
    sub = np.stack([ii[:, None] + footprint.offsets[None, :, 0],
                    jj[:, None] + footprint.offsets[None, :, 1]], axis=-1).reshape(-1, 2)
    rays = pixels_to_rays(sub, K, distortion)
    t, hit = intersect_sphere(rays, c, radius)
    pts = rays * np.where(hit, t, 0.0)[:, None]
    normals = (pts - c) / radius
    cosv = -np.einsum("ij,ij->i", normals, rays)
    cosv = np.where(hit, cosv, -1.0).reshape(-1, S)
    cos_min = cosv.min(axis=1)
    keep = cos_min >= min_cos_view
    if cells is not None:
        # A cell that does not fit the sphere is left out, as a footprint that does not.
        keep &= cell_ok
    return SpherePixels(
        rows=jj[keep].astype(np.intp), cols=ii[keep].astype(np.intp),
        rays=rays.reshape(-1, S, 3)[keep], normals=normals.reshape(-1, S, 3)[keep],
        points=pts.reshape(-1, S, 3)[keep],
        weights=np.asarray(footprint.weights, dtype=np.float64), cos_view=cos_min[keep],
        cells=None if cells is None else cells[keep],
    )


# --------------------------------------------------------------------------------------------
# One sphere, fitted; all spheres of a capture
# --------------------------------------------------------------------------------------------


@dataclass
class Sphere:
    """One fitted sphere.

    Attributes
    ----------
    center : (3,) float — camera frame, capture units.
    radius : float — capture units.
    circle_px : (u, v, r) — the image circle it was found at (pixels).
    edge_residual_px : float — RMS distance of the inlier silhouette points from the outline.
    edge_points : int — how many silhouette points the fit used.
    silhouette_center : (3,) float or None — the centre by eq. (1) alone, when `center` was
        refined afterwards from the shading (`ffls.lights.calibrate_spheres`).
    bounce : float — the floor-bounce coefficient κ calibrated for this sphere (0: none).
    excluded : list of (row, col) — pixels inside the outline that do not show the sphere
        (something in front of it; see `occluded_pixels`), left out of every fit.
    limb_depth : (depth, standard error) or None — the silhouette's depth along the line of
        sight of `center`, photo by photo at l·v = 0 (`ffls.lights.limb`), capture units.
    """

    center: FloatArray
    radius: float
    circle_px: tuple[float, float, float]
    edge_residual_px: float
    edge_points: int
    silhouette_center: FloatArray | None = None
    bounce: float = 0.0
    excluded: list = field(default_factory=list)
    limb_depth: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {
            "center": [float(x) for x in self.center], "radius": float(self.radius),
            "edge_residual_px": float(self.edge_residual_px),
            "circle_px": [float(x) for x in self.circle_px], "edge_points": int(self.edge_points),
            "silhouette_center": None if self.silhouette_center is None
            else [float(x) for x in self.silhouette_center],
            "bounce": float(self.bounce),
            "excluded": [[int(r), int(c)] for r, c in self.excluded],
            "limb_depth": None if self.limb_depth is None
            else [float(x) for x in self.limb_depth],
        }

    @classmethod
    def from_dict(cls, d: dict) -> Sphere:
        sc = d.get("silhouette_center")
        return cls(np.asarray(d["center"], float), float(d["radius"]),
                   tuple(float(x) for x in d["circle_px"]), float(d["edge_residual_px"]),
                   int(d["edge_points"]), None if sc is None else np.asarray(sc, float),
                   float(d.get("bounce", 0.0)),
                   [(int(r), int(c)) for r, c in d.get("excluded", [])],
                   None if d.get("limb_depth") is None
                   else tuple(float(x) for x in d["limb_depth"]))


@dataclass
class SpheresResult:
    """The spheres of a capture and the stage frame they define.

    Attributes
    ----------
    spheres : list of Sphere — in a stable order (by image row, then column).
    stage : StageFrame — from `conventions.stage_frame_from_spheres`.
    shape : (H, W) — size of the photos the spheres were measured in.
    K : (3, 3) float; distortion : (5,) float — the camera they were measured with.
    hinted : bool — the circles came from ``[spheres] circles``.
    calibration : dict — how the centres were refined from the shading (empty: eq. (1) only).
    up_known : bool — the stage's up axis (the floor's normal) is measured: three or more
        spheres not in a line, or ``[stage] up``; otherwise it is only the camera's image-up
        and no floor bounce can be modelled.
    percentile : (H, W) float32 or None — the percentile image (not saved in caches).
    candidates : list of dict — every circle detection considered, kept or not, with the
        reason (`ffls.lights.detect.candidate_record`); written to ``lights.json``.
    """

    spheres: list[Sphere]
    stage: StageFrame
    shape: tuple[int, int]
    K: FloatArray
    distortion: FloatArray
    hinted: bool = False
    calibration: dict = field(default_factory=dict)
    percentile: NDArray[np.float32] | None = field(default=None, repr=False)
    up_known: bool = True
    candidates: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "version": SPHERES_VERSION, "candidates": self.candidates,
            "spheres": [s.to_dict() for s in self.spheres],
            "stage": self.stage.to_dict(), "shape": list(self.shape),
            "K": np.asarray(self.K).tolist(), "distortion": np.asarray(self.distortion).tolist(),
            "hinted": self.hinted, "calibration": self.calibration, "up_known": self.up_known,
        }

    @classmethod
    def from_dict(cls, d: dict) -> SpheresResult:
        return cls([Sphere.from_dict(s) for s in d["spheres"]], StageFrame.from_dict(d["stage"]),
                   tuple(d["shape"]), np.asarray(d["K"], float),
                   np.asarray(d["distortion"], float), bool(d.get("hinted", False)),
                   dict(d.get("calibration") or {}), None, bool(d.get("up_known", True)),
                   list(d.get("candidates") or []))

    def key(self) -> str:
        """A digest of the geometry (for per-photo cache keys)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def pixels(self, footprint: Footprint | None = None, min_cos_view: float = 0.2,
               max_pixels_one_ray: int = 1000, cell_samples: int = 1) -> list[SpherePixels]:
        """The shading pixels of every sphere (see `sphere_pixels`)."""
        return [sphere_pixels(s.center, s.radius, self.K, self.distortion, self.shape,
                              footprint, min_cos_view, excluded=s.excluded,
                              max_pixels_one_ray=max_pixels_one_ray, cell_samples=cell_samples)
                for s in self.spheres]

    def read_pixels(self, grow_px: float = 2.0, max_pixels_one_ray: int = 1000,
                    cell_samples: int = 1) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(rows, cols) covering every sphere's pixels, and their cells' samples, after its
        centre moves by up to `grow_px` pixels (see `sphere_read_pixels`), concatenated."""
        sets = [sphere_read_pixels(s.center, s.radius, self.K, self.distortion, self.shape,
                                   excluded=s.excluded, grow_px=grow_px,
                                   max_pixels_one_ray=max_pixels_one_ray,
                                   cell_samples=cell_samples)
                for s in self.spheres]
        if not sets:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        return (np.concatenate([r for r, _ in sets]), np.concatenate([c for _, c in sets]))


def frame_centers(spheres: Sequence[Sphere],
                  relative_rms: Sequence[float | None] | None = None) -> FloatArray:
    """(K, 3) the centres the stage frame's plane is fitted to, camera frame.

    The shading pins a centre across the line of sight far better than the silhouette, but
    its depth less surely: interreflections the model lacks pull it by millimetres, and the
    plane of four centres 0.5 m apart tilts by a quarter of a degree.  The silhouette's depth
    (eq. 1) is as good as its radius: δz = z · σᵣ / r, σᵣ the standard error of the mean edge
    radius (edge residual / √edge points) — fine on a 35 px sphere, poor on a 12 px one.  Each
    centre keeps its calibrated line of sight, at the inverse-variance mean of the two depths,
    the shading's error taken as its residual share of the radius (R × relative RMS of the
    calibration; R when not calibrated).  Generalisation grid: stage tilt 0.25° → 0.06° with six
    spheres, 0.58° → 0.10° on a bright floor, 0.012° → 0.007° direct only.

    When every sphere also carries its depth from the silhouettes photo by photo at l·v = 0
    (``limb_depth``, `ffls.lights.limb`; the calibration sets it when the shading left a depth
    at the bound of its move), the plane takes the mean of that depth and the one above.  At
    the bound the shading's depth is no measurement: on issue 10's stage A the object's light,
    which the model lacks, pulls the front spheres' depths there even when started at the
    truth (without the object the bound only clips a silhouette start a radius off;
    `docs/benchmarks.md`, stop 12), and the limb depths' own errors (edge biases of a few
    hundredths of a pixel) are independent of it.  All spheres or none:
    the limb depths share a bias of their own, and a plane through depths of both kinds would
    tilt by the difference.  The light fits keep the calibrated centres.

    Parameters
    ----------
    spheres : the spheres (``center`` calibrated, ``silhouette_center`` by eq. (1),
        ``limb_depth`` optional).
    relative_rms : (K,) each sphere's calibration residual, optional.
    """
    out = []
    rel = list(relative_rms) if relative_rms is not None else [None] * len(spheres)
    with_limb = bool(spheres) and all(
        s.limb_depth is not None and np.isfinite(s.limb_depth[0]) for s in spheres)
    for s, rr in zip(spheres, rel, strict=True):
        c = np.asarray(s.center, dtype=np.float64)
        z_cal = float(np.linalg.norm(c))
        z = z_cal
        if s.silhouette_center is not None:
            z_sil = float(np.linalg.norm(np.asarray(s.silhouette_center, dtype=np.float64)))
            sigma_sil = z_sil * s.edge_residual_px / np.sqrt(max(s.edge_points, 1)) \
                / max(float(s.circle_px[2]), 1e-9)
            sigma_cal = s.radius * (float(rr) if rr is not None and np.isfinite(rr) else 1.0)
            if np.isfinite(sigma_sil) and sigma_sil > 0 and sigma_cal > 0:
                w = sigma_sil ** 2 / (sigma_sil ** 2 + sigma_cal ** 2)  # the calibrated weight
                z = w * z_cal + (1.0 - w) * z_sil
        if with_limb:
            z = 0.5 * (z + float(s.limb_depth[0]))
        out.append(c / z_cal * z)
    return np.array(out)


def occluded_pixels(
    image: NDArray, center: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, low: float = 0.25, high: float = 1.6,
) -> list[tuple[int, int]]:
    """Pixels inside a sphere's outline that do not show the sphere: the matte's holes.

    In the per-pixel maximum over the photos every visible point of a white sphere is lit by
    some photo, so the sphere is nearly uniformly bright there; a pixel far darker (below `low`
    × the sphere's median) or brighter (above `high` ×) than that is something in front of it
    — the object, a stand, a cable.  The holes are grown by one pixel (their edges are
    mixed pixels).

    Returns
    -------
    list of (row, col).
    """
    from scipy.ndimage import binary_dilation

    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape
    u0, v0, r0 = outline_circle(center, radius, K, distortion)
    j0, j1 = max(0, int(v0 - r0) - 2), min(h, int(v0 + r0) + 3)
    i0, i1 = max(0, int(u0 - r0) - 2), min(w, int(u0 + r0) + 3)
    jj, ii = np.mgrid[j0:j1, i0:i1]
    rays = pixels_to_rays(np.stack([ii.ravel(), jj.ravel()], -1), K, distortion)
    t, hit = intersect_sphere(rays, center, radius)
    c = np.asarray(center, dtype=np.float64)
    normals = (rays * np.where(hit, t, 0.0)[:, None] - c) / radius
    # Well inside the outline only: rim pixels are partly background.
    inside = (hit & (-np.einsum("ij,ij->i", normals, rays) >= 0.3)).reshape(jj.shape)
    if inside.sum() < 10:
        return []
    sub = img[j0:j1, i0:i1]
    med = float(np.median(sub[inside]))
    bad = inside & ((sub < low * med) | (sub > high * med))
    if not bad.any():
        return []
    bad = binary_dilation(bad, iterations=1) & inside
    rows, cols = np.nonzero(bad)
    return [(int(r + j0), int(c + i0)) for r, c in zip(rows, cols, strict=True)]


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


def fit_sphere(
    image: NDArray, circle: Sequence[float], radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, iterations: int = 3,
) -> Sphere:
    """Sub-pixel silhouette and equation (1) for one sphere seen at `circle` in `image`.

    The profiles are first taken across the circle, then — once a centre is known — across the
    exact projected outline of the fitted sphere (an ellipse off the optical axis, bent by any
    lens distortion), which removes the circle's misfit from the edge search.

    Raises
    ------
    ValueError
        Too few silhouette points for a fit.
    """
    circ = tuple(float(x) for x in circle)
    pts, wts = radial_edges(image, circ)
    falloff = 0.1
    # Fewer than a tenth of the profiles is too thin a base for the first centre.
    enough = max(12, int(0.1 * max(48, int(8 * np.pi * circ[2]))))
    if len(pts) < enough:
        # A rim that no light ever reaches head-on (every light in front of the sphere, as in
        # DiLiGenT) darkens towards the edge all round: keep those profiles, whose half-level
        # point is still within a few tenths of a pixel of the outline.
        falloff = np.inf
        pts, wts = radial_edges(image, circ, max_rim_falloff=falloff)
    contrast = 0.3
    if len(pts) < enough:
        # A glossy sphere's highlights near its rim make a few profiles far brighter than the
        # rest: measure the others' contrast against a lower share of the brightest.
        contrast = 0.02
        pts, wts = radial_edges(image, circ, max_rim_falloff=falloff, min_contrast=contrast)
    if len(pts) < 12:
        raise ValueError("too few silhouette edge points")
    center, res = fit_center(pts, radius, K, distortion, weights=wts)
    for _ in range(iterations):
        pts, wts = outline_edges(image, center, radius, K, distortion, circ[2],
                                 max_rim_falloff=falloff, min_contrast=contrast)
        if len(pts) < 12 and (falloff, contrast) != (np.inf, 0.02):
            falloff, contrast = np.inf, 0.02  # as above, met only on the exact outline
            pts, wts = outline_edges(image, center, radius, K, distortion, circ[2],
                                     max_rim_falloff=falloff, min_contrast=contrast)
        if len(pts) < 12:
            raise ValueError("too few silhouette edge points")
        center, res = fit_center(pts, radius, K, distortion, initial=center, weights=wts)
    inliers = np.abs(res) < max(1.0, 3.0 * 1.4826 * np.median(np.abs(res)))
    rms = float(np.sqrt(np.mean(res[inliers] ** 2)))
    return Sphere(center, float(radius), outline_circle(center, radius, K, distortion), rms,
                  int(inliers.sum()),
                  excluded=occluded_pixels(image, center, radius, K, distortion))


def plane_defined(centers: ArrayLike) -> bool:
    """Whether sphere centres fix a plane (three or more, not in a line)."""
    c = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    if len(c) < 3:
        return False
    s = np.linalg.svd(c - c.mean(axis=0), compute_uv=False)
    return bool(s[1] > 1e-3 * s[0])
