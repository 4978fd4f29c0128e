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
2. **Centres from the highlights and the shadows**: the centres found here are only a start;
   `ffls.lights.glossy_fit` fits them and the photos' lights to the highlights and to the
   spheres' shadows on the floor (`ffls.lights.shadows`), and `glossy_silhouette` gives that
   fit its start (eq. (1) on the log-maximum image).

`ffls.lights.glossy_spheres` puts these together (with the size and plane tests of matte
spheres), and fits hinted glossy spheres with them.  The directions themselves are then
measured photo by photo (`ffls.lights.glossy`).  Two or fewer spheres
fix no floor plane: their centres stay eq. (1)'s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import pixels_to_rays
from ffls.lights.glossy import reflect_camera_rays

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
    through the peak pixel reflected there (`ffls.lights.glossy.reflect_camera_rays`)."""
    from ffls.lights.spheres import center_from_circle

    c = np.asarray(circle, dtype=np.float64)
    center = center_from_circle(c, radius, K, distortion)
    out = np.full((len(peaks), 3), np.nan)
    for j, p in enumerate(peaks):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        hit = np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) < 0.95 * c[2]
        if hit.sum() == 1:
            ray = pixels_to_rays(p[hit], K, distortion)
            out[j] = reflect_camera_rays(ray, center, radius)[0][0]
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
