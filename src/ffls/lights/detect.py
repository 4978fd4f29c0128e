"""Finding the spheres of a capture: the candidates fitted by equation (1), judged, cached.

Masselus et al. 2002, section 5 singles each sphere out with a matte; ffls finds them itself:
a per-pixel high percentile over the photos (`ffls.lights.percentile`: every visible side of a
sphere is lit in some photo), OpenCV Hough circles and blobs for candidates, scored by how
sphere-like their disc is and kept when their sizes agree (`ffls.lights.candidates`), fitted by
eq. (1) and kept on the evidence of their centres' plane, shading and colour
(`ffls.lights.evidence`); `[spheres] circles` hints override.  Here the steps are put together:
in a percentile image (`detect_spheres`), glossy spheres by their highlights
(`detect_glossy_spheres`), and for a capture, cached in ``.ffls-cache/lights``
(`detect_spheres_for_capture`).  The geometry of each kept sphere (silhouette edges, the centre
by equation (1), pixel normals) is `ffls.lights.spheres`.

Circles in pixels of the photos; centres in the camera frame, capture units.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.cache import read_cached, stamp_line
from ffls.conventions import normalize
from ffls.display import luminance
from ffls.errors import CaptureError
from ffls.imaging.windows import reduced_factor

# The percentile image, the candidates and their evidence have rooms of their own; their public
# names stay importable from here (`ffls.lights.detect.screen_spheres` …) for callers of the
# old home.
from ffls.lights.candidates import (  # noqa: F401
    HOUGH_PER_ATTEMPT,
    SIZE_RANGE,
    circle_score,
    find_candidates,
    find_circles,
)
from ffls.lights.evidence import (  # noqa: F401
    EDGE_ERROR_PX,
    EVIDENCE,
    GLOSSY_EDGE_ERROR_PX,
    GLOSSY_SIZE_SHARE,
    MAX_CHROMA_DIFFERENCE,
    PLANE_SLACK,
    SCREEN_PHOTOS,
    SHADING_FAIL_SHARE,
    SHADING_MIN_PHOTOS,
    assemble_spheres,
    candidate_record,
    coplanar_evidence,
    drop_spheres,
    evidence_of,
    light_reaches,
    limit_spheres,
    plane_screen,
    screen_spheres,
    sphere_chroma,
    worst_off_plane,
)
from ffls.lights.percentile import (  # noqa: F401
    TopK,
    coarse_percentile,
    percentile_image,
)
from ffls.lights.spheres import (
    SPHERES_VERSION,
    Sphere,
    SpheresResult,
    fit_sphere,
    plane_defined,
)
from ffls.progress import ProgressCallback

FloatArray = NDArray[np.float64]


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
    from ffls.lights.glossy_detect import (
        glossy_candidates,
        glossy_silhouette,
        jsonable,
        refine_glossy_centres,
    )
    from ffls.lights.silhouette import outline_circle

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
    while True:
        start = np.array([silhouettes[id(r)].center for r in fitted])
        refined, info = refine_glossy_centres(stack, start, radius, K, dist)
        for r, c in zip(fitted, refined, strict=True):
            old = silhouettes[id(r)]
            r["sphere_fit"] = Sphere(np.asarray(c, dtype=np.float64), float(radius),
                                     outline_circle(c, radius, K, dist), old.edge_residual_px,
                                     old.edge_points)
            r["center_camera"] = [float(v) for v in c]
            r["glossy_refinement"] = jsonable(info)
        if not coplanar or "refused" in info or len(fitted) < 4:
            break
        # The refined centres are millimetres right: the size a sphere of radius R has there
        # against the disc the candidate was found at (a shiny part of the object pulled into
        # the floor's plane by the fit is the wrong size there), then the matte spheres'
        # strict plane test.  A candidate either drops had pulled the others: they are fitted
        # again without it, and tested again.
        for r in fitted:
            seen = float(r["circle_px"][2])
            there = float(r["sphere_fit"].circle_px[2])
            if abs(there - seen) > GLOSSY_SIZE_SHARE * there:
                r["reason"] = (f"its disc ({seen:.1f} px) is not the size of a sphere of radius "
                               f"{radius:g} where the highlights and shadows put it "
                               f"({there:.1f} px): a shiny part of another size")
        kept = [r for r in fitted if r["reason"] is None]
        if len(kept) == len(fitted):
            judged = True
            if worst_off_plane(kept, radius, stage_up, EDGE_ERROR_PX,
                               "fitted to the highlights and shadows") is None:
                break
            kept = [r for r in kept if r["reason"] is None]
        if len(kept) < 3:
            break
        fitted = kept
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

        from ffls.lights.silhouette import outline_circle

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
