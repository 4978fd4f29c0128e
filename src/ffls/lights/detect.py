"""Finding the spheres of a capture: the percentile image, Hough candidates, their scores.

Masselus et al. 2002, section 5 singles each sphere out with a matte; ffls finds them itself:
a per-pixel high percentile over the photos (every visible side of a sphere is lit in some
photo), OpenCV Hough circles for candidates, scored by how sphere-like their disc is and kept
when their sizes agree (`[spheres] circles` hints override).  The geometry of each kept sphere
(silhouette edges, the centre by equation (1), pixel normals) is `ffls.lights.spheres`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.cache import read_cached, stamp_line
from ffls.conventions import normalize, stage_frame_from_spheres
from ffls.display import luminance
from ffls.errors import CaptureError, FflsError
from ffls.imaging.windows import reduced_factor
from ffls.lights.spheres import (
    SPHERES_VERSION,
    SpheresResult,
    _sample,
    fit_sphere,
    frame_centers,
    plane_defined,
    refine_circle,
)
from ffls.progress import ProgressCallback

FloatArray = NDArray[np.float64]

# --------------------------------------------------------------------------------------------
# The percentile image
# --------------------------------------------------------------------------------------------


class TopK:
    """Running k-th largest value per pixel over a stream of images (O(k) images of memory).

    The k-th largest of n photos is the (1 − k/n) percentile: every side of a sphere lit by
    some photo shows, while a single glint or hot pixel (k ≥ 2) does not.
    """

    def __init__(self, k: int = 2) -> None:
        self.k = max(1, int(k))
        self._top: NDArray[np.float32] | None = None
        self.count = 0

    def add(self, image: NDArray) -> None:
        x = np.asarray(image, dtype=np.float32)[None]
        if self._top is None:
            self._top = np.full((self.k,) + x.shape[1:], -np.inf, dtype=np.float32)
        elif self._top.shape[1:] != x.shape[1:]:
            raise ValueError(f"image size {x.shape[1:]} differs from {self._top.shape[1:]}")
        if self.k == 1:
            # The maximum (NaN wins, as in the sort below): no 12-MP sort per photo.
            np.maximum(self._top[0], x[0], out=self._top[0])
        else:
            stack = np.concatenate([self._top, x])
            stack.sort(axis=0)
            self._top = stack[1:]
        self.count += 1

    def result(self) -> NDArray[np.float32]:
        """(H, W) the k-th largest value seen (the largest when fewer than k images)."""
        if self._top is None:
            raise ValueError("no images")
        k = min(self.k, self.count)
        return np.ascontiguousarray(self._top[self.k - k])


# --------------------------------------------------------------------------------------------
# Detection: Hough candidates, scored
# --------------------------------------------------------------------------------------------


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
    pin = _sample(image, u + 0.8 * r * np.cos(ang), v + 0.8 * r * np.sin(ang))
    pout = _sample(image, u + (r + 2.5) * np.cos(ang), v + (r + 2.5) * np.sin(ang))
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


# Where the centres of the spheres may lie off their common plane, beyond what the silhouettes'
# depth error allows: a quarter of the radius (spheres not quite alike, an uneven table).
PLANE_SLACK = 0.25
# A silhouette whose radius is off by this many pixels (a pessimistic sub-pixel edge error)
# moves the centre by eq. (1) along the line of sight by ‖C‖·δ/r; three of these are allowed.
EDGE_ERROR_PX = 0.1
# A glossy outline blends into what it reflects: its half-level edges sit a quarter to half a
# pixel inside (eq. (1) depths 2–4 cm deep on the generalisation grid's 25–35 px spheres), up to
# a pixel on a stage seen from 20° in 8-bit JPEG (a chrome sphere 1.0 R off the others' plane);
# a shiny part of the object is 6 R off.
GLOSSY_EDGE_ERROR_PX = 1.0
# A glossy sphere's disc, as detected, is within this share of the size a sphere of the given
# radius has at its refined centre (Hough circles of a glossy outline are a pixel or two off:
# 6 % at 20° in JPEG); a shiny part of the object, fitted as one, was 30 % smaller.
GLOSSY_SIZE_SHARE = 0.15


def coplanar_evidence(
    centers: ArrayLike, radius: float, radii_px: ArrayLike, scores: ArrayLike | None = None,
    up: ArrayLike | None = None, edge_error_px: float = EDGE_ERROR_PX,
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Which sphere centres lie on the plane most of them share (the spheres stand on one table).

    A round part of the object of another size gets, from eq. (1) with the spheres' radius, a
    centre at the wrong depth; one at another height sits above the plane.  Every triple of
    centres (or, with the stage's up axis known, every centre with that normal) proposes a
    plane; the one with the most centres within tolerance wins (ties: the larger summed
    detection score, then the smaller RMS distance).  The tolerance of centre i is
    ``PLANE_SLACK·R + 3·‖Cᵢ‖·EDGE_ERROR_PX/rᵢ·|n·Ĉᵢ|`` — the depth error of eq. (1) for a
    silhouette radius off by `EDGE_ERROR_PX`, projected on the plane's normal.

    Parameters
    ----------
    centers : (K, 3) camera frame; radius : capture units; radii_px : (K,) image radii.
    scores : (K,) detection scores, optional; up : (3,) the stage's up axis, optional.
    edge_error_px : float — the silhouette's edge error behind the depth tolerance
        (`EDGE_ERROR_PX`; a glossy outline's is larger, `GLOSSY_EDGE_ERROR_PX`).

    Returns
    -------
    on_plane : (K,) bool — all True when fewer than 4 centres (3 without `up`) decide nothing.
    distance : (K,) float — each centre's distance from the plane, in sphere radii (NaN when
        undecided).
    """
    from itertools import combinations

    C = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    k = len(C)
    r_px = np.asarray(radii_px, dtype=np.float64)
    sc = np.ones(k) if scores is None else np.asarray(scores, dtype=np.float64)
    need = 3 if up is not None else 4
    if k < need:
        return np.ones(k, dtype=bool), np.full(k, np.nan)
    dist_c = np.linalg.norm(C, axis=1)
    sight = C / dist_c[:, None]
    depth_sigma = dist_c * edge_error_px / np.maximum(r_px, 1.0)
    planes = []
    if up is not None:
        n = normalize(np.asarray(up, dtype=np.float64))
        planes = [(n, float(n @ C[i])) for i in range(k)]
    else:
        for i, j, m in combinations(range(k), 3):
            n = np.cross(C[j] - C[i], C[m] - C[i])
            size = np.linalg.norm(n)
            # Nearly collinear triples fix no plane.
            if size < 1e-3 * max(np.linalg.norm(C[j] - C[i]), np.linalg.norm(C[m] - C[i])) ** 2:
                continue
            n = n / size
            planes.append((n, float(n @ C[i])))
    best = None
    for n, d in planes:
        dist = np.abs(C @ n - d)
        tol = PLANE_SLACK * radius + 3.0 * depth_sigma * np.abs(sight @ n)
        inl = dist <= tol
        key = (int(inl.sum()), float(sc[inl].sum()), -float(np.sqrt(np.mean(dist[inl] ** 2))))
        if best is None or key > best[0]:
            best = (key, inl, dist)
    if best is None:
        return np.ones(k, dtype=bool), np.full(k, np.nan)
    _, inl, dist = best
    if up is None and inl.sum() >= 3:
        # Refit the plane to all its centres (least squares) for the distances reported.
        P = C[inl]
        _, _, vt = np.linalg.svd(P - P.mean(axis=0))
        n = vt[2]
        dist = np.abs((C - P.mean(axis=0)) @ n)
        tol = PLANE_SLACK * radius + 3.0 * depth_sigma * np.abs(sight @ n)
        inl = inl | (dist <= tol)
    return inl, dist / radius


def plane_screen(fitted: list[dict], radius: float, stage_up, edge_error_px: float,
                 what: str) -> list[dict]:
    """`coplanar_evidence` on the fitted candidates: each off the plane gets its reason
    (`what` says how its centre was found) and the distance; the others are returned."""
    on, dplane = coplanar_evidence(
        [r["sphere_fit"].center for r in fitted], radius,
        [r["circle_px"][2] for r in fitted], [r["score"] for r in fitted], stage_up,
        edge_error_px)
    for r, ok, dd in zip(fitted, on, dplane, strict=True):
        if np.isfinite(dd):
            r["plane_distance_radii"] = float(dd)
        if not ok:
            r["reason"] = (f"its centre ({what}) is {dd:.1f} radii off the plane of the other "
                           "spheres' centres (a round part of another size or height; "
                           "[spheres] coplanar = false if the spheres stand at different "
                           "heights)")
    return [r for r in fitted if r["reason"] is None]


def detect_spheres(
    percentile: NDArray,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
    hints: Sequence[Sequence[float]] | None = None,
    count: int | None = None,
    stage_origin: ArrayLike | None = None,
    stage_up: ArrayLike | None = None,
    coplanar: bool = True,
    candidates: Sequence[tuple[tuple[float, float, float], float, str | None]] | None = None,
) -> SpheresResult:
    """Find and fit the spheres in a percentile image; say why every other candidate is not one.

    Candidates (`find_candidates`) are fitted by eq. (1) (`fit_sphere`); a candidate becomes a
    sphere when its disc is clean, its silhouette fits a sphere (edge residual within 4× the
    median), and — with `coplanar` — its centre lies on the plane of the others' centres
    (`coplanar_evidence`).  The photos' evidence (shading, colour) is `screen_spheres`.

    Parameters
    ----------
    percentile : (H, W) float — per-pixel high percentile of the photos' luminance.
    radius : float — the spheres' radius, capture units.
    K, distortion : the camera.
    hints : list of (u, v, r_px), optional — ``[spheres] circles``; skips detection (hints win
        over every piece of evidence).
    count : int, optional — keep at most this many detected spheres (the best scored).
    stage_origin, stage_up : (3,), optional — ``[stage]`` overrides (camera frame).
    coplanar : bool — ``[spheres] coplanar``: the spheres stand on one plane.
    candidates : list of (circle, score, reason), optional — found already (on a reduced
        image, `coarse_percentile`), instead of `find_candidates` on `percentile`.

    Returns
    -------
    SpheresResult — with ``candidates``: one dict per candidate (see `candidate_record`).

    Raises
    ------
    CaptureError
        No sphere found or none could be fitted.
    """
    img = np.asarray(percentile, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
    if hints:
        found = [(tuple(float(x) for x in c), float("nan"), None) for c in hints]
    else:
        found = list(candidates) if candidates is not None else find_candidates(img)
        if not any(r is None for _, _, r in found):
            raise CaptureError("no spheres found in the photos (give [spheres] circles hints "
                               "in ffls.toml)")
    cands: list[dict] = []
    for c, score, reason in found:
        rec = candidate_record(c, score, reason)
        cands.append(rec)
        if reason is not None:
            continue
        try:
            sph = fit_sphere(img, c, radius, K, dist)
        except ValueError:
            if hints:
                raise CaptureError(f"no clean silhouette at the hinted circle {list(c)}") from None
            rec["reason"] = "no clean silhouette (too few edge points)"
            continue
        if not (np.all(np.isfinite(sph.center)) and np.isfinite(sph.edge_residual_px)):
            if hints:
                raise CaptureError(f"the silhouette fit diverged at the hinted circle {list(c)}")
            rec["reason"] = "the silhouette fit diverged (non-finite centre)"
            continue
        rec["sphere_fit"] = sph
        rec["center_camera"] = [float(x) for x in sph.center]
    fitted = [r for r in cands if "sphere_fit" in r]
    if not fitted:
        raise CaptureError("no sphere silhouette could be fitted")
    if not hints and len(fitted) > 1:
        # A silhouette that is not a circle (part of the object) fits a sphere badly.
        ref = float(np.median([r["sphere_fit"].edge_residual_px for r in fitted]))
        for r in fitted:
            e = r["sphere_fit"].edge_residual_px
            if e > max(0.25, 4.0 * ref):
                r["reason"] = (f"its silhouette is not a sphere's (edge residual {e:.2f} px, "
                               f"the others' median {ref:.2f} px)")
        fitted = [r for r in fitted if r["reason"] is None]
    if not hints and coplanar and fitted:
        fitted = plane_screen(fitted, radius, stage_up, EDGE_ERROR_PX,
                              f"eq. 1 with radius {radius:g}")
    if count and not hints:
        for r in fitted[count:]:
            r["reason"] = f"beyond the {count} best-scored spheres asked for"
        fitted = fitted[:count]
    if not fitted:
        raise CaptureError("no sphere silhouette could be fitted")
    return assemble_spheres(cands, img.shape, K, dist, bool(hints), stage_origin, stage_up,
                            np.asarray(percentile, dtype=np.float32))


def candidate_record(circle: Sequence[float], score: float, reason: str | None) -> dict:
    """The ``lights.json`` record of one candidate: ``circle_px`` [u, v, r], ``score`` (disc
    cleanness, None for a hint), ``reason`` (None: kept as a sphere), ``center_camera`` (by
    eq. (1), when fitted); evidence added as it is measured (``plane_distance_radii``,
    ``inconsistent_photos`` [failed, photos], ``chroma_difference``), ``evidence`` (what a
    rejected one lacks, `evidence_of`) and ``sphere`` (its index when kept, else None)."""
    return {"circle_px": [float(x) for x in circle],
            "score": None if not np.isfinite(score) else float(score),
            "reason": reason, "center_camera": None, "sphere": None}


# The piece of evidence a rejected candidate lacks (``"evidence"`` in its record), by its reason.
EVIDENCE = (("less clean disc", "disc"), ("image radius", "size"), ("not the size", "size"),
            ("glossy sphere's highlights", "highlights"), ("silhouette", "silhouette"),
            ("off the plane", "plane"), ("shading does not follow", "shading"),
            ("colour", "colour"), ("best-scored", "count"), ("calibration", "calibration"))


def evidence_of(reason: str | None) -> str | None:
    """``"disc"``, ``"size"``, ``"highlights"`` (glossy), ``"silhouette"``, ``"plane"``,
    ``"shading"``, ``"colour"``, ``"count"`` or ``"calibration"``: what a candidate rejected for
    `reason` lacks."""
    if reason is None:
        return None
    return next((tag for key, tag in EVIDENCE if key in reason), "other")


def assemble_spheres(cands: list[dict], shape, K, dist, hinted: bool, stage_origin, stage_up,
                     percentile=None) -> SpheresResult:
    """The kept candidates (those with a fit and no reason) as a `SpheresResult`, in a stable
    order (by image row, then column), the stage frame from their centres."""
    for r in cands:
        r["evidence"] = evidence_of(r["reason"])
    kept = [r for r in cands if r["reason"] is None and r.get("sphere_fit") is not None]
    kept.sort(key=lambda r: (round(r["sphere_fit"].circle_px[1]
                                   / max(r["sphere_fit"].circle_px[2], 1.0)),
                             r["sphere_fit"].circle_px[0]))
    for r in cands:
        r["sphere"] = None
    for i, r in enumerate(kept):
        r["sphere"] = i
    spheres = [r["sphere_fit"] for r in kept]
    centers = np.array([s.center for s in spheres])
    stage = stage_frame_from_spheres(frame_centers(spheres),
                                     centers.mean(axis=0) if stage_origin is None
                                     else stage_origin, stage_up)
    return SpheresResult(spheres, stage, tuple(shape), K, dist, hinted=hinted,
                         percentile=percentile,
                         up_known=stage_up is not None or plane_defined(centers),
                         candidates=[{k: v for k, v in r.items() if k != "sphere_fit"}
                                     for r in cands])


# A candidate whose shading does not follow the light the other spheres see in more than this
# share of the photos where they agree (and where that light reaches its visible side) is not a
# sphere.  A part of the object is shadowed or lit by it in most photos; a real sphere standing
# in front of the object is shadowed by it in the back-lit ones — four of twelve photos of an
# even hemisphere in the generalisation grid — and the photo's own check drops it there, so only
# a candidate that fails more often than it follows is turned away.
SHADING_FAIL_SHARE = 0.5
# Fewer photos than this where the others' light reaches a candidate say nothing either way (a
# 5 px sphere far back is reached by a few of twelve).
SHADING_MIN_PHOTOS = 5
# The evidence of the photos is read from at most this many of them (evenly spread).
SCREEN_PHOTOS = 12
# Largest difference of rg-chromaticity (R/(R+G+B), G/(R+G+B)) from the other spheres' under the
# same light for a neutral sphere: JPEG noise and a coloured floor bounce stay far below.
MAX_CHROMA_DIFFERENCE = 0.03


def sphere_chroma(radiance: NDArray, sp, direction: ArrayLike) -> FloatArray | None:
    """rg-chromaticity (2,) of a sphere's well-lit pixels (N·L > 0.3) in one photo, or None."""
    rgb = np.asarray(sp.read(radiance)).astype(np.float64)
    lit = (sp.mean_normals @ np.asarray(direction, dtype=np.float64)) > 0.3
    lit &= np.all(np.isfinite(rgb), axis=1)
    if lit.sum() < 10:
        return None
    mean = rgb[lit].mean(axis=0)
    total = float(mean.sum())
    if not total > 0:
        return None
    return mean[:2] / total


def light_reaches(pixels: Sequence, direction: ArrayLike, min_lit_pixels: int
                  ) -> NDArray[np.bool_]:
    """(K,) whether a light from `direction` (camera frame, unit) lights at least
    2 × `min_lit_pixels` of each sphere's visible pixels (N·L > 0.1), by geometry alone."""
    d = np.asarray(direction, dtype=np.float64)
    return np.array([int(np.count_nonzero(sp.mean_normals @ d > 0.1)) >= 2 * min_lit_pixels
                     for sp in pixels], dtype=bool)


def screen_spheres(
    spheres: SpheresResult,
    photos: Sequence[tuple[NDArray, NDArray]],
    params=None,
    neutral: bool = True,
    stage_origin: ArrayLike | None = None,
    stage_up: ArrayLike | None = None,
) -> SpheresResult:
    """Keep only the spheres whose shading and colour are a sphere's, from a spread of photos.

    (b) In each photo the light of every sphere is estimated together
    (`ffls.lights.model.estimate_light`: its own fit, and agreement with the others'
    direction); in the photos where the other spheres follow one light, a candidate that does
    not (dark, poorly fitted or pointing elsewhere) in more than `SHADING_FAIL_SHARE` of them
    is not a sphere.  (c) With `neutral`, its rg-chromaticity under each light, compared with
    the median of the others', must stay within `MAX_CHROMA_DIFFERENCE` (median over photos).
    At most `SCREEN_PHOTOS` photos (evenly spread) are read.  Hinted spheres are kept whatever
    the evidence; glossy spheres found without hints bring their own (`_found_glossy`).

    Parameters
    ----------
    spheres : SpheresResult — from `detect_spheres`.
    photos : sequence of (radiance (H, W, 3), saturated (H, W)).
    params : ffls.lights.model.LightsParams, optional.

    Returns
    -------
    SpheresResult — the spheres that pass, candidates updated with the evidence.
    """
    from ffls.lights.model import estimate_light, fit_pixels
    from ffls.lights.params import LightsParams
    from ffls.lights.robust import residual_thresholds

    params = params or LightsParams()
    k = len(spheres.spheres)
    if spheres.hinted or k < 2 or len(photos) < 3 or _found_glossy(spheres):
        return spheres
    # Indices, not a list of the photos: a photo may be made on access (`ScatteredPhotos`).
    keep = sorted(set(np.linspace(0, len(photos) - 1, min(len(photos), SCREEN_PHOTOS))
                      .round().astype(int).tolist()))
    pixels = fit_pixels(spheres, params)
    # Before calibration the silhouettes' centres are a pixel off here and there, so a fixed
    # poor-fit share set on calibrated renders calls sound spheres poor; the fits are first run
    # with no RMS limit (the disagreement test still drops gross misfits) and judged below by
    # the residuals of all candidates pooled over these photos.
    loose = replace(params, max_relative_rms=np.inf)
    used = np.zeros((len(keep), k), dtype=bool)
    rms = np.full((len(keep), k), np.nan)
    reached = np.ones((len(keep), k), dtype=bool)
    chroma = np.full((len(keep), k, 2), np.nan)
    valid = np.zeros(len(keep), dtype=bool)
    for j, photo in enumerate(keep):
        rad, sat = photos[photo]
        try:
            e = estimate_light(rad, sat, spheres, pixels, loose)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            continue
        if not e.per_sphere:
            continue
        valid[j] = True
        if e.ok:
            reached[j] = light_reaches(pixels, spheres.stage.directions_to_camera(
                np.asarray(e.direction, dtype=np.float64)), params.min_lit_pixels)
        for row in e.per_sphere:
            i = int(row["sphere"])
            used[j, i] = bool(row["used"]) and e.ok
            if row.get("relative_rms") is not None:
                rms[j, i] = float(row["relative_rms"])
            d = row.get("direction")
            if d is not None and row["used"]:
                c = sphere_chroma(rad, pixels[i],
                                  spheres.stage.directions_to_camera(np.asarray(d)))
                if c is not None:
                    chroma[j, i] = c
    # One threshold for all candidates (median + k·MAD of the pooled residuals,
    # `ffls.lights.robust.residual_thresholds`): a decoy's own bad fits cannot raise its limit.
    pooled = residual_thresholds(rms.reshape(-1, 1), params)[0]
    limit = params.max_relative_rms if pooled is None else pooled
    used &= ~(rms > limit)
    reasons: dict[int, str] = {}
    by_sphere = {r["sphere"]: r for r in spheres.candidates if r.get("sphere") is not None}
    for i in range(k):
        others = np.delete(used, i, axis=1)
        # Photos where the others agree on one light: at least two of them, or all when fewer.
        agree = valid & (others.sum(axis=1) >= min(2, k - 1))
        # A light behind the candidate (as the others see it) says nothing of its shading.
        agree &= reached[:, i]
        n = int(agree.sum())
        bad = int((agree & ~used[:, i]).sum())
        rec = by_sphere.get(i)
        if rec is not None and n:
            rec["inconsistent_photos"] = [bad, n]
        if n >= SHADING_MIN_PHOTOS and bad > SHADING_FAIL_SHARE * n:
            reasons[i] = (f"its shading does not follow the light the other spheres see in "
                          f"{bad} of {n} photos (part of the object, shadowed by it?)")
    if neutral:
        for i in range(k):
            if i in reasons:
                continue
            ref_idx = [m for m in range(k) if m != i and m not in reasons]
            if not ref_idx:
                continue
            ref = np.nanmedian(chroma[:, ref_idx], axis=1) if len(ref_idx) > 1 else \
                chroma[:, ref_idx[0]]
            diff = np.max(np.abs(chroma[:, i] - ref), axis=1)
            diff = diff[np.isfinite(diff)]
            if len(diff) == 0:
                continue
            dc = float(np.median(diff))
            rec = by_sphere.get(i)
            if rec is not None:
                rec["chroma_difference"] = dc
            if dc > MAX_CHROMA_DIFFERENCE:
                reasons[i] = (f"its colour is not the other spheres' (rg-chromaticity off by "
                              f"{dc:.3f} under the same light; [spheres] neutral = false if "
                              "the spheres are not all grey)")
    if not reasons or len(reasons) >= k:
        return spheres
    return drop_spheres(spheres, reasons, stage_origin, stage_up)


def _found_glossy(spheres: SpheresResult) -> bool:
    """The spheres were found as glossy ones (`detect_glossy_spheres`): their evidence is their
    highlights — one per photo, reflecting one light with the others' (the refinement's
    residuals) — not a Lambertian shading nor a neutral colour (a chrome sphere shows the
    colours around it)."""
    return any("glossy_refinement" in r for r in spheres.candidates)


def drop_spheres(spheres: SpheresResult, reasons: dict[int, str],
                 stage_origin: ArrayLike | None = None, stage_up: ArrayLike | None = None
                 ) -> SpheresResult:
    """`spheres` without the spheres indexed in `reasons` (their candidates keep the reason);
    the remaining spheres renumbered and the stage frame rebuilt from their centres."""
    cands = [dict(r) for r in spheres.candidates]
    by_sphere = {r["sphere"]: r for r in cands if r.get("sphere") is not None}
    for i, sph in enumerate(spheres.spheres):
        rec = by_sphere.get(i)
        if rec is None:
            rec = candidate_record(sph.circle_px, float("nan"), None)
            rec["center_camera"] = [float(x) for x in sph.center]
            cands.append(rec)
        rec["sphere_fit"] = sph
        if i in reasons:
            rec["reason"] = reasons[i]
    out = assemble_spheres(cands, spheres.shape, spheres.K, spheres.distortion, spheres.hinted,
                           stage_origin, stage_up, spheres.percentile)
    out.calibration = dict(spheres.calibration)
    return out


def limit_spheres(spheres: SpheresResult, count: int | None,
                  stage_origin: ArrayLike | None = None, stage_up: ArrayLike | None = None
                  ) -> SpheresResult:
    """At most `count` spheres: the best-scored (``[spheres] count`` / ``--spheres``)."""
    if not count or spheres.hinted or len(spheres.spheres) <= count:
        return spheres
    by_sphere = {r["sphere"]: r for r in spheres.candidates if r.get("sphere") is not None}
    order = sorted(range(len(spheres.spheres)),
                   key=lambda i: -(by_sphere.get(i, {}).get("score") or 0.0))
    reasons = {i: f"beyond the {count} best-scored spheres asked for" for i in order[count:]}
    return drop_spheres(spheres, reasons, stage_origin, stage_up)


def percentile_image(
    paths: Sequence[Path],
    load: Callable[[Path], NDArray],
    max_photos: int = 48,
    progress: ProgressCallback | None = None,
    k: int = 1,
) -> tuple[NDArray[np.float32], list[str]]:
    """Per-pixel high percentile of the luminance of up to `max_photos` evenly spread photos.

    Parameters
    ----------
    paths : the photos; load : path → (H, W) luminance (may raise `FflsError`: skipped).

    Returns
    -------
    image : (H, W) float32 — the k-th largest value per pixel.
    skipped : list of str — messages for photos that could not be read.

    Notes
    -----
    k = 1 (the maximum) by default: each point of a sphere's rim is then seen under the photo
    that lights it best, which keeps the rim bright all round.  With 16 photos the second
    largest already leaves the rim dim enough to bias the silhouette centres by 0.2 px
    (measured on tests/sphere_scene.py), against 0.02 px for the maximum; a stray bright pixel
    only costs a few edge points, which the robust centre fit discounts.
    """
    n = len(paths)
    if n == 0:
        raise CaptureError("no photos")
    pick = sorted(set(np.linspace(0, n - 1, min(n, max_photos)).round().astype(int).tolist()))
    acc = TopK(k)
    skipped = []
    for i, idx in enumerate(pick):
        try:
            acc.add(load(paths[idx]))
        except (FflsError, ValueError) as exc:
            skipped.append(str(exc))
        if progress:
            progress(i + 1, len(pick))
    if acc.count == 0:
        raise CaptureError(f"none of the photos could be read ({skipped[0]})")
    return acc.result(), skipped


def coarse_percentile(
    paths: Sequence[Path],
    response,
    reference,
    full_shape: tuple[int, int],
    factor: int,
    max_photos: int = 48,
    progress: ProgressCallback | None = None,
    hints: Sequence[Sequence[float]] | None = None,
    jobs: int = 1,
) -> tuple[NDArray[np.float32], list | None]:
    """The percentile image of a large photo set, read coarse to fine (issue 10: 12 MP speed).

    The photos are decoded at 1/`factor` (`ffls.imaging.windows.decode_reduced`), the
    candidates found and screened there (`find_candidates`); then the same photos are read
    again at full resolution in windows around the surviving candidates only
    (`ffls.imaging.windows.load_radiance_windows`), and each window's percentile replaces the
    upsampled coarse one, so that the silhouettes are fitted at full resolution.  The photos
    are read by `jobs` processes (each keeps the maximum of its share; k = 1).

    Returns
    -------
    percentile : (H, W) float32 — full size: full-resolution inside the windows, the coarse
        percentile upsampled elsewhere (for the overview figure).
    candidates : list of (circle (u, v, r) full-resolution pixels, score, reason), or None
        with `hints`.
    """
    import cv2

    from ffls.imaging.windows import circle_window, clip_window

    n = len(paths)
    pick = sorted(set(np.linspace(0, n - 1, min(n, max_photos)).round().astype(int).tolist()))
    chosen = [paths[i] for i in pick]
    jobs = max(1, min(int(jobs), len(chosen)))
    chunks = [chosen[j::jobs] for j in range(jobs)]
    done = [0]

    def tick(count: int) -> None:
        done[0] += count
        if progress:
            progress(done[0], 2 * len(chosen))

    parts = _map(_max_reduced, [(c, factor, response, reference) for c in chunks], jobs, tick)
    images = [im for im, _ in parts if im is not None]
    if not images:
        skipped = [m for _, msgs in parts for m in msgs]
        raise CaptureError(f"none of the photos could be read ({skipped[0] if skipped else '?'})")
    small = images[0]
    for im in images[1:]:
        if im.shape == small.shape:
            np.maximum(small, im, out=small)

    def up(c):  # reduced pixel → full pixel (pixel centres at integers, blocks of `factor`)
        return (factor * (c[0] + 0.5) - 0.5, factor * (c[1] + 0.5) - 0.5, factor * c[2])

    if hints:
        found = None
        circles = [tuple(float(x) for x in c) for c in hints]
    else:
        found = [(up(c), s, r) for c, s, r in find_candidates(small, min_radius=3.0)]
        circles = [c for c, _, r in found if r is None]
    h, w = full_shape
    pct = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    if not circles:
        return pct, found
    # Windows reach past the ring `circle_score` reads (1.35 r + 2) and the edge profiles
    # (± 15 px about the outline).
    boxes = [clip_window(circle_window(u, v, r, reach=1.4, pad=18), (h, w))
             for u, v, r in circles]
    parts = _map(_max_windows, [(c, boxes, response, reference, (h, w)) for c in chunks], jobs,
                 tick)
    for k, box in enumerate(boxes):
        crops = [part[k] for part in parts if part[k] is not None]
        if box is None or not crops:
            continue
        top = crops[0]
        for c in crops[1:]:
            np.maximum(top, c, out=top)
        r0, r1, c0, c1 = box
        pct[r0:r1, c0:c1] = top
    if found is not None:
        # Re-fit each surviving circle at full resolution (the Hough circle was coarse).
        refined = []
        for c, sc, reason in found:
            if reason is None:
                rc = refine_circle(pct, c)
                if rc is None:
                    reason = "no clean silhouette at full resolution"
                else:
                    c, sc = rc, circle_score(pct, rc)["score"]
            refined.append((c, sc, reason))
        found = refined
    return pct, found


def _max_reduced(task) -> tuple[NDArray[np.float32] | None, list[str]]:
    """Worker: the maximum luminance of photos decoded at 1/factor, and the read errors."""
    from ffls.imaging.windows import load_reduced_luminance

    paths, factor, response, reference = task
    acc, skipped = None, []
    for p in paths:
        try:
            lum = load_reduced_luminance(p, factor, response, reference)
        except (FflsError, ValueError) as exc:
            skipped.append(str(exc))
            continue
        if acc is None:
            acc = lum.astype(np.float32, copy=True)
        elif lum.shape == acc.shape:
            np.maximum(acc, lum, out=acc)
    return acc, skipped


def _max_windows(task) -> list[NDArray[np.float32] | None]:
    """Worker: the maximum luminance of photos in each full-resolution window."""
    from ffls.imaging.windows import load_luminance_windows

    paths, boxes, response, reference, shape = task
    tops: list[NDArray[np.float32] | None] = [None] * len(boxes)
    for p in paths:
        try:
            crops = load_luminance_windows(p, boxes, response, reference, shape)
        except (FflsError, ValueError):
            continue
        for k, crop in enumerate(crops):
            if crop is None:
                continue
            if tops[k] is None:
                tops[k] = crop.astype(np.float32, copy=True)
            else:
                np.maximum(tops[k], crop, out=tops[k])
    return tops


def _map(fn, tasks: list, jobs: int, tick: Callable[[int], None] | None = None) -> list:
    """`fn` over `tasks` (each a tuple whose first item is a list of photos), in `jobs`
    processes when more than one; `tick(len(photos))` as each finishes."""
    if jobs <= 1 or len(tasks) <= 1:
        out = []
        for t in tasks:
            out.append(fn(t))
            if tick:
                tick(len(t[0]))
        return out
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(fn, t) for t in tasks]
        out = []
        for t, fut in zip(tasks, futures, strict=True):
            out.append(fut.result())
            if tick:
                tick(len(t[0]))
    return out


# Brightest 0.1 % of the percentile image below this fraction of full scale: nothing was lit.
DARK_LEVEL = 0.01


def detect_spheres_for_capture(
    capture, progress: ProgressCallback | None = None, max_photos: int = 48,
    count: int | None = None, use_cache: bool = True, jobs: int = 1,
) -> SpheresResult:
    """Detect and fit the spheres of a capture (once), cached in ``.ffls-cache/lights``.

    Reads the sphere photos (``[images] spheres_glob`` when a wide camera sees the spheres)
    through `ffls.imaging.linear.load_radiance`.

    Parameters
    ----------
    capture : ffls.capture.manifest.Capture
    progress : callable(done, total), optional.
    jobs : int — processes reading the photos of a large capture (`coarse_percentile`).
    """
    from ffls.imaging.linear import load_radiance, reference_exposure

    if capture.spheres is None:
        raise CaptureError("no [spheres] radius: this capture's light directions are given by "
                           "[lights] file, there are no spheres to fit", capture.manifest_path)
    paths = list(capture.photos_for_spheres)
    cache_file = None
    if use_cache:
        key = _detection_key(capture, paths, max_photos, count)
        cache_file = capture.cache_dir / "lights" / f"spheres-{key[:24]}.json"
        result = read_cached(cache_file, SpheresResult.from_dict, "sphere detection")
        if result is not None:
            try:
                pct_file = cache_file.with_suffix(".npy")
                if pct_file.is_file():
                    result.percentile = np.load(pct_file)
                return limit_spheres(result, count, capture.stage.origin, capture.stage.up)
            except (ValueError, OSError):
                pass

    reference = reference_exposure(paths)
    if _glossy_without_hints(capture):
        result = _detect_glossy(capture, paths, reference, max_photos, progress)
        if cache_file is not None:
            _write_detection(cache_file, result.percentile, result)
        return limit_spheres(result, count, capture.stage.origin, capture.stage.up)
    shape = _photo_shape(paths)
    # Detection needs ~500 px across (Hough costs seconds per attempt on 1000 px); spheres of
    # 20 px radius in a 4000 px photo are 2.5 px there, below Hough's 3 px: photos that small
    # relative to their spheres are rare, and `[spheres] circles` hints serve them.
    factor = 1 if shape is None else reduced_factor(shape, min_size=500)
    found = None
    if factor > 1:
        pct, found = coarse_percentile(paths, capture.camera.response, reference, shape, factor,
                                       max_photos, progress, capture.spheres.circles, jobs)
    else:
        def load(p: Path) -> NDArray:
            return luminance(load_radiance(p, capture.camera.response, reference).radiance)

        pct, _ = percentile_image(paths, load, max_photos, progress)
    try:
        # `count` is applied after the photos' evidence (`screen_spheres`), in the driver.
        result = detect_spheres(
            pct, capture.spheres.radius, capture.camera.K, capture.camera.distortion,
            hints=capture.spheres.circles, count=None,
            stage_origin=capture.stage.origin, stage_up=capture.stage.up,
            coplanar=getattr(capture.spheres, "coplanar", True), candidates=found,
        )
    except CaptureError as exc:
        # Say which capture, and tell a shoot where the lamp never fired from one without spheres.
        if float(np.percentile(pct, 99.9)) < DARK_LEVEL:
            problem = ("every photo is dark: no sphere is lit in any of them (did the lamp fire? "
                       "is the exposure long enough?)")
        else:
            problem = exc.problem
        raise CaptureError(problem, capture.root) from None
    if cache_file is not None:
        _write_detection(cache_file, pct, result)
    return limit_spheres(result, count, capture.stage.origin, capture.stage.up)


def _write_detection(cache_file: Path, image: NDArray, result: SpheresResult) -> None:
    """The detection cache: the result (JSON) and the image it was found in (.npy)."""
    from ffls.files import atomic_path, write_json_atomic

    with atomic_path(cache_file.with_suffix(".npy")) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(image, dtype=np.float32))
    write_json_atomic(cache_file, result.to_dict())


def _glossy_without_hints(capture) -> bool:
    """``[spheres] kind = "glossy"`` and no circle hints: `ffls.lights.glossy_detect` finds
    them (a mixed set, ``kinds``, needs hints)."""
    return (getattr(capture.spheres, "kind", "matte") == "glossy"
            and not capture.spheres.circles)


def detect_glossy_spheres(
    stack: NDArray, radius: float, K: ArrayLike, distortion: ArrayLike | None = None,
    stage_origin: ArrayLike | None = None, stage_up: ArrayLike | None = None,
    coplanar: bool = True,
):
    """Find glossy spheres without hints and fit their centres (`ffls.lights.glossy_detect`).

    Candidates by their highlights and outline (`glossy_candidates`); each fitted by eq. (1)
    on `log_max_image` (`ffls.lights.spheres.fit_sphere`); with `coplanar`, a candidate whose
    centre is off the plane of the others' is not a sphere
    (`ffls.lights.detect.coplanar_evidence`, as for matte spheres).  The silhouette's residual
    is no evidence here (a glossy outline is ragged where it reflects what is behind it).  The
    kept centres are then refined from the highlights and the shadows
    (`refine_glossy_centres`).

    Parameters
    ----------
    stack : (N, H, W) float — the photos' linear luminance (all of them, or an even spread).
    radius : capture units; K, distortion : the camera; stage_origin, stage_up, coplanar : as
        `ffls.lights.detect.detect_spheres`.

    Returns
    -------
    SpheresResult — ``percentile`` is the log-maximum image; each kept sphere's candidate
    record carries ``"glossy_refinement"`` (the fit's figures, `refine_glossy_centres`).

    Raises
    ------
    CaptureError
        No glossy sphere found or none could be fitted.
    """
    from ffls.lights.glossy_detect import (
        glossy_candidates,
        glossy_silhouette,
        jsonable,
        refine_glossy_centres,
    )
    from ffls.lights.spheres import Sphere, outline_circle

    K = np.asarray(K, dtype=np.float64)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
    found, logmax, peaks = glossy_candidates(stack)
    if not any(r is None for _, _, r in found):
        raise CaptureError("no glossy spheres found in the photos (no disc holds one highlight "
                           "per photo; give [spheres] circles hints in ffls.toml)")
    cands = []
    for c, score, reason in found:
        rec = candidate_record(c, score, reason)
        cands.append(rec)
        if reason is not None:
            continue
        sph = glossy_silhouette(logmax, c, radius, K, dist, peaks)
        if not np.all(np.isfinite(sph.center)):
            rec["reason"] = "the silhouette fit diverged (non-finite centre)"
            continue
        rec["sphere_fit"] = sph
        rec["center_camera"] = [float(x) for x in sph.center]
    fitted = [r for r in cands if "sphere_fit" in r]

    def plane_test(fitted: list[dict], edge_error_px: float, what: str) -> list[dict]:
        return plane_screen(fitted, radius, stage_up, edge_error_px, what)

    if coplanar and fitted:
        # Eq. (1)'s glossy depths are centimetres off: a loose test first (a shiny part of the
        # object is metres off), the strict one on the refined centres below.
        fitted = plane_test(fitted, GLOSSY_EDGE_ERROR_PX, f"eq. 1 with radius {radius:g}")
    if not fitted:
        raise CaptureError("no glossy sphere's silhouette could be fitted")
    _depth_from_plane(fitted)
    silhouettes = {id(r): r["sphere_fit"] for r in fitted}
    for attempt in range(2):
        start = np.array([silhouettes[id(r)].center for r in fitted])
        refined, info = refine_glossy_centres(stack, start, radius, K, dist)
        for r, c in zip(fitted, refined, strict=True):
            old = silhouettes[id(r)]
            r["sphere_fit"] = Sphere(np.asarray(c, dtype=np.float64), float(radius),
                                     outline_circle(c, radius, K, dist), old.edge_residual_px,
                                     old.edge_points)
            r["center_camera"] = [float(v) for v in c]
            r["glossy_refinement"] = jsonable(info)
        if attempt or not coplanar or "refused" in info or len(fitted) < 4:
            break
        # The refined centres are millimetres right: the matte spheres' strict plane test, and
        # the size a sphere of radius R has there against the disc the candidate was found
        # at.  A shiny part of the object pulled into the floor's plane by the fit is the
        # wrong size there.  A candidate either drops had pulled the floor; the rest are
        # fitted again without it.
        for r in fitted:
            seen = float(r["circle_px"][2])
            there = float(r["sphere_fit"].circle_px[2])
            if abs(there - seen) > GLOSSY_SIZE_SHARE * there:
                r["reason"] = (f"its disc ({seen:.1f} px) is not the size of a sphere of radius "
                               f"{radius:g} where the highlights and shadows put it "
                               f"({there:.1f} px): a shiny part of another size")
        kept = [r for r in fitted if r["reason"] is None]
        if len(kept) >= 4:
            kept = plane_test(kept, EDGE_ERROR_PX, "fitted to the highlights and shadows")
        if len(kept) == len(fitted) or len(kept) < 3:
            break
        fitted = kept
    return assemble_spheres(cands, logmax.shape, K, dist, False, stage_origin, stage_up,
                            np.asarray(logmax, dtype=np.float32))


def _depth_from_plane(fitted: list[dict]) -> None:
    """A glossy sphere whose outline gave no fit (``edge_residual_px`` NaN: its centre is the
    candidate circle's, whose radius is a pixel or two off — 15 cm of depth) is started on the
    plane of the fitted ones' centres instead, along its line of sight: they stand on one
    table.  Needs three fitted centres not in a line."""
    good = [r["sphere_fit"].center for r in fitted if np.isfinite(r["sphere_fit"].edge_residual_px)]
    if len(good) < 3 or not plane_defined(good):
        return
    P = np.array(good)
    m = P.mean(axis=0)
    n = np.linalg.svd(P - m)[2][2]
    for r in fitted:
        s = r["sphere_fit"]
        if np.isfinite(s.edge_residual_px):
            continue
        sight = normalize(np.asarray(s.center, dtype=np.float64))
        if abs(float(sight @ n)) < 0.05:
            continue  # the plane seen edge-on fixes no depth
        s.center = sight * float(n @ m) / float(sight @ n)


def _detect_glossy(capture, paths: Sequence[Path], reference, max_photos: int,
                   progress: ProgressCallback | None) -> SpheresResult:
    """Glossy spheres without hints (`detect_glossy_spheres`) on a
    stack of the photos' luminance (reduced when large: its K is scaled to match, and the
    centres are camera-frame, so they hold at full size)."""
    from ffls.imaging.linear import load_radiance
    from ffls.lights.glossy_detect import stack_photos

    done = [0]

    def load(p: Path) -> NDArray:
        lum = luminance(load_radiance(p, capture.camera.response, reference).radiance)
        done[0] += 1
        if progress:
            progress(done[0], min(len(paths), max_photos))
        return lum

    stack, factor = stack_photos(paths, load, max_photos)
    K = np.asarray(capture.camera.K, dtype=np.float64)
    dist = np.asarray(capture.camera.distortion, dtype=np.float64)
    full_shape = (int(round(stack.shape[1] * factor)), int(round(stack.shape[2] * factor)))
    if factor > 1:
        # Pixel centres at integers: u' = (u + 0.5) / f − 0.5.
        S = np.array([[1 / factor, 0, 0.5 / factor - 0.5], [0, 1 / factor, 0.5 / factor - 0.5],
                      [0, 0, 1]])
        K_small = S @ K
    else:
        K_small = K
    try:
        result = detect_glossy_spheres(stack, capture.spheres.radius, K_small, dist,
                                       stage_origin=capture.stage.origin,
                                       stage_up=capture.stage.up,
                                       coplanar=getattr(capture.spheres, "coplanar", True))
    except CaptureError as exc:
        raise CaptureError(exc.problem, capture.root) from None
    if factor > 1:
        import cv2

        from ffls.lights.spheres import outline_circle

        result.K, result.shape = K, full_shape
        for s in result.spheres:
            s.circle_px = outline_circle(s.center, s.radius, K, dist)
        for rec in result.candidates:
            u, v, r = rec["circle_px"]
            rec["circle_px"] = [factor * (u + 0.5) - 0.5, factor * (v + 0.5) - 0.5, factor * r]
        result.percentile = cv2.resize(np.asarray(result.percentile, np.float32),
                                       (full_shape[1], full_shape[0]))
    return result


def _photo_shape(paths: Sequence[Path]) -> tuple[int, int] | None:
    """(H, W) of the first photo whose header gives its size (no decoding); None if none."""
    import warnings

    from PIL import Image

    for p in list(paths)[:3]:
        if Path(p).suffix.lower() not in {".jpg", ".jpeg", ".png", ".tif", ".tiff"}:
            continue  # RAW (PIL would give the thumbnail's size), EXR, PFM, HDR
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                with Image.open(p) as im:
                    w, h = im.size
            return int(h), int(w)
        except Exception:  # RAW, EXR, PFM or unreadable: the full-resolution path decides
            continue
    return None


def _detection_key(capture, paths: Iterable[Path], max_photos: int, count: int | None) -> str:
    h = hashlib.sha256()
    cam = capture.camera
    h.update(json.dumps([SPHERES_VERSION, cam.fx, cam.fy, cam.cx, cam.cy, list(cam.distortion),
                         cam.response, capture.spheres.radius,
                         None if capture.spheres.circles is None else list(capture.spheres.circles),
                         capture.stage.origin, capture.stage.up, max_photos,
                         getattr(capture.spheres, "coplanar", True),
                         # Glossy spheres without hints are found another way.
                         *(["glossy"] if _glossy_without_hints(capture) else [])]).encode())
    for p in paths:
        h.update(f"{stamp_line(capture.relative_name(p), p)}\n".encode())
    return h.hexdigest()
