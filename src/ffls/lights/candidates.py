"""Candidate sphere circles in the percentile image: Hough circles and blobs, and their scores.

Masselus et al. 2002, section 5 singles each sphere out with a matte; ffls finds them itself.
OpenCV Hough circles and the bright, compact blobs of the percentile image
(`ffls.lights.percentile`) are the candidates; each is refined on its sub-pixel outline
(`ffls.lights.silhouette.refine_circle`) and scored by how sphere-like its disc is
(`circle_score`); a disc much less clean than the best is not a sphere, and the rest must agree
in size (`SIZE_RANGE`), since the spheres share one radius (`find_candidates`).  The evidence
beyond the disc (the plane of the centres, shading, colour) is `ffls.lights.evidence`.

Circles are (u, v, r) in pixels of the image they are found in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ffls.lights.silhouette import bilinear_samples, refine_circle


def _to_uint8(image: NDArray) -> NDArray[np.uint8]:
    img = np.nan_to_num(np.asarray(image, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    hi = np.percentile(img, 99.7)
    if not hi > 0:
        hi = img.max() if img.max() > 0 else 1.0
    # A gamma of 1/2.2 lifts the dim side of the spheres above the Canny thresholds.
    return np.round(np.clip(img / hi, 0.0, 1.0) ** (1 / 2.2) * 255).astype(np.uint8)


def circle_score(image: NDArray, circle: Sequence[float]) -> dict[str, float]:
    """How much a circle looks like a white sphere in the percentile image.

    Returns a dict with ``contrast`` (inside vs. the ring just outside, relative to inside),
    ``fill`` (share of the inner disc above a third of its median) and ``score`` (their product
    times the edge support around the circumference).
    """
    u, v, r = (float(x) for x in circle)
    h, w = image.shape
    y0, y1 = max(0, int(v - 1.6 * r) - 2), min(h, int(v + 1.6 * r) + 3)
    x0, x1 = max(0, int(u - 1.6 * r) - 2), min(w, int(u + 1.6 * r) + 3)
    jj, ii = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(ii - u, jj - v)
    sub = np.asarray(image[y0:y1, x0:x1], dtype=np.float64)
    inner = sub[d < 0.75 * r]
    ring = sub[(d > r + 1.5) & (d < 1.35 * r + 2)]
    if inner.size < 5 or ring.size < 5:
        return {"contrast": 0.0, "fill": 0.0, "support": 0.0, "score": 0.0}
    med = float(np.median(inner))
    if not med > 0:
        return {"contrast": 0.0, "fill": 0.0, "support": 0.0, "score": 0.0}
    contrast = float(np.clip((med - np.median(ring)) / med, 0.0, 1.0))
    fill = float(np.mean(inner > med / 3))
    # Edge support: share of directions whose profile steps down across the circle.
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    pin = bilinear_samples(image, u + 0.8 * r * np.cos(ang), v + 0.8 * r * np.sin(ang))
    pout = bilinear_samples(image, u + (r + 2.5) * np.cos(ang), v + (r + 2.5) * np.sin(ang))
    support = float(np.mean(pin - pout > 0.1 * med))
    return {"contrast": contrast, "fill": fill, "support": support,
            "score": contrast * fill * support}


def find_circles(
    image: NDArray,
    min_radius: float = 5.0,
    max_radius: float | None = None,
    count: int | None = None,
    min_score: float = 0.35,
) -> list[tuple[float, float, float]]:
    """Sphere circles (u, v, r) in pixels in a percentile image, best first: the candidates of
    `find_candidates` that pass its screening, at most `count`."""
    circles = [c for c, _, reason in find_candidates(image, min_radius, max_radius, min_score)
               if reason is None]
    return circles[:count] if count else circles


def find_candidates(
    image: NDArray,
    min_radius: float = 5.0,
    max_radius: float | None = None,
    min_score: float = 0.35,
) -> list[tuple[tuple[float, float, float], float, str | None]]:
    """Candidate sphere circles in a percentile image, best first, each screened by its disc.

    Hough circles (OpenCV, gradient and gradient-ALT methods, several accumulator scales) give
    candidates; each is scored by `circle_score`; overlapping candidates keep the best; a disc
    much less clean than the best is not a sphere, and the rest must agree in size (the
    largest set of radii within a factor `SIZE_RANGE`), since the spheres share one radius.

    Parameters
    ----------
    image : (H, W) float — the percentile luminance image.

    Returns
    -------
    list of (circle (u, v, r) pixels, score, reason) — reason None for a possible sphere, else
    why it is not one.
    """
    import cv2

    h, w = image.shape
    max_radius = max_radius or 0.5 * min(h, w)
    # Hough on at most ~1600 px across (a 24-megapixel photo takes seconds per attempt); the
    # candidates are refined on the full image below.
    factor = max(1, int(np.ceil(max(h, w) / 1600)))
    small = image if factor == 1 else cv2.resize(
        np.asarray(image, np.float32), (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    img8 = _to_uint8(small)
    blurred = cv2.GaussianBlur(img8, (0, 0), 1.0)
    min_radius = max(min_radius / factor, 3.0)
    max_radius = max_radius / factor
    cands: list[tuple[float, float, float]] = []
    attempts = [
        (cv2.HOUGH_GRADIENT_ALT, 1.0, 150.0, 0.75),
        (cv2.HOUGH_GRADIENT_ALT, 1.5, 100.0, 0.6),
        (cv2.HOUGH_GRADIENT, 1.0, 100.0, 15.0),
        (cv2.HOUGH_GRADIENT, 2.0, 60.0, 12.0),
    ]
    for method, dp, p1, p2 in attempts:
        found = cv2.HoughCircles(blurred, method, dp=dp, minDist=max(2.0 * min_radius, 4.0),
                                 param1=p1, param2=p2, minRadius=int(min_radius),
                                 maxRadius=int(np.ceil(max_radius)))
        if found is not None:
            # Best-voted first; a loose accumulator threshold can return thousands.
            cands.extend((factor * (float(c[0]) + 0.5) - 0.5, factor * (float(c[1]) + 0.5) - 0.5,
                          factor * float(c[2])) for c in found.reshape(-1, 3)[:HOUGH_PER_ATTEMPT])
    # Hough's accumulator ranks small discs below the clutter of a busy scene (a 5 px sphere
    # far back on a 24 mm stage); bright compact blobs are a second source of candidates.
    cands.extend((factor * (u + 0.5) - 0.5, factor * (v + 0.5) - 0.5, factor * r)
                 for u, v, r in _blob_circles(small, min_radius, max_radius))
    if not cands:
        return []
    unique: list[tuple[float, float, float]] = []
    for c in cands:
        if all(np.hypot(c[0] - q[0], c[1] - q[1]) > 0.25 * max(c[2], q[2])
               or abs(c[2] - q[2]) > 0.25 * max(c[2], q[2]) for q in unique):
            unique.append(c)
    refined = []
    for c in unique:
        rc = refine_circle(image, c)
        if rc is not None:
            refined.append(rc)
    scored = [(circle_score(image, c)["score"], c) for c in refined]
    return _screen_discs(scored, min_score)


# Candidates kept from each Hough attempt, best-voted first (a loose accumulator threshold
# returns thousands).
HOUGH_PER_ATTEMPT = 24


def _blob_circles(image: NDArray, min_radius: float, max_radius: float,
                  levels: Sequence[float] = (0.15, 0.3, 0.5)) -> list[tuple[float, float, float]]:
    """Circles (u, v, r) of the bright, round, compact blobs of a percentile image.

    In the per-pixel maximum every visible point of a white sphere is lit by some photo, so a
    sphere is a bright disc; thresholded at a few fractions of the bright level (99.7th
    percentile), a sphere is a connected component whose area fills the circle of its
    extent (≥ 0.75) and whose bounding box is square (aspect ≥ 0.75).  Its circle is the
    centroid and √(area/π); `refine_circle` then fits the outline itself.
    """
    import cv2

    img = np.nan_to_num(np.asarray(image, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    hi = float(np.percentile(img, 99.7))
    if not hi > 0:
        return []
    out: list[tuple[float, float, float]] = []
    for level in levels:
        mask = (img > level * hi).astype(np.uint8)
        n, _, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
        for i in range(1, n):
            w, h, area = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT], \
                stats[i, cv2.CC_STAT_AREA]
            r = float(np.sqrt(area / np.pi))
            extent = 0.5 * max(w, h)
            if not min_radius <= r <= max_radius or extent <= 0:
                continue
            if min(w, h) / max(w, h) < 0.75 or area / (np.pi * extent * extent) < 0.75:
                continue
            out.append((float(cent[i, 0]), float(cent[i, 1]), r))
    return out


def _screen_discs(scored: list[tuple[float, tuple[float, float, float]]], min_score: float
                  ) -> list[tuple[tuple[float, float, float], float, str | None]]:
    """Scored circles → distinct candidates, best first, each with the reason it is not a
    sphere (None: it may be one)."""
    scored = sorted(((s, c) for s, c in scored if s >= min_score), key=lambda sc: -sc[0])
    distinct: list[tuple[float, tuple[float, float, float]]] = []
    for s, c in scored:
        if all(np.hypot(c[0] - k[0], c[1] - k[1]) > 0.8 * (c[2] + k[2]) for _, k in distinct):
            distinct.append((s, c))
    if not distinct:
        return []
    best = distinct[0][0]
    out: list[tuple[tuple[float, float, float], float, str | None]] = []
    for s, c in distinct:
        # A white sphere seen all round is the cleanest disc in the picture; anything much less
        # clean (a round part of the object, a highlight) is not one of them.
        reason = None if s >= 0.6 * best else (
            f"a less clean disc than the spheres (score {s:.2f} < 0.6 × the best {best:.2f})")
        out.append((c, s, reason))
    # The spheres share one radius, so their image radii differ only by their distances: the
    # largest set of clean candidates whose radii span at most `SIZE_RANGE` and hold the
    # cleanest or the largest disc is taken as the spheres' (ties: the larger summed score).
    # Eq. (1) and the plane test judge the rest.  The cleanest disc alone would not do: with a
    # bright floor the spheres' discs are no cleaner than a 5 px blob of the object (0.632–0.636
    # against 0.651 on the generalisation grid's "floor albedo 0.3", seed 1), and that blob's
    # window left out all four spheres.  Nor would the count alone: with one sphere, two round
    # things of the object (its 10 px gold ball, a 5 px blob: scores 0.90 and 0.68) outnumber
    # the sphere of 35 px (0.95) — which is both the cleanest and the largest disc there.
    clean = [(c[2], s) for c, s, r in out if r is None]
    anchors = (distinct[0][1][2], max(q for q, _ in clean))
    best_window = max(((sum(1 for q, _ in clean if a <= q <= SIZE_RANGE * a),
                        sum(t for q, t in clean if a <= q <= SIZE_RANGE * a), a)
                       for a, _ in clean
                       if any(a <= anchor <= SIZE_RANGE * a for anchor in anchors)))
    lo = best_window[2]
    for i, (c, s, r) in enumerate(out):
        if r is None and not lo <= c[2] <= SIZE_RANGE * lo:
            out[i] = (c, s, f"image radius {c[2]:.1f} px is outside the spheres' "
                            f"{lo:.1f}–{SIZE_RANGE * lo:.1f} px")
    return out


# How much the spheres' image radii may differ (their distances from the camera): a 24 mm lens
# at 0.6 m sees the near spheres of a stage 2.05× the size of the far ones.
SIZE_RANGE = 3.0
