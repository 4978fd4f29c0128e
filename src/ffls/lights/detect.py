"""Finding the spheres of a capture: the candidates fitted by equation (1), judged, cached.

Masselus et al. 2002, section 5 singles each sphere out with a matte; ffls finds them itself:
a per-pixel high percentile over the photos (`ffls.lights.percentile`: every visible side of a
sphere is lit in some photo), OpenCV Hough circles and blobs for candidates, scored by how
sphere-like their disc is and kept when their sizes agree (`ffls.lights.candidates`), fitted by
eq. (1) and kept on the evidence of their centres' plane, shading and colour
(`ffls.lights.evidence`); `[spheres] circles` hints override.  Here the steps are put together:
in a percentile image (`detect_spheres`), and for a capture, cached in ``.ffls-cache/lights``
(`detect_spheres_for_capture`); glossy spheres, found by their highlights or fitted at their
hints, are `ffls.lights.glossy_spheres`.  The geometry of each kept sphere (silhouette edges,
the centre by equation (1), pixel normals) is `ffls.lights.spheres`.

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
from ffls.lights.glossy_spheres import (  # noqa: F401
    detect_glossy_spheres,
    glossy_spheres_for_capture,
    hint_kinds,
)
from ffls.lights.percentile import (  # noqa: F401
    TopK,
    coarse_percentile,
    percentile_image,
)
from ffls.lights.spheres import (
    SPHERES_VERSION,
    SpheresResult,
    fit_hinted_sphere,
    fit_sphere,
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
            sph = (fit_hinted_sphere if hints else fit_sphere)(img, c, radius, K, dist)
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
    if _has_glossy(capture):
        result = glossy_spheres_for_capture(capture, paths, reference, max_photos, progress)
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
    from ffls.files import atomic_path, finite_or_none, write_json_atomic

    with atomic_path(cache_file.with_suffix(".npy")) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(image, dtype=np.float32))
    write_json_atomic(cache_file, finite_or_none(result.to_dict()))


def _has_glossy(capture) -> bool:
    """Some of the spheres are glossy (``[spheres] kind = "glossy"``, or ``kinds`` naming one):
    `ffls.lights.glossy_spheres` finds or fits them (a mixed set, ``kinds``, has hints)."""
    if not capture.spheres.circles:
        return getattr(capture.spheres, "kind", "matte") == "glossy"
    return "glossy" in hint_kinds(capture.spheres)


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
                         # Glossy spheres are found or fitted another way.
                         *([["glossy", *hint_kinds(capture.spheres)]]
                           if _has_glossy(capture) else [])]).encode())
    for p in paths:
        h.update(f"{stamp_line(capture.relative_name(p), p)}\n".encode())
    return h.hexdigest()
