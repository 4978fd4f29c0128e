"""Glossy spheres of a capture: found without hints, or fitted at ``[spheres] circles`` hints.

A glossy sphere's outline is a weak, ragged measure of its centre (`ffls.lights.glossy_detect`:
a chrome rim mirrors what lies behind it, a black one's Fresnel rim blends into the floor), so
both ways start from eq. (1) on the log-maximum image (`glossy_silhouette`) and end with the
centres fitted to the photos' highlights and the spheres' shadows
(`ffls.lights.glossy_fit.refine_glossy_centres`):

- **without hints** (`detect_glossy_spheres`): candidates by their highlights, judged by their
  size, by their own highlights' residual and by the plane of their centres as matte ones are
  (`ffls.lights.evidence`), with near lights too (`_found_about_its_outline`, `_stray_highlights`,
  `_odd_one_out`);
- **at hinted circles** (`fit_hinted_spheres`): hints win over every piece of evidence; a
  matte sphere of a mixed set (``[spheres] kinds``) is fitted as a matte one.

`glossy_spheres_for_capture` reads the photos for either (`ffls.lights.detect` calls it).
Circles in pixels of the photos; centres in the camera frame, capture units.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize
from ffls.display import luminance
from ffls.errors import CaptureError
from ffls.lights.evidence import (
    EDGE_ERROR_PX,
    GLOSSY_EDGE_ERROR_PX,
    GLOSSY_SIZE_SHARE,
    assemble_spheres,
    candidate_record,
    coplanar_evidence,
    off_plane_reason,
    plane_screen,
    worst_off_plane,
)
from ffls.lights.spheres import (
    Sphere,
    SpheresResult,
    fit_hinted_sphere,
    plane_defined,
)
from ffls.progress import ProgressCallback


def detect_glossy_spheres(
    stack: NDArray, radius: float, K: ArrayLike, distortion: ArrayLike | None = None,
    stage_origin: ArrayLike | None = None, stage_up: ArrayLike | None = None,
    coplanar: bool = True,
):
    """Find glossy spheres without hints and fit their centres (`ffls.lights.glossy_detect`).

    Candidates by their highlights and outline, one circle a sphere chosen by the agreement
    of their reflections (`glossy_candidates`, `choose_by_reflection`); each fitted by eq. (1)
    on `log_max_image` (`ffls.lights.spheres.fit_sphere`).  With `coplanar`, a candidate whose
    centre is far off the plane of the others' is not a sphere
    (`ffls.lights.evidence.coplanar_evidence`, as for matte spheres), but eq. (1)'s glossy
    depths are a loose measure: one it puts off the plane is started on it instead and judged
    with the rest on the refined centres (`_start_on_plane`).  The silhouette's residual is no
    evidence here (a glossy outline is ragged where it reflects what is behind it).  The kept
    centres are then refined from the highlights and the shadows (`refine_glossy_centres`);
    on them a candidate whose disc is not the size of a sphere of radius R there, then the one
    farthest off the plane (`worst_off_plane`), is dropped and the rest refined again, until
    none is.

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
    from ffls.lights.glossy_detect import glossy_candidates, glossy_silhouette
    from ffls.lights.glossy_fit import refine_glossy_centres

    K = np.asarray(K, dtype=np.float64)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
    found, logmax, peaks = glossy_candidates(stack, radius=radius, K=K, distortion=dist)
    if not any(r is None for _, _, r in found):
        raise CaptureError("no glossy spheres found in the photos (no disc holds one highlight "
                           "per photo; give [spheres] circles hints in ffls.toml)")
    cands = []
    for c, score, reason in found:
        rec = candidate_record(c, score, reason)
        cands.append(rec)
        if reason is not None:
            continue
        if _cut_by_frame(c, logmax.shape):
            # Its outline and its shadow are partly out of view: eq. (1) and the fit of the
            # centres judge it blind (a shiny ball of the object so cut, 2 R above the table,
            # was 12 cm off by eq. (1), made the joint fit refuse, and stayed a fifth sphere).
            rec["reason"] = ("its disc is cut by the frame's edge, so its outline and shadow "
                             "cannot be measured (frame the spheres whole, or give "
                             "[spheres] circles hints)")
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

    every = fitted
    if coplanar and fitted:
        # Eq. (1)'s glossy depths are centimetres off: a loose test first (a shiny part of the
        # object is metres off), the strict one on the refined centres below.
        fitted = plane_test(fitted, GLOSSY_EDGE_ERROR_PX, f"eq. 1 with radius {radius:g}")
    if not fitted:
        raise CaptureError("no glossy sphere's silhouette could be fitted")
    _depth_from_plane(fitted)
    # Off the plane by eq. (1) alone: judged after the fit (started on the plane of the others,
    # which it does not move).
    on_trial = _start_on_plane([r for r in every if r["reason"] is not None], fitted) \
        if coplanar else []
    fitted = [r for r in every if r["reason"] is None]
    silhouettes = {id(r): r["sphere_fit"] for r in fitted}
    judged = False  # whether the refined centres' size and plane tests ran
    unconverged: list[dict] = []  # dropped off the plane of a fit that left every sphere off
    found_highlights: dict = {}  # about each starting centre, for every fit below
    joint_fits: dict = {}  # the joint fit of each set of candidates, by their ids

    def joint_fit(records: list[dict]) -> tuple[NDArray, dict]:
        key = tuple(id(r) for r in records)
        if key not in joint_fits:
            start = np.array([silhouettes[id(r)].center for r in records])
            joint_fits[key] = refine_glossy_centres(stack, start, radius, K, dist,
                                                    seen=found_highlights)
        return joint_fits[key]

    while True:
        refined, info = joint_fit(fitted)
        for r, c in zip(fitted, refined, strict=True):
            _take_refined(r, c, silhouettes[id(r)], info, radius, K, dist)
        if not coplanar or "refused" in info or len(fitted) < 4:
            break
        # The refined centres are millimetres right: the size a sphere of radius R has there
        # against the disc the candidate was found at (a shiny part of the object pulled into
        # the floor's plane by the fit is the wrong size there), then the matte spheres'
        # strict plane test.  A candidate either drops had pulled the others: they are fitted
        # again without it, and tested again.
        on_plane, _ = coplanar_evidence(
            [r["sphere_fit"].center for r in fitted], radius,
            [r["sphere_fit"].circle_px[2] for r in fitted], [r["score"] for r in fitted],
            stage_up, EDGE_ERROR_PX)
        for r, flat in zip(fitted, on_plane, strict=True):
            r["reason"] = _size_verdict(r, logmax, radius, bool(flat))
        kept = [r for r in fitted if r["reason"] is None]
        if len(kept) == len(fitted):
            judged = True
            # A candidate whose own highlights the fit leaves far off the others' lights is
            # not a sphere; the rest are fitted again without it.
            stray = _stray_highlights(info)
            if stray is not None:
                k, own, others = stray
                fitted[k]["reason"] = (
                    f"its highlights are not a glossy sphere's highlights under the light the "
                    f"others reflect (median residual {own:.1f} standard errors, the others' "
                    f"{others:.2f}): a shiny part of the object")
                rest = [r for r in fitted if r["reason"] is None]
                if not _agree_without_stray(*joint_fit(rest), rest, radius, K, dist, stage_up):
                    # Dropping it leaves the rest at odds: another candidate may have pulled
                    # it off the lights.
                    _rather_the_odd_one(stack, fitted, fitted[k], silhouettes, radius, K, dist,
                                        stage_up, found_highlights)
                fitted = [r for r in fitted if r["reason"] is None]
                continue
            worst = worst_off_plane(kept, radius, stage_up, EDGE_ERROR_PX,
                                    "fitted to the highlights and shadows")
            if worst is None:
                break
            _rather_the_odd_one(stack, kept, worst, silhouettes, radius, K, dist, stage_up,
                                found_highlights)
            if info["highlight_rms"] > STRAY_RMS:
                # The fit left every sphere's highlights off: its plane is no evidence.
                unconverged += [r for r in kept if r["reason"] is not None]
            kept = [r for r in kept if r["reason"] is None]
        if len(kept) < 3:
            break
        fitted = kept
    kept = [r for r in fitted if r["reason"] is None]
    for r in unconverged:
        if coplanar and len(kept) >= 3 and _second_start(
                stack, r, kept, silhouettes[id(r)], logmax, radius, K, dist, stage_up,
                found_highlights):
            kept.append(r)
    for r in on_trial:
        if not judged and r["reason"] is None:
            # No refined evidence cleared it: eq. (1)'s verdict stands, and its centre.
            r["reason"] = r.pop("plane_reason")
            r["sphere_fit"] = r.pop("eq1_fit")
            r["center_camera"] = [float(v) for v in r["sphere_fit"].center]
            r.pop("glossy_refinement", None)
        r.pop("plane_reason", None)
        r.pop("eq1_fit", None)
    return assemble_spheres(cands, logmax.shape, K, dist, False, stage_origin, stage_up,
                            np.asarray(logmax, dtype=np.float32))


def _size_verdict(record: dict, logmax: NDArray, radius: float, on_plane: bool) -> str | None:
    """Why a candidate refined by the highlights and shadows is not a sphere of `radius` by its
    size (its disc against the outline a sphere has at the fitted centre), or None.  A chrome
    sphere found at the ring where it mirrors the dark room, or about its outline and its
    reflection of the floor (under near lights no one direction tells them from the outline,
    `choose_by_reflection`), on the plane, is where the fit puts it when its outline is seen
    there (`_found_about_its_outline`): its ``"circle_px"`` becomes that outline, the circle
    found is kept in ``"found_at_px"``."""
    seen = float(record["circle_px"][2])
    outline = record["sphere_fit"].circle_px
    there = float(outline[2])
    if abs(there - seen) <= GLOSSY_SIZE_SHARE * there:
        return None
    if on_plane and _found_about_its_outline(logmax, record["circle_px"], outline):
        record["found_at_px"], record["circle_px"] = record["circle_px"], [
            float(x) for x in outline]
        return None
    return (f"its disc ({seen:.1f} px) is not the size of a sphere of radius {radius:g} where "
            f"the highlights and shadows put it ({there:.1f} px): a shiny part of another size")


def _second_start(stack: NDArray, dropped: dict, kept: list[dict], silhouette: Sphere,
                  logmax: NDArray, radius: float, K: NDArray, dist: NDArray, stage_up,
                  seen: dict | None = None) -> bool:
    """Fit `dropped` again with the `kept` spheres (three or more, refined), started on their
    plane along its line of sight and they at their refined centres; when that fit agrees
    (`_agree_without_stray`) and its size is a sphere's (`_size_verdict`), every record takes
    its centre and `dropped` is a sphere again (True).

    Why: a candidate started from a circle 6.7 px off (a back chrome sphere found with its
    reflection of the floor: the grid's distant glossy stage, 24 photos, seed 3, rendered on
    this machine) took the joint fit of four to a wrong minimum — every outline 2–5 px too
    large, the highlights 1.8–3.2 standard errors off, where a fit that converged leaves
    them 0.1 — and was dropped for the plane that fit gave it (1.3 radii off); the other
    three, fitted alone, met at 0.12."""
    from ffls.lights.glossy_fit import refine_glossy_centres

    plane = _plane_of([r["sphere_fit"].center for r in kept])
    there = None if plane is None else _onto_plane(silhouette.center, *plane)
    if there is None:
        return False
    records = [*kept, dropped]
    start = np.array([*[r["sphere_fit"].center for r in kept], there])
    refined, info = refine_glossy_centres(stack, start, radius, K, dist, seen=seen)
    if not _agree_without_stray(refined, info, records, radius, K, dist, stage_up):
        return False
    trial = dict(dropped)
    _take_refined(trial, refined[-1], silhouette, info, radius, K, dist)
    if _size_verdict(trial, logmax, radius, True) is not None:
        return False
    for r, c in zip(kept, refined[:-1], strict=True):
        _take_refined(r, c, r["sphere_fit"], info, radius, K, dist)
    dropped.update(trial, reason=None)
    dropped.pop("plane_distance_radii", None)
    return True


def _take_refined(record: dict, center: ArrayLike, silhouette: Sphere, info: dict,
                  radius: float, K: NDArray, dist: NDArray) -> None:
    """A candidate's record at the centre the highlights and shadows put it (camera frame),
    its outline there, its silhouette's edge figures kept, and the fit's figures."""
    from ffls.lights.glossy_fit import jsonable
    from ffls.lights.silhouette import outline_circle

    c = np.asarray(center, dtype=np.float64)
    record["sphere_fit"] = Sphere(c, float(radius), outline_circle(c, radius, K, dist),
                                  silhouette.edge_residual_px, silhouette.edge_points)
    record["center_camera"] = [float(v) for v in c]
    record["glossy_refinement"] = jsonable(info)


def _stray_highlights(info: dict) -> tuple[int, float, float] | None:
    """The candidate whose own highlights the joint fit of the centres leaves farthest off,
    when that is over `STRAY_RMS` standard errors and `STRAY_RATIO` times the others' median:
    (its index in the fit, its median residual, the others'); else None.

    Why: under a hand-held lamp (24 photos of the grid's glossy stage) a small shiny part of
    the object, fitted with the four spheres and the lights' distances, was placed on the
    floor's plane with an outline the object's edge seemed to show; its highlights stayed
    12.8 standard errors off the lights the spheres agree on (theirs 0.11–0.18)."""
    per = info.get("highlight_rms_per_sphere") or []
    vals = np.array([np.nan if v is None else float(v) for v in per])
    if len(vals) < 4 or not np.isfinite(vals).any():
        return None
    k = int(np.nanargmax(vals))
    others = float(np.nanmedian(np.delete(vals, k)))
    if vals[k] > STRAY_RMS and vals[k] > STRAY_RATIO * others:
        return k, float(vals[k]), others
    return None


# A glossy candidate whose highlights the joint fit leaves more than this many standard errors
# off, and this many times the others' median, is not a sphere (`_stray_highlights`).
STRAY_RMS = 1.0
STRAY_RATIO = 4.0


def _agree(refined: NDArray, info: dict, records: list[dict], radius: float, K: NDArray,
           dist: NDArray, stage_up) -> bool:
    """Whether a joint fit of the centres of `records` (`refine_glossy_centres`: `refined`,
    `info`) was accepted and puts every centre on one plane."""
    if "refused" in info:
        return False
    radii = [_image_radius(c, radius, K, dist) for c in refined]
    on, _ = coplanar_evidence(refined, radius, radii, [q["score"] for q in records], stage_up,
                              EDGE_ERROR_PX)
    return bool(on.all())


def _agree_without_stray(refined: NDArray, info: dict, records: list[dict], radius: float,
                         K: NDArray, dist: NDArray, stage_up) -> bool:
    """`_agree`, and no candidate's highlights left astray (`_stray_highlights`).

    Why: the odd-one-out check (`_rather_the_odd_one`) after a candidate's stray highlights
    costs a full refit without each candidate (2.4 times the detection on the grid's 12
    hand-held photos, seed 3, where a 13.8 px shiny part of the object was the fifth); when
    the rest, fitted without the stray one, agree, no other candidate pulled it."""
    return (_agree(refined, info, records, radius, K, dist, stage_up)
            and _stray_highlights(info) is None)


def _found_about_its_outline(logmax: NDArray, found: Sequence[float], outline: Sequence[float]
                             ) -> bool:
    """Whether a candidate's circle `found` (u, v, r pixels) is a misfit of the `outline` a
    sphere of radius R has at its fitted centre, and that outline is seen in the log-maximum
    image (`ffls.lights.glossy_detect.edge_support`): either `found` lies inside the outline
    and the outline's support is at least `EDGE_SHARE` of the found circle's (an inner ring),
    or either circle holds the other's centre and the outline is seen at least as well as the
    found circle (a circle around the outline, or one astride its rim).

    Why: under a hand-held lamp or an area light at 2 m, chrome spheres of the grid's glossy
    stage (24 photos) were found at their inner ring (19.7 px on a 24.9 px sphere) or at a
    circle about them, taking in their reflection of the floor below (29.6 px, 6.5 px
    towards the floor, on a 25.4 px sphere); the highlights and shadows put them right
    (outlines seen in 76–99 % of the directions, the found circles in 54–64 %), and the size
    test dropped them.  Rendered again on another machine (other noise), a front chrome
    sphere of the hand-held stage (24 photos, seed 3; 34.2 px) was found at a circle astride
    its upper rim (28.0 px, 12.7 px above), its outline seen in 83 % of the directions
    against 72 %, and the capture lost it (4.9°).  A shiny part smaller than a sphere,
    fitted onto the floor's plane, lies inside the outline too, but no outline is seen about
    it there (the floor); one larger than a sphere so fitted has its outline seen, its inside
    rather not; one of the object, where the object's outline may be seen, is fitted off the
    spheres' plane (27 radii; the caller asks for the plane first), or leaves its highlights
    off the others' lights (`_stray_highlights`, which the caller asks next)."""
    from ffls.lights.glossy_detect import EDGE_SHARE, edge_support

    fu, fv, fr = (float(x) for x in found)
    ou, ov, orr = (float(x) for x in outline)
    offset = float(np.hypot(fu - ou, fv - ov))
    if fr < orr and offset + fr <= orr + 1.5:
        return edge_support(logmax, outline) >= EDGE_SHARE * edge_support(logmax, found)
    if offset < max(fr, orr):
        # One holds the other's centre: most of their discs are shared.
        return edge_support(logmax, outline) >= edge_support(logmax, found)
    return False


def _rather_the_odd_one(stack: NDArray, fitted: list[dict], worst: dict, silhouettes: dict,
                        radius: float, K: NDArray, dist: NDArray, stage_up,
                        seen: dict | None = None) -> None:
    """With five candidates or more, the one a test dropped (`worst`, its reason set) may be a
    real sphere another candidate pulled: the candidate without which the rest agree
    (`_odd_one_out`) is dropped instead, off their plane, and `worst` kept."""
    if len(fitted) < 5:
        return
    odd = _odd_one_out(stack, fitted, silhouettes, radius, K, dist, stage_up, seen)
    if odd is None or odd[0] is worst or odd[2]:
        # An odd one on the others' plane has no evidence against it: `worst` stays dropped.
        return
    worst["reason"] = None
    odd[0]["reason"] = off_plane_reason(
        "fitted to the highlights and shadows with the others, which agree without it", odd[1])
    odd[0]["plane_distance_radii"] = odd[1]


def _odd_one_out(stack: NDArray, fitted: list[dict], silhouettes: dict, radius: float,
                 K: NDArray, dist: NDArray, stage_up, seen: dict | None = None
                 ) -> tuple[dict, float, bool] | None:
    """The candidate without which the others' centres fit the highlights and shadows and lie
    on one plane, with the least residual: (its record, its distance off their plane in radii,
    from the joint fit's centre, and whether that is within the plane test's tolerance); None
    when no such set is found.

    Why: a shiny ball of the object on a post 2 R high, fitted with four real spheres, left a
    real sphere 4.3 R off the plane and itself nearer; dropped as the farthest, the real
    sphere took the capture with it (the rest's fit refused, 6.4 standard errors).  Without
    the ball, the four fit at 0.09 standard errors.  One fit a candidate, so only when one is
    off the plane after a joint fit of five or more.  `seen`: the highlights already found
    (`refine_glossy_centres`)."""
    from ffls.lights.glossy_fit import refine_glossy_centres

    best = None
    for i, r in enumerate(fitted):
        rest = [q for j, q in enumerate(fitted) if j != i]
        start = np.array([silhouettes[id(q)].center for q in rest])
        # The full refit (distant, then near lights, each fitted twice): one fit each with the
        # joint fit's model, cheaper, let the fit without a real sphere win on 24 hand-held
        # photos (seed 0), and that sphere was dropped.
        refined, info = refine_glossy_centres(stack, start, radius, K, dist,
                                              measure_light=False, seen=seen)
        if not _agree(refined, info, rest, radius, K, dist, stage_up):
            continue
        if best is None or info["highlight_rms"] < best[0]:
            best = (info["highlight_rms"], r, refined)
    if best is None:
        return None
    _, r, refined = best
    plane = _plane_of(list(refined))
    if plane is None:
        return None
    m, n = plane
    centre = np.asarray(r["sphere_fit"].center, dtype=np.float64)
    # Why the tolerance: with a lighter refit (one fit each), the set without a real sphere
    # won on 24 hand-held photos (seed 0), and that sphere, "0.0 radii off", was dropped.
    every = [*refined, centre]
    on, _ = coplanar_evidence(every, radius, [_image_radius(c, radius, K, dist) for c in every],
                              None, stage_up, EDGE_ERROR_PX)
    return r, float(abs(n @ (centre - m)) / radius), bool(on.all())


def _image_radius(center: ArrayLike, radius: float, K: NDArray, dist: NDArray) -> float:
    """The image radius (pixels) of a sphere of `radius` at `center` (camera frame)."""
    from ffls.lights.silhouette import outline_circle

    return float(outline_circle(center, radius, K, dist)[2])


def fit_hinted_spheres(
    stack: NDArray, hints: Sequence[Sequence[float]], kinds: Sequence[str], radius: float,
    K: ArrayLike, distortion: ArrayLike | None = None,
    stage_origin: ArrayLike | None = None, stage_up: ArrayLike | None = None,
) -> SpheresResult:
    """Spheres at hinted circles of which some are glossy: each glossy one started by eq. (1)
    on the log-maximum image (`glossy_silhouette`), each matte one fitted by eq. (1) on the
    maximum image (`ffls.lights.spheres.fit_sphere`, as `ffls.lights.detect.detect_spheres`
    fits hinted spheres); with three or more glossy ones, their centres are then fitted to the
    highlights and shadows (`refine_glossy_centres`; fewer fix no floor plane, and their
    centres stay eq. (1)'s).

    Why not the matte fit for all: a chrome sphere seen from above mirrors the lit floor in its
    upper half, so its outline has no clean edge in the maximum image there (the glossy
    grid's capture, hinted with its true circles: "no clean silhouette"), and eq. (1) on a
    glossy outline is centimetres off in depth where the highlights put it within a
    millimetre.  Hints win over evidence: no size, plane, shading or colour test drops one.

    Parameters
    ----------
    stack : (N, H, W) float — the photos' linear luminance (all, or an even spread).
    hints : (u, v, r_px) per hinted sphere; kinds : ``"matte"`` or ``"glossy"`` per hint.
    radius : capture units; K (3, 3), distortion : the camera; stage_origin, stage_up : as
        `ffls.lights.detect.detect_spheres`.

    Returns
    -------
    SpheresResult — ``hinted``; each refined sphere's candidate record carries
    ``"glossy_refinement"``.  ``percentile`` is the log-maximum image when all are glossy, the
    maximum image otherwise.

    Raises
    ------
    CaptureError
        A hinted circle gives no fit.
    """
    from ffls.lights.glossy_detect import glossy_silhouette, highlight_peaks, log_max_image
    from ffls.lights.glossy_fit import refine_glossy_centres

    stack = np.asarray(stack)
    K = np.asarray(K, dtype=np.float64)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=np.float64)
    logmax = log_max_image(stack)
    peaks = np.concatenate([highlight_peaks(stack[j])[0] for j in range(len(stack))]
                           + [np.zeros((0, 2))])
    # The per-pixel maximum is `ffls.lights.percentile.percentile_image` with k = 1.
    maximum = stack.max(axis=0).astype(np.float64)
    cands: list[dict] = []
    for c, kind in zip(hints, kinds, strict=True):
        circle = tuple(float(x) for x in c)
        rec = candidate_record(circle, float("nan"), None)
        cands.append(rec)
        try:
            sph = (glossy_silhouette(logmax, circle, radius, K, dist, peaks, maximum=maximum)
                   if kind == "glossy" else fit_hinted_sphere(maximum, circle, radius, K, dist))
        except ValueError:
            raise CaptureError(f"no clean silhouette at the hinted circle {list(c)}") from None
        if not np.all(np.isfinite(sph.center)):
            raise CaptureError(f"the silhouette fit diverged at the hinted circle {list(c)}")
        rec["sphere_fit"] = sph
        rec["center_camera"] = [float(x) for x in sph.center]
    glossy = [r for r, kind in zip(cands, kinds, strict=True) if kind == "glossy"]
    if len(glossy) >= 3:
        start = np.array([r["sphere_fit"].center for r in glossy])
        refined, info = refine_glossy_centres(stack, start, radius, K, dist)
        for r, c in zip(glossy, refined, strict=True):
            _take_refined(r, c, r["sphere_fit"], info, radius, K, dist)
    image = logmax if "matte" not in kinds else maximum
    return assemble_spheres(cands, logmax.shape, K, dist, True, stage_origin, stage_up,
                            np.asarray(image, dtype=np.float32))


def hint_kinds(spheres_params) -> list[str]:
    """``"matte"`` or ``"glossy"`` per ``[spheres] circles`` hint: ``kinds``, else ``kind``
    for every one."""
    circles = spheres_params.circles or []
    kinds = getattr(spheres_params, "kinds", None)
    if kinds:
        return [str(k) for k in kinds]
    return [str(getattr(spheres_params, "kind", "matte"))] * len(circles)


def glossy_spheres_for_capture(capture, paths: Sequence[Path], reference, max_photos: int,
                               progress: ProgressCallback | None) -> SpheresResult:
    """The spheres of a capture with glossy ones: `fit_hinted_spheres` at its
    ``[spheres] circles`` hints, `detect_glossy_spheres` without.  On a stack of the photos'
    luminance, reduced when large (`ffls.lights.glossy_detect.stack_photos`: its K is scaled to
    match, and the centres are camera-frame, so they hold at full size; a matte sphere of a
    mixed set is then fitted at the reduced size too)."""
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
    K_small = _reduced_camera(K, factor)
    hints = capture.spheres.circles
    try:
        if hints:
            small = [((float(u) + 0.5) / factor - 0.5, (float(v) + 0.5) / factor - 0.5,
                      float(r) / factor) for u, v, r in hints]
            result = fit_hinted_spheres(stack, small, hint_kinds(capture.spheres),
                                        capture.spheres.radius, K_small, dist,
                                        stage_origin=capture.stage.origin,
                                        stage_up=capture.stage.up)
        else:
            result = detect_glossy_spheres(stack, capture.spheres.radius, K_small, dist,
                                           stage_origin=capture.stage.origin,
                                           stage_up=capture.stage.up,
                                           coplanar=getattr(capture.spheres, "coplanar", True))
    except CaptureError as exc:
        raise CaptureError(exc.problem, capture.root) from None
    if factor > 1:
        _to_full_size(result, factor, K, dist, full_shape)
    return result


def _reduced_camera(K: NDArray, factor: int) -> NDArray:
    """K for photos reduced by blocks of `factor` (pixel centres at integers:
    u' = (u + 0.5) / f − 0.5)."""
    if factor <= 1:
        return K
    S = np.array([[1 / factor, 0, 0.5 / factor - 0.5], [0, 1 / factor, 0.5 / factor - 0.5],
                  [0, 0, 1]])
    return S @ K


def _to_full_size(result: SpheresResult, factor: int, K: NDArray, dist: NDArray,
                  full_shape: tuple[int, int]) -> None:
    """A result found on photos reduced by `factor`, in place at their full size (camera K)."""
    import cv2

    from ffls.lights.silhouette import outline_circle

    result.K, result.shape = K, full_shape
    for s in result.spheres:
        s.circle_px = outline_circle(s.center, s.radius, K, dist)
    for rec in result.candidates:
        u, v, r = rec["circle_px"]
        rec["circle_px"] = [factor * (u + 0.5) - 0.5, factor * (v + 0.5) - 0.5, factor * r]
        info = rec.get("glossy_refinement")
        if info:
            # Its figures in pixels of the full-size photos (the highlights' residual is in
            # units of their stated error, which was in reduced pixels: `reduced_by`).
            for key in ("shadow_rms_px", "edge_blur_px", "long_shadow_penumbra_px"):
                if info.get(key) is not None:
                    info[key] = factor * float(info[key])
            info["reduced_by"] = factor
    result.percentile = cv2.resize(np.asarray(result.percentile, np.float32),
                                   (full_shape[1], full_shape[0]))


def _cut_by_frame(circle: Sequence[float], shape: tuple[int, int]) -> bool:
    """Whether the circle (u, v, r) pixels reaches past the image's edge (half a pixel
    allowed: the outermost pixels' centres are the image's bounds)."""
    u, v, r = (float(x) for x in circle)
    h, w = shape
    return u - r < -0.5 or v - r < -0.5 or u + r > w - 0.5 or v + r > h - 0.5


def _start_on_plane(off: list[dict], on: list[dict]) -> list[dict]:
    """Glossy candidates the loose plane test put off the plane of `on`, started on it instead
    (along their line of sight, `_depth_from_plane`) to be judged on the refined centres.

    Why: a glossy outline's eq. (1) radius can be 3 px off (a chrome sphere's lower rim
    against its own contact shadow: 27.7 px for 24.9), 16 cm of depth, 2.1 R off the plane;
    the refined centres' size test (`GLOSSY_SIZE_SHARE`: its disc against the size a sphere of
    radius R has where the highlights and shadows put it) and strict plane test tell a sphere
    from a shiny part of another size or height, which eq. (1)'s depth does not.  Needs three
    centres on the plane; each started one keeps its verdict in ``"plane_reason"`` and its
    eq. (1) fit in ``"eq1_fit"`` (both restored when no refined test runs), and its record's
    ``"reason"`` is cleared.  Returns the started ones."""
    plane = _plane_of([r["sphere_fit"].center for r in on])
    if plane is None or not off:
        return []
    started = []
    for r in off:
        if "sphere_fit" not in r or not r["reason"] or "off the plane" not in r["reason"]:
            continue
        old = r["sphere_fit"]
        there = _onto_plane(old.center, *plane)
        if there is None:
            continue
        r["sphere_fit"] = Sphere(there, old.radius, old.circle_px, old.edge_residual_px,
                                 old.edge_points)
        r["plane_reason"], r["reason"], r["eq1_fit"] = r["reason"], None, old
        started.append(r)
    return started


def _depth_from_plane(fitted: list[dict]) -> None:
    """A glossy sphere whose outline gave no fit (``edge_residual_px`` NaN: its centre is the
    candidate circle's, whose radius is a pixel or two off — 15 cm of depth) is started on the
    plane of the fitted ones' centres instead, along its line of sight: they stand on one
    table.  Needs three fitted centres not in a line."""
    plane = _plane_of([r["sphere_fit"].center for r in fitted
                       if np.isfinite(r["sphere_fit"].edge_residual_px)])
    if plane is None:
        return
    for r in fitted:
        s = r["sphere_fit"]
        if np.isfinite(s.edge_residual_px):
            continue
        there = _onto_plane(s.center, *plane)
        if there is not None:
            s.center = there


def _plane_of(centers: list) -> tuple[NDArray, NDArray] | None:
    """The least-squares plane of three or more centres not in a line: (a point on it, its
    unit normal), camera frame; None otherwise."""
    if len(centers) < 3 or not plane_defined(centers):
        return None
    P = np.array(centers, dtype=np.float64)
    m = P.mean(axis=0)
    return m, np.linalg.svd(P - m)[2][2]


def _onto_plane(center: ArrayLike, m: NDArray, n: NDArray) -> NDArray | None:
    """The point of the plane (m, n) on the line of sight through `center`; None when the
    plane is seen edge-on there (it fixes no depth)."""
    sight = normalize(np.asarray(center, dtype=np.float64))
    if abs(float(sight @ n)) < 0.05:
        return None
    return sight * float(n @ m) / float(sight @ n)
