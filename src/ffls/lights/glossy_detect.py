"""Glossy (black, chrome) spheres found and measured without circle hints (issue 10, item 3).

A glossy sphere's silhouette is no measure of its centre: at the rim a mirror reflects what lies
just behind it (the floor, continuously), a dielectric black sphere's Fresnel reflectance rises
to one there, so the outline blends into the background and its half-level edge sits a quarter
to half a pixel inside on the floor side.  On the generalisation grid's stage (2 chrome, 2 black
spheres, 25–35 px) eq. (1) on those edges puts the centres 1–2 px off across the line of sight
and 2–5 cm too deep; a centre off by δ px turns the reflected ray by 2δ/r (1° for 0.2 px on a
25 px sphere), a depth off by a share ε of the distance turns it by about 2 ε tan α (α the
highlight's angle from the view).  So here:

1. **Detection by the highlights.**  In each photo a glossy sphere shows one compact,
   very bright peak (`highlight_peaks`); Hough circles of the log-compressed maximum image
   (where a black sphere is a dark disc and a chrome one a mirrored one) are candidates, and a
   candidate is a glossy sphere when it holds exactly one peak in most photos
   (`glossy_candidates`).  Of the circles found about one sphere (a chrome sphere's outline
   and the inner ring where it mirrors the dark room), the one kept is chosen with the other
   spheres' by their reflections, which with distant lights agree on one direction a photo
   (`choose_by_reflection`).  Size, eq. (1) and the plane of the centres then judge them as
   they judge matte ones (`ffls.lights.detect.detect_spheres`).
2. **Centres from the highlights and the shadows** (`refine_glossy_centres`).  With the lights
   distant, every sphere of one photo must reflect the *same* light: the highlights pin the
   spheres' positions relative to one another, but not a shift common to all (a translation δ
   of every sphere is undone by turning every light by 2δ/R).  That common shift is pinned by
   the spheres' shadows on the floor: the floor is the plane R below the centres (they rest on
   it), and each shadow's outline is the sphere's silhouette *seen from the light* — eq. (1)
   with the light as an orthographic camera: every floor point X of a shadow's edge satisfies
   ‖(X − C) × L‖ = R.  A lit floor against a shadow is a clean step, unlike a glossy rim.  The
   centres and the photos' lights are fitted together (robust least squares) to both.

`ffls.lights.glossy_spheres` puts these together (with the size and plane tests of matte
spheres), and fits hinted glossy spheres with them.  The directions themselves are then
measured photo by photo (`ffls.lights.glossy`).  Two or fewer spheres
fix no floor plane: their centres stay eq. (1)'s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize, pixels_to_rays, rays_to_pixels, tangent_basis

FloatArray = NDArray[np.float64]

# Highlight blobs (`highlight_peaks`): above this many times the photo's 90th percentile and
# this share of its brightest pixel; a lone pixel needs neighbours this share of it.
PEAK_CONTRAST = 30.0
PEAK_SHARE = 0.01
PEAK_SUPPORT = 0.1
# A candidate is a glossy sphere when it holds exactly one peak in at least this share of the
# photos that have any peak in the best candidate.
HIGHLIGHT_SHARE = 0.5
# Every Hough circle is also refined from a start this many times its radius: a chrome sphere
# whose upper half mirrors the floor shows the Hough transform an inner ring (its lower half's
# reflection of the dark room: 17.8 px on a 25 px sphere), and outside that ring lie the rim
# highlights by which it is judged.  Overlapping candidates keep the best-scored.
GROW_START = 1.3
# A candidate's outline must be seen (`edge_support`) in at least this share of what the best
# candidate's is; a step of this many natural-log units across it counts as seen (×1.35).
EDGE_SHARE = 0.5
EDGE_STEP = 0.3
# Overlapping circles are alternatives for one sphere (`choose_by_reflection`): at most this
# many a sphere; two spheres' reflections that disagree by more than this (degrees) count
# as this (they only say the two disagree).
MAX_ALTERNATIVES = 6
REFLECTION_CAP_DEG = 30.0
# A group leaves its best-scored circle only for one whose reflections agree with the other
# groups' better by this much (degrees, in the mean over them): circles near one outline
# differ by up to 3.4° (integer peak pixels, the rough centre of `reflected_at_peaks`), and
# the nearest-agreeing of them was no nearer the outline; a ring is 20° worse than its outline.
SWITCH_COST_DEG = 5.0
# The glossy centres' fit tries near lights when the distant fit's median highlight residual
# is above this many standard errors, and takes them when they bring it below this share of it.
NEAR_TRY_RMS = 1.0
NEAR_GAIN = 0.5
# Standard errors of the refinement's observations (pixels): a highlight's sub-pixel centre, a
# shadow's edge point.
HIGHLIGHT_SIGMA_PX = 0.15
SHADOW_SIGMA_PX = 0.2


def log_max_image(stack: NDArray) -> FloatArray:
    """(H, W) the logarithm of the per-pixel maximum over the photos, floored at 10⁻⁴ of its
    99.9th percentile: a black sphere is a dark disc on the lit floor, a chrome one shows the
    floor and the dark room, both with an outline, where the linear maximum shows only the
    highlights."""
    mx = np.nan_to_num(np.max(np.asarray(stack, dtype=np.float32), axis=0), nan=0.0,
                       posinf=0.0, neginf=0.0).astype(np.float64)
    hi = float(np.percentile(mx, 99.9))
    return np.log(np.maximum(mx, max(hi, 1e-30) * 1e-4))


def highlight_peaks(image: NDArray) -> tuple[FloatArray, FloatArray]:
    """Compact highlight peaks of one photo, one per bright blob.

    A blob is a connected region above `PEAK_CONTRAST` × the photo's 90th percentile and
    `PEAK_SHARE` × its brightest pixel (a black sphere reflects ~4 % of what a chrome one
    does); its peak is its brightest pixel (a clipped plateau or a noisy top is still one
    blob).  A single pixel whose 8 neighbours average below `PEAK_SUPPORT` of it is a Monte
    Carlo firefly or a hot pixel, not a lobe.

    Parameters
    ----------
    image : (H, W) float — linear luminance.

    Returns
    -------
    uv : (P, 2) float — (u, v) pixel positions; values : (P,) float — their brightness.
    """
    from scipy import ndimage

    im = np.nan_to_num(np.asarray(image, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    top = float(im.max()) if im.size else 0.0
    if not top > 0:
        return np.zeros((0, 2)), np.zeros(0)
    level = max(PEAK_CONTRAST * float(np.percentile(im, 90)), PEAK_SHARE * top)
    labels, n = ndimage.label(im > level, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0)
    idx = np.arange(1, n + 1)
    where = ndimage.maximum_position(im, labels, idx)
    size = ndimage.sum_labels(np.ones_like(im), labels, idx)
    neighbours = (ndimage.uniform_filter(im, size=3) * 9.0 - im) / 8.0
    uv, vals = [], []
    for (r, c), sz in zip(where, size, strict=True):
        if sz < 2 and not neighbours[r, c] > PEAK_SUPPORT * im[r, c]:
            continue
        uv.append((float(c), float(r)))
        vals.append(float(im[r, c]))
    return np.array(uv, dtype=np.float64).reshape(-1, 2), np.array(vals)


def edge_support(logmax: NDArray, circle: Sequence[float]) -> float:
    """Share of 72 directions in which the log-maximum image steps by `EDGE_STEP` or more
    (either way) across the circle: a black sphere is darker than the lit floor, a white or
    chrome one brighter somewhere, the inside of a sphere is neither."""
    from ffls.lights.silhouette import bilinear_samples as _sample

    u, v, r = (float(x) for x in circle)
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    r_in, r_out = max(0.85 * r, r - 3.0), r + max(2.0, 0.08 * r)
    pin = _sample(logmax, u + r_in * np.cos(ang), v + r_in * np.sin(ang))
    pout = _sample(logmax, u + r_out * np.cos(ang), v + r_out * np.sin(ang))
    return float(np.mean(np.abs(pin - pout) > EDGE_STEP))


def _hough(image: NDArray, min_radius: float, max_radius: float
           ) -> list[tuple[float, float, float]]:
    """Hough circles (u, v, r) of an image (OpenCV, the attempts of
    `ffls.lights.candidates.find_candidates`), on its 1st–99.5th percentile range in 8 bits."""
    import cv2

    lo, hi = np.percentile(image, [1.0, 99.5])
    img8 = np.round(np.clip((image - lo) / max(hi - lo, 1e-12), 0.0, 1.0) * 255).astype(np.uint8)
    blurred = cv2.GaussianBlur(img8, (0, 0), 1.0)
    out: list[tuple[float, float, float]] = []
    for method, dp, p1, p2 in [(cv2.HOUGH_GRADIENT_ALT, 1.0, 150.0, 0.75),
                               (cv2.HOUGH_GRADIENT_ALT, 1.5, 100.0, 0.6),
                               (cv2.HOUGH_GRADIENT, 1.0, 100.0, 15.0),
                               (cv2.HOUGH_GRADIENT, 2.0, 60.0, 12.0)]:
        found = cv2.HoughCircles(blurred, method, dp=dp, minDist=max(2.0 * min_radius, 4.0),
                                 param1=p1, param2=p2, minRadius=int(min_radius),
                                 maxRadius=int(np.ceil(max_radius)))
        if found is not None:
            out.extend((float(c[0]), float(c[1]), float(c[2])) for c in found.reshape(-1, 3)[:40])
    return out


def glossy_candidates(
    stack: NDArray, min_radius: float = 4.0, max_radius: float | None = None,
    radius: float | None = None, K: ArrayLike | None = None,
    distortion: ArrayLike | None = None,
) -> tuple[list[tuple[tuple[float, float, float], float, str | None]], FloatArray, FloatArray]:
    """Candidate glossy spheres of a capture, best first, each with the reason it is not one.

    Circles come from Hough on `log_max_image` (refined to its sub-pixel edges, from the Hough
    radius and from `GROW_START` times it); each is
    scored by its *highlight share*: the share of the photos with a peak anywhere (in the
    candidates) in which it holds exactly one `highlight_peaks` peak inside 0.95 of its radius.
    A glossy sphere holds one in nearly every photo; the floor holds none; a circle around two
    spheres, or a sphere and a shiny part of the object, holds two.  Overlapping candidates
    keep the best-scored; with the sphere's `radius` and the camera `K` given, the circle that
    stands for each group of overlapping ones is then the one whose reflections agree best
    with the other groups' (`choose_by_reflection`).

    Parameters
    ----------
    stack : (N, H, W) float — the photos' linear luminance.
    radius : the spheres' radius (capture units); K (3, 3), distortion : the camera.  Both or
        neither.

    Returns
    -------
    candidates : list of (circle (u, v, r) pixels, score, reason or None).
    log_max : (H, W) float — the image the circles were found in.
    peaks : (P, 2) float — every photo's highlight peaks (u, v), pooled.
    """
    from ffls.lights.silhouette import refine_circle

    stack = np.asarray(stack)
    n, h, w = stack.shape
    max_radius = max_radius or 0.5 * min(h, w)
    logmax = log_max_image(stack)
    peaks = [highlight_peaks(stack[j])[0] for j in range(n)]
    circles = []
    def refined_near(c):
        """The circle refined from start c when it stays near it (a glossy outline is
        weak), else None."""
        rc = refine_circle(logmax, c)
        if rc is not None and np.hypot(rc[0] - c[0], rc[1] - c[1]) < 0.25 * c[2] \
                and abs(rc[2] - c[2]) < 0.25 * c[2]:
            return rc
        return None

    grown: list[tuple[float, float, float]] = []  # the larger starts already refined
    for hough in _hough(logmax, min_radius, max_radius):
        starts = [refined_near(hough) or hough]
        big = (hough[0], hough[1], GROW_START * hough[2])
        # The Hough attempts find most circles several times over: one larger start for each
        # (a refinement costs as much as the rest of the detection); it counts only when its
        # refinement holds.
        if not any(np.hypot(big[0] - g[0], big[1] - g[1]) < 0.1 * g[2]
                   and abs(big[2] - g[2]) < 0.1 * g[2] for g in grown):
            grown.append(big)
            starts.append(refined_near(big))
        circles.extend(c for c in starts if c is not None and min_radius <= c[2] <= max_radius)
    pooled = np.concatenate(peaks) if peaks else np.zeros((0, 2))
    if not circles:
        return [], logmax, pooled

    def inside(c, p):
        return np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) < 0.95 * c[2]

    counts = np.array([[int(inside(c, p).sum()) for p in peaks] for c in circles])  # (C, N)
    any_peak = (counts > 0).any(axis=0)
    speaking = max(int(any_peak.sum()), 1)
    share = (counts == 1).sum(axis=1) / speaking
    # A circle inside a sphere (around its highlights only) holds them as well as the sphere's
    # own outline: the outline is told by its edge all round.
    support = np.array([edge_support(logmax, c) for c in circles])
    score = share * support
    order = sorted(range(len(circles)), key=lambda i: (-score[i], circles[i][2]))
    kept: list[int] = []
    groups: list[list[int]] = []  # per kept circle, the circles nested in it (itself first)
    for i in order:
        c = circles[i]
        over = [g for g, k in enumerate(kept)
                if np.hypot(c[0] - circles[k][0], c[1] - circles[k][1]) < circles[k][2] + c[2]]
        if not over:
            kept.append(i)
            groups.append([i])
            continue
        # The same sphere (or overlapping it): the best-scored one stands, the ones whose
        # centre lies on its disc and that hold its highlights are its alternatives.
        k = kept[over[0]]
        if np.hypot(c[0] - circles[k][0], c[1] - circles[k][1]) < min(c[2], circles[k][2]):
            groups[over[0]].append(i)
    best = float(share[order[0]])
    best_support = float(support[order[0]])
    # An alternative must pass the tests below as its group's best-scored circle does.
    groups = [[i for i in g if i == g[0] or (share[i] >= max(HIGHLIGHT_SHARE * best,
                                                             HIGHLIGHT_SHARE * share[g[0]])
                                              and support[i] >= EDGE_SHARE * best_support)]
              for g in groups]
    if radius is not None and K is not None:
        passing = [g for g, k in enumerate(kept)
                   if share[k] >= HIGHLIGHT_SHARE * best and share[k] > 0
                   and support[k] >= EDGE_SHARE * best_support]
        picks = choose_by_reflection([[circles[i] for i in groups[g]] for g in passing], peaks,
                                     radius, K, distortion)
        for g, m in zip(passing, picks, strict=True):
            kept[g] = groups[g][m]
    out: list[tuple[tuple[float, float, float], float, str | None]] = []
    for i in kept:
        c = circles[i]
        reason = None
        if share[i] < HIGHLIGHT_SHARE * best or share[i] <= 0:
            reason = (f"no glossy sphere's highlights (one highlight in {share[i]:.0%} of the "
                      f"photos, the best candidate {best:.0%})")
        elif support[i] < EDGE_SHARE * best_support:
            reason = (f"a less clean disc than the spheres (outline seen in {support[i]:.0%} of "
                      f"its directions, the best candidate {best_support:.0%})")
        out.append((tuple(float(x) for x in c), float(score[i]), reason))
    return out, logmax, pooled


def reflected_at_peaks(circle: Sequence[float], peaks: Sequence[NDArray], radius: float,
                       K: ArrayLike, distortion: ArrayLike | None = None) -> FloatArray:
    """(N, 3) the light direction each photo's highlight gives on the sphere a circle stands
    for (camera frame; NaN where the circle does not hold exactly one peak).

    The sphere is eq. (1)'s rough one for the circle (`ffls.lights.spheres.center_from_circle`:
    its centre on the ray through the circle's, at R / sin α); the direction is the camera ray
    through the peak pixel reflected there (`_reflected`)."""
    from ffls.lights.spheres import center_from_circle

    c = np.asarray(circle, dtype=np.float64)
    center = center_from_circle(c, radius, K, distortion)
    out = np.full((len(peaks), 3), np.nan)
    for j, p in enumerate(peaks):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        hit = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) < 0.95 * c[2]
        if hit.sum() == 1:
            ray = pixels_to_rays(p[hit], K, distortion)
            out[j] = _reflected(ray, center, radius)[0][0]
    return out


def median_angle_deg(a: FloatArray, b: FloatArray) -> float:
    """Median angle (degrees) between two spheres' reflections, (N, 3) each, over the photos
    where both are finite; NaN with fewer than three."""
    both = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    if both.sum() < 3:
        return float("nan")
    cos = np.clip(np.einsum("ij,ij->i", a[both], b[both]), -1.0, 1.0)
    return float(np.degrees(np.median(np.arccos(cos))))


def choose_by_reflection(groups: Sequence[Sequence[Sequence[float]]], peaks: Sequence[NDArray],
                         radius: float, K: ArrayLike, distortion: ArrayLike | None = None
                         ) -> list[int]:
    """Which circle of each group stands for its sphere: the set of circles, one a group,
    whose highlights reflect one light in each photo.

    A chrome sphere seen from above mirrors the lit floor in its upper part and the dark room
    in its lower: its log-maximum image shows an inner ring (17 px on a 25 px sphere) cleaner
    than its outline, and holding all but its rim highlights.  On the ring the rough sphere is
    47 % too far and the highlights' normals are wrong: in the generalisation grid's glossy
    stage (24 photos, seed 4) its reflections were 33–50° off the other spheres', the
    outline's 12–18°, the true circle's 2.5° (integer peak pixels).  With distant lights every
    sphere of a photo reflects one direction, so the circles chosen are those that minimise
    the mean over pairs of groups of the median angle between their reflections (over the
    photos both hold one peak), each pair's angle capped at `REFLECTION_CAP_DEG` so that a
    group that agrees with nothing (a shiny part of the object) pulls no other, plus
    `SWITCH_COST_DEG` for each group whose best-scored circle is left (agreement tells a
    ring from an outline, not the better of two circles near one outline).  Taken
    jointly, not group by group: two chrome rings agree with each other (11° there) better
    than either agrees with the right circles, and one group at a time can settle on them.
    Only circles holding a peak in at least half as many photos as their group's most take
    part; at most `MAX_ALTERNATIVES` a group, fewer when the combinations exceed 10⁶.

    Parameters
    ----------
    groups : per sphere, its candidate circles (u, v, r) pixels, best-scored first (kept on
        ties).
    peaks : per photo, (P, 2) its highlight peaks (u, v).
    radius : the spheres' radius (capture units); K, distortion : the camera.

    Returns
    -------
    list of int — per group, the index of its chosen circle (all 0 with fewer than three
    groups: two spheres that disagree do not say which one is wrong).
    """
    if len(groups) < 3:
        return [0] * len(groups)
    dirs, index = [], []
    for g in groups:
        d = [reflected_at_peaks(c, peaks, radius, K, distortion) for c in g]
        held = np.array([np.isfinite(x[:, 0]).sum() for x in d])
        keep = [m for m in range(len(g)) if m == 0 or held[m] >= 0.5 * held.max()]
        index.append(keep)
        dirs.append([d[m] for m in keep])
    width = MAX_ALTERNATIVES
    while width > 1 and np.prod([min(len(d), width) for d in dirs], dtype=float) > 1e6:
        width -= 1
    dirs = [d[:width] for d in dirs]
    index = [ix[:width] for ix in index]

    def median_angle(a: FloatArray, b: FloatArray) -> float:
        got = median_angle_deg(a, b)  # NaN: no evidence of agreement
        return REFLECTION_CAP_DEG if not np.isfinite(got) else min(got, REFLECTION_CAP_DEG)

    shape = tuple(len(d) for d in dirs)
    total = np.zeros(shape)
    for a in range(len(dirs)):
        for b in range(a + 1, len(dirs)):
            pair = np.array([[median_angle(x, y) for y in dirs[b]] for x in dirs[a]])
            view = [1] * len(dirs)
            view[a], view[b] = shape[a], shape[b]
            total = total + pair.reshape(view)
    for a in range(len(dirs)):  # leaving a group's best-scored circle costs SWITCH_COST_DEG
        cost = np.full(shape[a], SWITCH_COST_DEG * (len(dirs) - 1))
        cost[0] = 0.0
        view = [1] * len(dirs)
        view[a] = shape[a]
        total = total + cost.reshape(view)
    best = np.unravel_index(int(np.argmin(total)), shape)  # first minimum: the best-scored
    return [index[g][int(m)] for g, m in enumerate(best)]


# --------------------------------------------------------------------------------------------
# The centres from the highlights and the shadows
# --------------------------------------------------------------------------------------------


def _reflected(rays: FloatArray, center: FloatArray, radius: float
               ) -> tuple[FloatArray, FloatArray]:
    """The camera rays (M, 3) reflected off the sphere: (directions (M, 3), cos of the view
    angle (M,)).  A ray that misses is taken at the sphere's point nearest to it (so the
    residuals stay smooth while the centre moves)."""
    d, cos_v, _ = _reflected_at(rays, center, radius)
    return d, cos_v


def _reflected_at(rays: FloatArray, center: FloatArray, radius: float
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """`_reflected`, and the points (M, 3) where the rays meet the sphere (camera frame)."""
    b = rays @ center
    disc = b * b - (center @ center - radius * radius)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    Q = rays * t[:, None]
    N = normalize(Q - center)
    cos_v = -np.einsum("ij,ij->i", N, rays)
    d = rays - 2.0 * (-cos_v)[:, None] * N
    return normalize(d), cos_v, Q


def towards_light(L: FloatArray, s: FloatArray | float, X: FloatArray, m: FloatArray
                  ) -> FloatArray:
    """Unit directions from the points X (M, 3) towards a light at m + L/s (camera frame):
    ``normalize(L − s (X − m))``, L (M, 3) or (3,) unit, s ≥ 0 its inverse distance from m
    (s = 0: the distant light L, and smooth through it)."""
    s = np.asarray(s, dtype=np.float64)
    return normalize(L - (s[..., None] if s.ndim else s) * (X - m))


def floor_plane(centers: FloatArray, radius: float) -> tuple[FloatArray, float]:
    """The floor the spheres rest on, (n, d) with n·X = d: the plane of the centres (least
    squares) moved R along its normal away from the camera (at the origin); n points up
    (towards the camera's side)."""
    m = centers.mean(axis=0)
    _, _, vt = np.linalg.svd(centers - m)
    n = vt[2]
    if n @ (-m) < 0:
        n = -n
    return n, float(n @ m - radius)


def shadow_outline(center: FloatArray, radius: float, light: FloatArray, n: FloatArray,
                   d: float, count: int = 180, position: FloatArray | None = None
                   ) -> tuple[FloatArray, FloatArray] | None:
    """The edge of a sphere's shadow on the floor under a distant light, or a point light at
    `position`.

    The cylinder of radius R about the line through C along L meets the floor n·X = d in an
    ellipse.  A point light P at distance D from C casts the cone of the lines from P tangent
    to the sphere: they touch it on the circle about C + (R²/D²)(P − C) of radius
    R √(1 − R²/D²) (`light` is then the unit direction from C towards P).  Returns (points
    (count, 3) on the floor, its centre (3,)), camera frame; None when the light is below the
    floor's horizon (n·L < 0.1) or inside the sphere."""
    nl = float(n @ light)
    if nl < 0.1:
        return None
    e1, e2 = tangent_basis(light)
    ang = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
    if position is None:
        Q = center + radius * ring
        t = (d - Q @ n) / nl
        X = Q + t[:, None] * light
        x0 = center + (d - center @ n) / nl * light
        return X, x0
    P = np.asarray(position, dtype=np.float64)
    D = float(np.linalg.norm(P - center))
    if D <= radius * 1.001:
        return None
    q = (radius / D) ** 2
    Q = center + q * (P - center) + radius * np.sqrt(1.0 - q) * ring
    u = Q - P  # from the light through the tangent points, down to the floor
    un = u @ n
    if np.any(un >= 0):
        return None
    X = P + ((d - P @ n) / un)[:, None] * u
    v = center - P
    x0 = P + (d - P @ n) / float(v @ n) * v
    return X, x0


def shadow_edges(image: NDArray, centers: FloatArray, k: int, radius: float, light: FloatArray,
                 n: FloatArray, d: float, K: NDArray, distortion: NDArray | None,
                 reach_px: float = 3.5, position: FloatArray | None = None) -> FloatArray:
    """Sub-pixel points (P, 2) of sphere `k`'s shadow edge in one photo (`radial_edges` along
    rays from the shadow's centre through its predicted outline, `shadow_outline`), where the
    floor there is in view: inside the image, off every sphere's disc (with a 2 px margin
    beyond the profile's reach `reach_px`)."""
    from ffls.lights.silhouette import outline_circle, radial_edges

    got = shadow_outline(centers[k], radius, light, n, d, position=position)
    if got is None:
        return np.zeros((0, 2))
    X, x0 = got
    if np.any(X[:, 2] <= 0) or x0[2] <= 0:
        return np.zeros((0, 2))
    pts = rays_to_pixels(X, K, distortion)
    c0 = rays_to_pixels(x0[None], K, distortion)[0]
    h, w = image.shape
    m = reach_px + 1.0
    ok = (pts[:, 0] > m) & (pts[:, 0] < w - 1 - m) & (pts[:, 1] > m) & (pts[:, 1] < h - 1 - m)
    for c in centers:
        u, v, r = outline_circle(c, radius, K, distortion)
        ok &= np.hypot(pts[:, 0] - u, pts[:, 1] - v) > r + 2.0 + reach_px
    if ok.sum() < 10:
        return np.zeros((0, 2))
    r_mean = float(np.mean(np.linalg.norm(pts - c0, axis=1)))
    if not r_mean > 3.0:
        return np.zeros((0, 2))
    got_pts, _ = radial_edges(image, (c0[0], c0[1], r_mean), center_px=c0, outline=pts[ok],
                              half_width=reach_px, max_rim_falloff=np.inf)
    return got_pts


def _observed_highlights(stack: NDArray, centers: FloatArray, radius: float, K: NDArray,
                         distortion: NDArray | None) -> list[list]:
    """Per photo, per sphere, the chosen highlight (`ffls.lights.glossy`) or None."""
    from ffls.lights.glossy import choose_consistent, glossy_pixels, highlight_candidates

    shape = stack.shape[1:]
    pix = [glossy_pixels(c, radius, K, distortion, shape) for c in centers]
    out = []
    for j in range(len(stack)):
        cands = []
        for c, sp in zip(centers, pix, strict=True):
            if len(sp) < 10:
                cands.append([])
                continue
            y = np.asarray(stack[j], dtype=np.float64)[sp.rows, sp.cols]
            cands.append(highlight_candidates(y, np.zeros(len(y), bool), sp, c, radius, K,
                                              distortion))
        out.append(choose_consistent(cands))
    return out


def refine_glossy_centres(
    stack: NDArray, centers: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, rounds: int = 3, min_cos_view: float = 0.3,
    restarts: int = 1,
) -> tuple[FloatArray, dict]:
    """Glossy sphere centres fitted to the photos' highlights and the spheres' shadows
    (`fit_glossy_centres`), then fitted again `restarts` times about the centres found.

    Why again: the fit's weak prior holds each centre near where it starts, and a glossy
    silhouette can start 5–10 px off (24 photos of the generalisation grid's glossy stage: a
    chrome disc found 5 px wide of its radius); held there, the four centres ended +0.3 to
    +1.0 mm too deep and the lights 0.1–0.2° off.  Started from its own result, the prior no
    longer pulls away from what the highlights and shadows say (every depth within 0.3 mm).
    A restart that is refused leaves the first fit's centres.  ``moved_px`` counts from
    `centers`.
    """
    C0 = np.array(centers, dtype=np.float64)
    C, info = _fit_and_again(stack, C0, radius, K, distortion, rounds, min_cos_view, restarts,
                             near=False)
    h_far = info.get("highlight_rms")
    if "distant light per photo" in info.get("refused", "") or (
            "refused" not in info and h_far is not None and h_far > NEAR_TRY_RMS):
        # The highlights disagree with one distant light per photo: near lights (a hand-held
        # lamp) are fitted with their distances; refused too, the distant fit's record stands.
        C_near, info_near = _fit_and_again(stack, C0, radius, K, distortion, rounds,
                                           min_cos_view, restarts, near=True)
        h_near = info_near.get("highlight_rms")
        if "refused" not in info_near and ("refused" in info or h_near < NEAR_GAIN * h_far):
            C, info = C_near, info_near
        else:
            info["near_refused"] = info_near.get("refused", f"no better ({h_near:.2f})")
    if "moved_px" in info:
        focal = 0.5 * (float(np.asarray(K)[0, 0]) + float(np.asarray(K)[1, 1]))
        info["moved_px"] = [_moved_px(c, c0, focal) for c, c0 in zip(C, C0, strict=True)]
    return C, info


def _fit_and_again(stack: NDArray, C0: FloatArray, radius: float, K: ArrayLike,
                   distortion: ArrayLike | None, rounds: int, min_cos_view: float,
                   restarts: int, near: bool) -> tuple[FloatArray, dict]:
    """`fit_glossy_centres` from C0, then `restarts` times from its own result (a refused
    restart leaves the last accepted fit)."""
    C, info = fit_glossy_centres(stack, C0, radius, K, distortion, rounds, min_cos_view, near)
    for _ in range(restarts):
        if "refused" in info:
            break
        again, info_again = fit_glossy_centres(stack, C, radius, K, distortion, rounds,
                                               min_cos_view, near)
        if "refused" in info_again:
            break
        C, info = again, info_again
    return C, info


def _moved_px(c: FloatArray, c0: FloatArray, focal: float) -> float:
    """How far a centre moved from c0 across the line of sight, in pixels."""
    return float(focal * np.linalg.norm(np.cross(c - c0, c0 / np.linalg.norm(c0)))
                 / np.linalg.norm(c0))


def fit_glossy_centres(
    stack: NDArray, centers: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, rounds: int = 3, min_cos_view: float = 0.3,
    near: bool = False,
) -> tuple[FloatArray, dict]:
    """Glossy sphere centres fitted to the photos' highlights and the spheres' shadows.

    Unknowns: every centre Cₖ and every photo's (distant) light Lⱼ.  Residuals, each in units
    of its standard error, soft-L1 loss:

    - a highlight: the camera ray through its sub-pixel centre, reflected off sphere k
      (law of reflection, `ffls.lights.glossy`), against Lⱼ; error 2σ/(r cos θ_v);
    - a shadow edge point: its camera ray meets the floor (the centres' plane lowered by R,
      `floor_plane`) at X, and ‖(X − Cₖ) × Lⱼ‖ − R = 0 (eq. (1), seen from the light); error
      σ px on the floor;
    - a weak prior: eq. (1)'s silhouette centre, 2 px across the line of sight, R along it.

    The shadow edges are re-read about the fitted geometry each round.

    With `near`, each photo's light is a point at m + Lⱼ/sⱼ (m the starting centres' mean),
    its inverse distance 0 ≤ sⱼ ≤ 1/(2 ρ) a third unknown (ρ the largest distance of a
    starting centre from m): a highlight's reflection is then compared with the direction
    from its point Q towards the light, normalize(Lⱼ − sⱼ (Q − m)) (`towards_light`, smooth
    through sⱼ = 0, the distant light), and a shadow edge point X lies on a line from the
    light tangent to the sphere, ‖(X − Cₖ) × u‖ = R with u = normalize(Lⱼ − sⱼ (X − m))
    (its edges read about the cone's outline, `shadow_outline`).  Under a hand-held light
    1.4–2.5 m away, the highlights of four glossy spheres 0.4 m apart disagree with any one
    direction by 10–16°: the distant fit refuses, and eq. (1)'s centres, 1–8 cm off, gave
    lights 10° off.

    Parameters
    ----------
    stack : (N, H, W) float — linear luminance; centers : (K, 3) camera frame, eq. (1)'s.
    radius : capture units; K, distortion : the camera.

    Returns
    -------
    centers : (K, 3) float — refined (the input when the fit is refused).
    info : dict — ``photos``, ``highlights``, ``shadow_points``, ``highlight_rms``
        (normalised), ``shadow_rms_px``, ``moved_px``, and ``refused`` (why, when refused).
    """
    from scipy.optimize import least_squares

    from ffls.lights.glossy import highlight_sigma

    K = np.asarray(K, dtype=np.float64)
    dist = None if distortion is None else np.asarray(distortion, dtype=np.float64)
    C0 = np.array(centers, dtype=np.float64)
    k_n = len(C0)
    info: dict = {}
    if k_n < 3:
        return C0, {"refused": "fewer than three spheres fix no floor plane"}
    focal = 0.5 * (K[0, 0] + K[1, 1])
    hls = _observed_highlights(stack, C0, radius, K, dist)
    # Photos where at least two spheres show a highlight well inside their disc.
    obs = []  # (photo, sphere, ray, sigma_rad)
    for j, picks in enumerate(hls):
        row = []
        for k, h in enumerate(picks):
            if h is None:
                continue
            cv = float(h.normal @ h.view)
            if cv < min_cos_view:
                continue
            r_px = focal * radius / np.linalg.norm(C0[k])
            ray = pixels_to_rays(np.asarray(h.center_px)[None], K, dist)[0]
            row.append((j, k, ray, highlight_sigma(HIGHLIGHT_SIGMA_PX, r_px, cv)))
        if len({k for _, k, _, _ in row}) >= 2:
            obs.extend(row)
    photos = sorted({j for j, _, _, _ in obs})
    if len(photos) < 3:
        return C0, {"refused": f"highlights on two or more spheres in only {len(photos)} photos"}
    pj = {j: i for i, j in enumerate(photos)}
    # Initial lights: the mean reflected direction of each photo's highlights.
    L0 = []
    for j in photos:
        ds = [_reflected(ray[None], C0[k], radius)[0][0] for jj, k, ray, _ in obs if jj == j]
        L0.append(normalize(np.mean(ds, axis=0)))
    L0 = np.array(L0)
    bases = [tangent_basis(v) for v in L0]
    m0 = C0.mean(axis=0)
    s_max = 0.5 / max(float(np.max(np.linalg.norm(C0 - m0, axis=1))), 1e-9)
    n_s = len(photos) if near else 0
    h_j = np.array([pj[j] for j, _, _, _ in obs])
    h_k = np.array([k for _, k, _, _ in obs])
    h_ray = np.array([r for _, _, r, _ in obs])
    h_sig = np.array([s for _, _, _, s in obs])
    z0 = np.linalg.norm(C0, axis=1)
    sight = C0 / z0[:, None]
    prior_lat = 2.0 * z0 / focal  # 2 px across the line of sight
    prior_dep = np.full(k_n, radius)

    n_ab = 2 * len(photos)

    def unpack(x):
        C = x[:3 * k_n].reshape(k_n, 3)
        ab = x[3 * k_n:3 * k_n + n_ab].reshape(-1, 2)
        L = normalize(L0 + ab[:, :1] * np.array([b[0] for b in bases])
                      + ab[:, 1:] * np.array([b[1] for b in bases]))
        inv = x[3 * k_n + n_ab:] if near else np.zeros(len(photos))
        return C, L, inv

    def residuals(x, sh_rays, sh_j, sh_k, sh_sig):
        C, L, inv = unpack(x)
        res = []
        for k in range(k_n):
            sel = h_k == k
            if sel.any():
                d, _, Q = _reflected_at(h_ray[sel], C[k], radius)
                target = towards_light(L[h_j[sel]], inv[h_j[sel]], Q, m0) if near \
                    else L[h_j[sel]]
                diff = d - target
                e1 = np.array([bases[i][0] for i in h_j[sel]])
                e2 = np.array([bases[i][1] for i in h_j[sel]])
                res.append(np.einsum("ij,ij->i", diff, e1) / h_sig[sel])
                res.append(np.einsum("ij,ij->i", diff, e2) / h_sig[sel])
        if len(sh_rays):
            n, dd = floor_plane(C, radius)
            t = dd / (sh_rays @ n)
            X = sh_rays * t[:, None]
            u = towards_light(L[sh_j], inv[sh_j], X, m0) if near else L[sh_j]
            dist_line = np.linalg.norm(np.cross(X - C[sh_k], u), axis=1)
            res.append((dist_line - radius) / sh_sig)
        off = C - C0
        along = np.einsum("ij,ij->i", off, sight)
        across = off - along[:, None] * sight
        res.append(np.linalg.norm(across, axis=1) / prior_lat)
        res.append(along / prior_dep)
        return np.concatenate(res)

    x = np.concatenate([C0.ravel(), np.zeros(n_ab), np.full(n_s, 0.25 * s_max)])
    # The robust loss makes a far-off minimum cheap: each round moves a centre by at most two
    # radii (a light by 0.5 rad) from where the round starts.  (Eq. (1)'s glossy depths can be
    # 2.3 R off: a box of 2 R about them kept a black sphere 17 mm deep, and the others with it.)
    step = np.concatenate([np.full(3 * k_n, 2.0 * radius), np.full(n_ab, 0.5)])
    sh_rays = np.zeros((0, 3))
    sh_j = sh_k = np.zeros(0, dtype=int)
    sh_sig = np.zeros(0)
    # The first rounds read the shadows' edges over a longer reach: eq. (1)'s glossy centres
    # put a predicted shadow pixels off its edge (stage seen from 20°: centres 2 px and 14 cm
    # off ended 1–2 cm off with a 3.5 px reach from the start).
    reaches = [10.0, 6.0] + [3.5] * max(1, rounds)
    for reach in reaches:
        C, L, inv = unpack(x)
        n, dd = floor_plane(C, radius)
        rays, js, ks, sig = [], [], [], []
        for j in photos:
            for k in range(k_n):
                light, position = L[pj[j]], None
                if near and inv[pj[j]] > 0:
                    position = m0 + L[pj[j]] / inv[pj[j]]
                    light = normalize(position - C[k])
                pts = shadow_edges(stack[j], C, k, radius, light, n, dd, K, dist, reach,
                                   position=position)
                if len(pts) < 8:
                    continue
                r = pixels_to_rays(pts, K, dist)
                cosg = np.abs(r @ n)
                tt = dd / (r @ n)
                rays.append(r)
                js.append(np.full(len(r), pj[j]))
                ks.append(np.full(len(r), k))
                # A pixel's footprint on the floor: z/f across, stretched by the grazing view.
                sig.append(SHADOW_SIGMA_PX * np.abs(tt) / focal / np.maximum(cosg, 0.2))
        if rays:
            sh_rays, sh_j, sh_k = np.concatenate(rays), np.concatenate(js), np.concatenate(ks)
            sh_sig = np.concatenate(sig)
        lo, hi = x[:len(step)] - step, x[:len(step)] + step
        if near:  # the inverse distances: anywhere from a distant light to 2 ρ from m
            lo, hi = np.r_[lo, np.zeros(n_s)], np.r_[hi, np.full(n_s, s_max)]
        sol = least_squares(residuals, x, args=(sh_rays, sh_j, sh_k, sh_sig), loss="soft_l1",
                            f_scale=3.0, x_scale="jac", max_nfev=200, bounds=(lo, hi))
        if not np.all(np.isfinite(sol.x)):
            return C0, {"refused": "the highlight and shadow fit diverged (non-finite centre)"}
        x = sol.x
    C, L, inv = unpack(x)
    r_all = residuals(x, sh_rays, sh_j, sh_k, sh_sig)
    n_h = 2 * len(obs)
    h_rms = float(np.sqrt(np.median(r_all[:n_h] ** 2)))
    # The residuals come sphere by sphere (both components of each of its highlights).
    per_sphere, at = [], 0
    for k in range(k_n):
        m = 2 * int((h_k == k).sum())
        per_sphere.append(float(np.sqrt(np.median(r_all[at:at + m] ** 2))) if m else None)
        at += m
    s_res = r_all[n_h:n_h + len(sh_rays)]
    info.update(photos=len(photos), highlights=len(obs), shadow_points=int(len(sh_rays)),
                highlight_rms=h_rms, highlight_rms_per_sphere=per_sphere,
                shadow_rms_px=float(np.sqrt(np.median(s_res ** 2)) * SHADOW_SIGMA_PX)
                if len(s_res) else None,
                moved_px=[_moved_px(c, c0, focal) for c, c0 in zip(C, C0, strict=True)])
    if near:
        # Each photo's light distance from the centres' mean (None: fitted as distant).
        info["model"] = "near"
        info["light_distances"] = [None if q <= 1e-9 else float(np.linalg.norm(
            L[i] / q + m0 - C.mean(axis=0))) for i, q in enumerate(inv)]
    if len(sh_rays) < 20 * k_n:
        info["refused"] = f"too few shadow edge points ({len(sh_rays)}) to pin the centres"
        return C0, info
    if h_rms > 4.0:
        # The highlights do not agree on one light per photo (near lights, for the distant fit?).
        info["refused"] = (f"the highlights do not agree on one {'near' if near else 'distant'}"
                           f" light per photo (median residual {h_rms:.1f} standard errors)")
        return C0, info
    return C, info


def glossy_silhouette(logmax: NDArray, circle: Sequence[float], radius: float, K: NDArray,
                      distortion: NDArray | None, highlights: NDArray | None = None,
                      iterations: int = 2, maximum: NDArray | None = None):
    """A first centre for a glossy sphere: eq. (1) on the sub-pixel edges of the log-maximum
    image (`ffls.lights.silhouette.radial_edges`, `ffls.lights.spheres.fit_center`), re-read
    about the fitted outline.

    Only a start (`refine_glossy_centres` moves it): so no rim-falloff test (a matte
    sphere's terminator test; a glossy rim brightens or darkens at will), and when the edges
    are too few, or the fit leaves the candidate's circle (its centre by a quarter of the
    radius, its radius by a tenth), or leaves out the sphere's own highlights (`highlights`,
    the pooled peaks within 1.1 radii of the candidate: every one lies on the disc; one in 20
    may be astray), the circle's own centre and eq. (1)'s distance R / sin α
    (`center_from_circle`) are taken.  (A black sphere seen from 20° reflects the bright floor
    in its lower part: its edges there came out 6 px inside.)

    `maximum` (the linear maximum image, optional) is tried first: a shiny white sphere's
    outline is a clean step there, which the logarithm moves outwards (its half level is
    near the floor's: 9–10 mm too near on 40 px spheres of `tests/test_robust_model.py`,
    against 1 mm), where a chrome one mirroring the floor has no clean edge at all.

    Returns
    -------
    ffls.lights.spheres.Sphere — ``edge_residual_px`` NaN when the circle was taken.
    """
    from ffls.lights.silhouette import outline_circle, outline_edges, radial_edges
    from ffls.lights.spheres import (
        Sphere,
        center_from_circle,
        fit_center,
        fit_sphere,
    )

    circ = tuple(float(x) for x in circle)
    fallback = Sphere(center_from_circle(circ, radius, K, distortion), float(radius), circ,
                      float("nan"), 0)

    own = np.zeros((0, 2)) if highlights is None else np.asarray(highlights, np.float64)
    own = own[np.hypot(own[:, 0] - circ[0], own[:, 1] - circ[1]) < 1.1 * circ[2]]

    def near(c) -> bool:  # the fit stayed on the candidate's circle and holds its highlights
        if not np.all(np.isfinite(c)):
            return False
        u, v, r = outline_circle(c, radius, K, distortion)
        if not (np.hypot(u - circ[0], v - circ[1]) < 0.25 * circ[2]
                and abs(r - circ[2]) < 0.1 * circ[2]):
            return False
        inside = np.hypot(own[:, 0] - u, own[:, 1] - v) <= r + 1.0
        return bool(len(own) == 0 or inside.mean() >= 0.95)

    # The matte spheres' fit first (its edge tests suit most glossy outlines too).
    for image in ([] if maximum is None else [maximum]) + [logmax]:
        try:
            sph = fit_sphere(image, circ, radius, K, distortion)
        except ValueError:
            continue
        if near(sph.center) and np.isfinite(sph.edge_residual_px):
            return Sphere(sph.center, float(radius), sph.circle_px, sph.edge_residual_px,
                          sph.edge_points)
    pts, wts = radial_edges(logmax, circ, max_rim_falloff=np.inf)
    if len(pts) < 12:
        return fallback
    try:
        center, res = fit_center(pts, radius, K, distortion, weights=wts)
        for _ in range(iterations):
            pts, wts = outline_edges(logmax, center, radius, K, distortion, circ[2],
                                     max_rim_falloff=np.inf)
            if len(pts) < 12:
                return fallback
            center, res = fit_center(pts, radius, K, distortion, initial=center, weights=wts)
    except ValueError:
        return fallback
    if not near(center):
        return fallback
    u, v, r = outline_circle(center, radius, K, distortion)
    inliers = np.abs(res) < max(1.0, 3.0 * 1.4826 * np.median(np.abs(res)))
    return Sphere(center, float(radius), (u, v, r), float(np.sqrt(np.mean(res[inliers] ** 2))),
                  int(inliers.sum()))


def jsonable(info: dict) -> dict:
    """`refine_glossy_centres`' info with non-finite floats as None (for the JSON caches)."""
    out = {}
    for key, v in info.items():
        if isinstance(v, float) and not np.isfinite(v):
            v = None
        elif isinstance(v, list):
            v = [None if isinstance(q, float) and not np.isfinite(q) else q for q in v]
        out[key] = v
    return out


def stack_photos(paths: Sequence, load, max_photos: int = 48, max_pixels: int = 2_000_000
                 ) -> tuple[NDArray[np.float32], int]:
    """(N, h, w) float32 luminance of up to `max_photos` evenly spread photos, and the factor
    they were reduced by (1 when H·W ≤ `max_pixels`; an integer block average otherwise)."""
    import cv2

    n = len(paths)
    pick = sorted(set(np.linspace(0, n - 1, min(n, max_photos)).round().astype(int).tolist()))
    out, factor = [], 1
    for idx in pick:
        lum = np.asarray(load(paths[idx]), dtype=np.float32)
        if not out:
            h, w = lum.shape
            while h * w / factor**2 > max_pixels:
                factor += 1
        if factor > 1:
            h, w = lum.shape
            lum = cv2.resize(lum, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
        out.append(lum)
    return np.stack(out), factor
