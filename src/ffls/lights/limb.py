"""Each sphere's depth from its silhouettes in the photos, at l·v = 0: the stage plane's depths.

Equation (1) (Masselus et al. 2002, §5) fits a centre to the silhouette in three dimensions;
its depth is R / sin α, α the half-angle of the outline's cone.  The stage's plane needs that
depth to a millimetre or two (issue 10's stage A: 0.06° of tilt per millimetre between the
front and the back pair), and three things stand in the way:

* **The limb's shading.**  Just inside the rim the normal turns towards the camera as
  √(2δ/r) (δ pixels in from the rim, r the radius): a light with a component l·v towards the
  camera (v the unit vector from the sphere towards the camera) brightens the inside as √δ,
  steeper than the straight line the edge detector extrapolates to the rim, and the edge comes
  out inside the outline — the sphere too far; a light from behind the rim's plane (l·v < 0)
  darkens it, and the sphere comes out too near.  Measured photo by photo on issue stage A:
  10–20 mm of depth per unit of l·v, on every sphere (`docs/benchmarks.md`, stop 11).  At
  l·v = 0 the √ term is gone: the depth is taken there, each photo's edges at the angle
  α₀ + β (l·v) from the centre's ray.
* **The blur.**  Even at l·v = 0 the half-level crossing lies 0.02–0.03 px inside the
  outline: the blurred rim's slope and the outline's curvature (`ffls.lights.silhouette.
  blur_shift`, which the edges here are corrected by).  The depth error it leaves grows as
  the depth over the radius squared, so a stage of spheres at different distances tilts.
* **One-sided rims.**  The side towards the floor is never lit, and its edge is lost against a
  dark floor: the arcs a photo shows trade the depth against a shift of the line of sight.
  Photos lit from different sides show different arcs, so all of them fitted at once fix the
  line of sight too (`silhouette_depth`); one photo's depth along a given line of sight
  (`depth_along`) inherits that line's error (on stage A the object's light
  pulls the shading's line of sight 0.08 px, and those depths 5 mm).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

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
# The depth at l·v = 0 needs at least this many photos' silhouettes, spread over l·v by at
# least `MIN_LIMB_SPREAD` (standard deviation): otherwise it is extrapolated, not measured.
MIN_PHOTOS = 5
MIN_LIMB_SPREAD = 0.15
# At most this many edge profiles a photo (`photo_edges`).
MAX_PROFILES = 1500
# Where the edge points' robust loss turns linear (pixels).
EDGE_LOSS_PX = 0.3
# How far a blur-corrected edge moves with where the outline falls on the pixel grid (pixels of
# radius; exact renders of discs, `tests/test_silhouette.py`): the floor of a silhouette
# depth's standard error at the blur of a photo of the profiles' shortest reach.
EDGE_PHASE_PX = 0.01
# `silhouette_depth`: fits, the photos' weights renewed after each; a photo whose edges sit
# this many times the photos' median residual off the others' weighs a half.
PHOTO_ROUNDS = 4
PHOTO_LOSS_MEDIANS = 2.0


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


def photo_edges(
    images: Sequence[ArrayLike],
    lights: Sequence[ArrayLike | None],
    center: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
    blur_corrected: bool = True,
) -> tuple[list[FloatArray | None], FloatArray]:
    """Each photo's silhouette points about the outline of the sphere at `center`, freed of
    the blur's bias (`ffls.lights.silhouette.blur_shift`; ``blur_corrected=False``: the plain
    half-level points), and its l·v.

    Parameters
    ----------
    images : J luminance images (H, W), or objects indexable by integer (rows, cols) arrays
        (`ffls.imaging.windows.PixelImage`): only a window around the outline is read.
    lights : J unit directions from the sphere towards each photo's light, camera frame
        (None: the photo has no light; skipped).
    center : (3,) — the calibrated centre, camera frame; radius : float.

    Returns
    -------
    edges : J arrays (P_j, 2) of sub-pixel edge points (u, v), None where the photo has no
        light or its rim gives fewer than `MIN_EDGE_POINTS`.
    limb : (J,) float — l·v, NaN where the photo has no light.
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
    edges: list[FloatArray | None] = [None] * len(images)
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
                              outline=outline - np.array([i0, j0]),
                              blur_corrected=blur_corrected)
        limb[j] = float(np.dot(normalize(np.asarray(light, dtype=np.float64)), to_camera))
        if len(pts) >= MIN_EDGE_POINTS:
            edges[j] = pts + np.array([i0, j0])
    return edges, limb


def silhouette_depth(
    edges: Sequence[ArrayLike | None],
    limb: ArrayLike,
    line_of_sight: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
) -> tuple[float, float, float, int] | None:
    """The depth at l·v = 0 from every photo's silhouette at once, the line of sight with it.

    Every edge ray of photo j makes the angle α₀ + β (l·v)ⱼ with the axis (eq. (1), with the
    limb's term of the module docstring); the axis (two angles about `line_of_sight`), α₀ and
    β are one least-squares fit over all edge points (Cauchy loss at `EDGE_LOSS_PX`), each
    photo weighed by how well its edges follow the others' (Cauchy at `PHOTO_LOSS_MEDIANS` ×
    the photos' median of their median absolute residual: a photo whose rim met a shadow or
    the object counts little), `PHOTO_ROUNDS` times.  The depth is R / sin α₀.

    Parameters
    ----------
    edges : J arrays (P_j, 2) of edge points, or None (`photo_edges`).
    limb : (J,) — each photo's l·v.
    line_of_sight : (3,) — the centre the axis starts from, camera frame.
    radius : float — capture units; K : (3, 3); distortion : (5,) or None.

    Returns
    -------
    (depth, its standard error, depth per unit l·v, photos) in capture units, or None when
    fewer than `MIN_PHOTOS` photos have edges, their l·v are too alike (`MIN_LIMB_SPREAD`), or
    the fit fails.  The standard error is the photos' scatter about the fit (each photo's
    median residual) carried to α₀ by a weighted straight line in l·v, and `EDGE_PHASE_PX` of
    image radius that no number of photos averages away (times the square of the profiles'
    reach over its shortest, for a photo blurred as a large sphere's reach expects).
    """
    x_all = np.asarray(limb, dtype=np.float64)
    used = [j for j, pts in enumerate(edges) if pts is not None and np.isfinite(x_all[j])]
    x_photo = x_all[used]
    if len(used) < MIN_PHOTOS or np.std(x_photo) < MIN_LIMB_SPREAD:
        return None
    rays = [pixels_to_rays(np.asarray(edges[j], dtype=np.float64).reshape(-1, 2), K,
                           distortion) for j in used]
    photo = np.concatenate([np.full(len(r), i) for i, r in enumerate(rays)])
    bounds = np.cumsum([len(r) for r in rays])[:-1]  # where one photo's edges end

    def photo_medians(values: FloatArray) -> FloatArray:
        return np.array([np.median(v) for v in np.split(values, bounds)])

    rays_all = np.concatenate(rays)
    x = x_photo[photo]
    start = np.asarray(line_of_sight, dtype=np.float64)
    axis0 = normalize(start)
    t1 = normalize(np.cross(axis0, [0.0, 1.0, 0.0] if abs(axis0[1]) < 0.9 else [1.0, 0.0, 0.0]))
    t2 = np.cross(axis0, t1)
    focal = 0.5 * (float(np.asarray(K)[0, 0]) + float(np.asarray(K)[1, 1]))
    norm = float(np.linalg.norm(start))
    alpha_start = float(np.arcsin(radius / norm)) if norm > radius else \
        float(np.median(np.arccos(np.clip(rays_all @ axis0, -1.0, 1.0))))

    def residual_px(p: FloatArray) -> FloatArray:
        axis = normalize(axis0 + p[0] * t1 + p[1] * t2)
        return focal * (np.arccos(np.clip(rays_all @ axis, -1.0, 1.0)) - (p[2] + p[3] * x))

    weight = np.ones(len(used))
    p = np.array([0.0, 0.0, alpha_start, 0.0])
    for _ in range(PHOTO_ROUNDS):
        sw = np.sqrt(weight[photo])
        try:
            sol = least_squares(lambda q, sw=sw: sw * residual_px(q), p, loss="cauchy",
                                f_scale=EDGE_LOSS_PX, x_scale=np.full(4, 1.0 / focal))
        except ValueError:  # residuals not finite at the start
            return None
        if not np.all(np.isfinite(sol.x)):
            return None
        p = sol.x
        res = residual_px(p)
        med = photo_medians(np.abs(res))
        scale = max(float(np.median(med)), 1e-12)
        weight = 1.0 / (1.0 + (med / (PHOTO_LOSS_MEDIANS * scale)) ** 2)
    alpha = float(p[2])
    if not 0.0 < alpha < 0.5 * np.pi:
        return None
    depth = float(radius / np.sin(alpha))
    ddepth = -radius * np.cos(alpha) / np.sin(alpha) ** 2  # d depth / d α
    offsets = photo_medians(res) / focal
    A = np.stack([np.ones_like(x_photo), x_photo], axis=1)
    sigma2 = float(np.sum(weight * offsets ** 2) / max(len(used) - 2, 1))
    cov = sigma2 * np.linalg.inv((A * weight[:, None]).T @ A)
    # The photos' scatter, and the edges' error no number of photos averages away: where the
    # outline falls on the pixel grid (`EDGE_PHASE_PX`), at the blur the profiles' reach is made
    # for; a larger reach is made for a wider blur (`profile_half_width`), whose variance the
    # second-order correction's remainder grows with.  Upscaled 12-MP renders: edges 0.6–0.8 px
    # inside after the correction, 5–7 mm of depth.
    r_px = focal * np.tan(alpha)
    floor_px = EDGE_PHASE_PX * (profile_half_width(r_px) / profile_half_width(0.0)) ** 2
    se = abs(ddepth) * float(np.sqrt(max(cov[0, 0], 0.0) + (floor_px / focal) ** 2))
    return depth, se, float(ddepth * p[3]), len(used)


def outline_ring_pixels(circles: Sequence[Sequence[float]], shape: tuple[int, int],
                        margin_px: float = 3.0) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) of the band around each image circle (u, v, r) that `photo_edges`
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
