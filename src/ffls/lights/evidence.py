"""The evidence that a candidate is a sphere: the plane of the centres, its shading, its colour.

Masselus et al. 2002, section 5 singles the spheres out with a matte; the candidates ffls finds
without one include round things of the object, so every candidate needs evidence beyond its disc
(`ffls.lights.candidates`): its centre by equation (1) on the plane the others' share
(`coplanar_evidence`, `plane_screen`), and in a spread of photos a shading that follows the light
the other spheres see and a neutral colour (`screen_spheres`, through the light fits of
`ffls.lights.model`).  A candidate that fails keeps the reason in its ``lights.json`` record
(`candidate_record`, `evidence_of`); the others make the `SpheresResult` (`assemble_spheres`,
`drop_spheres`, `limit_spheres`).

Centres in the camera frame, capture units; distances from the plane in sphere radii; colours as
rg-chromaticity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize
from ffls.lights.spheres import SpheresResult, plane_defined, stage_frame_of

FloatArray = NDArray[np.float64]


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
            r["reason"] = off_plane_reason(what, dd)
    return [r for r in fitted if r["reason"] is None]


def worst_off_plane(fitted: list[dict], radius: float, stage_up, edge_error_px: float,
                    what: str) -> dict | None:
    """`plane_screen` that rejects only the candidate farthest off the plane (None when all
    are on it): when the centres were fitted together, one far off pulls the others' (a
    shiny part of the object 2.9 R above the table took a sphere 2.0 R off with it); fitted
    again without it, they come back."""
    on, dplane = coplanar_evidence(
        [r["sphere_fit"].center for r in fitted], radius,
        [r["circle_px"][2] for r in fitted], [r["score"] for r in fitted], stage_up,
        edge_error_px)
    for r, dd in zip(fitted, dplane, strict=True):
        if np.isfinite(dd):
            r["plane_distance_radii"] = float(dd)
    if on.all():
        return None
    worst = int(np.argmax(np.where(on, -np.inf, np.nan_to_num(dplane, nan=0.0))))
    fitted[worst]["reason"] = off_plane_reason(what, float(dplane[worst]))
    return fitted[worst]


def off_plane_reason(what: str, distance_radii: float) -> str:
    """A candidate's reason when its centre (found as `what` says) is off the spheres' plane."""
    return (f"its centre ({what}) is {distance_radii:.1f} radii off the plane of the other "
            "spheres' centres (a round part of another size or height; [spheres] coplanar = "
            "false if the spheres stand at different heights)")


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
            ("glossy sphere's highlights", "highlights"), ("cut by the frame", "frame"),
            ("silhouette", "silhouette"),
            ("off the plane", "plane"), ("shading does not follow", "shading"),
            ("colour", "colour"), ("best-scored", "count"), ("calibration", "calibration"))


def evidence_of(reason: str | None) -> str | None:
    """``"disc"``, ``"size"``, ``"highlights"`` and ``"frame"`` (glossy), ``"silhouette"``,
    ``"plane"``, ``"shading"``, ``"colour"``, ``"count"`` or ``"calibration"``: what a
    candidate rejected for `reason` lacks."""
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
    stage = stage_frame_of(spheres, centers.mean(axis=0) if stage_origin is None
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
