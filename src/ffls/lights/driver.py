"""The light stage of a whole capture: spheres once, then every photo, cached and resumable.

`prepare_spheres` detects and calibrates the spheres (cached per capture); `estimate_photo_light`
reads one photo through `ffls.imaging.linear.load_radiance` and fits its light
(`ffls.lights.model.estimate_light`); `estimate_capture_lights` runs them all in a process pool,
each photo's result cached atomically under the capture's cache folder so a killed run resumes.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ffls.cache import read_cached, stamp_line
from ffls.display import luminance
from ffls.errors import CaptureError, FflsError
from ffls.files import finite_or_none
from ffls.lights.calibration import calibrate_spheres
from ffls.lights.detect import detect_spheres_for_capture
from ffls.lights.evidence import drop_spheres, limit_spheres, screen_spheres
from ffls.lights.floor import AGREE_DEG, RING, ring_pixels
from ffls.lights.lightsfile import (
    STATUS_OK,
    STATUS_REJECTED,
    LightEntry,
    LightsData,
    SphereRecord,
    entry_from_dict,
)
from ffls.lights.limb import outline_ring_pixels
from ffls.lights.model import (
    _rejected,
    estimate_light,
    fit_pixels,
    size_mismatch,
)
from ffls.lights.params import LIGHTS_VERSION, LightsParams
from ffls.lights.sphere_pixels import ONE_RAY_FROM_PX, SpherePixels
from ffls.lights.spheres import SpheresResult
from ffls.progress import ProgressCallback


def estimate_photo_light(
    image_path: str | os.PathLike[str],
    capture,
    spheres: SpheresResult,
    params: LightsParams | None = None,
    pixels: Sequence[SpherePixels] | None = None,
    name: str | None = None,
    reference_exposure=None,
    re_read: bool = True,
) -> LightEntry:
    """Read one photo (through `ffls.imaging.linear.load_radiance`) and estimate its light.

    Usable live, photo by photo (the tethered capture).  A photo that cannot be read is
    returned as a rejected entry with the reason — never an exception.

    Parameters
    ----------
    image_path : the photo in which the spheres are seen.
    capture : ffls.capture.manifest.Capture — for the response curve and names.
    spheres : SpheresResult — from `detect_spheres_for_capture`.
    pixels : the spheres' pixels (computed when omitted).
    name : the entry's image name (default: `image_path` relative to the capture root).
    reference_exposure : ffls.imaging.linear.Exposure, optional — the capture's reference
        exposure (`ffls.imaging.linear.reference_exposure` of its sphere photos), so that photos
        shot at other settings give irradiance in the same units.
    re_read : bool — a photo rejected because a large sphere's crescent of light was too
        thinly sampled is read once more on a denser lattice (``extra["re_read_pixels"]``).
    """
    from ffls.imaging.luma import gather_luminance
    from ffls.imaging.windows import RadianceWindows, gather_radiance
    from ffls.lights.glossy import sphere_kinds

    params = params or params_for_capture(capture)
    path = Path(image_path)
    name = name if name is not None else capture.relative_name(path)
    if pixels is None:
        pixels = fit_pixels(spheres, params)
    try:
        # Only the spheres' pixels are linearised (issue 10: a 12-MP photo's float conversion
        # costs several times its decoding, and the fit reads a few thousand pixels of it).
        at_pixels = read_luminance = None
        if "glossy" in sphere_kinds(spheres, params):
            # A highlight may sit anywhere on a glossy sphere, grazing rim included: read the
            # whole discs, not only the pixels the shading fit uses; the spheres' shadows on
            # the floor are read once the highlights have placed them.
            photo = RadianceWindows(path, capture.camera.response, reference_exposure)
            linear = photo.read(sphere_windows(spheres))
            read_luminance = luminance_reader(photo)
            metadata = linear.metadata
        else:
            rows, cols = pixel_union(pixels)
            got = None
            if params.luma_clip_code is not None:
                # The JPEG's luma alone (`ffls.imaging.luma`; the capture was checked for it).
                got = gather_luminance(path, rows, cols, capture.camera.response,
                                       reference_exposure, params.luma_clip_code)
            if got is None:
                shape, r, _, rgb, clipped, _, metadata = gather_radiance(
                    path, rows, cols, capture.camera.response, reference_exposure)
                lum = luminance(rgb)
            else:
                shape, r, _, lum, clipped, _, metadata = got
            if tuple(shape) != tuple(spheres.shape) or len(r) != len(rows):
                return size_mismatch(name, shape, spheres)
            # The samples come back in `pixel_union`'s order: each sphere's in turn (no
            # full-size image is made: that costs a fifth of a 12-MP photo's decoding), and
            # each pixel's cell of samples together (`SpherePixels.reduce`).
            cuts = np.cumsum([len(sp) * sp.samples_per_pixel for sp in pixels])[:-1]
            at_pixels = ([sp.reduce(v).astype(np.float64)
                          for sp, v in zip(pixels, np.split(lum, cuts), strict=True)],
                         [sp.reduce(m, any_of=True) for sp, m in
                          zip(pixels, np.split(np.asarray(clipped, dtype=bool), cuts),
                              strict=True)])
    except FflsError as exc:
        return _rejected(name, f"cannot read the photo ({getattr(exc, 'problem', exc)})")
    except (OSError, ValueError) as exc:
        return _rejected(name, f"cannot read the photo ({exc})")
    try:
        if at_pixels is not None:
            entry = estimate_light(None, None, spheres, pixels, params, image=name,
                                   at_pixels=at_pixels)
        else:
            # Non-finite values are NaN already (load_radiance_windows).
            entry = estimate_light(linear.radiance, linear.saturated, spheres, pixels, params,
                                   image=name, read_luminance=read_luminance)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        entry = _rejected(name, f"light estimation failed ({exc})")
    entry = guard_entry(entry)
    lost = _crescent_lost(entry, spheres, pixels) if re_read else []
    if lost:
        # A light nearly behind the spheres lights a crescent at their rims that a large
        # sphere's pixel lattice (`LightsParams.one_ray_pixels`) samples too thinly to count:
        # read those spheres again on a lattice `RE_READ_FACTOR` times as dense, and keep that
        # reading if it is accepted.  In an accepted photo they are read with cells as before
        # (on issue 10's 12-MP capture its worst photo, two spheres lost, 1.09° → 0.70°; read
        # a sample a pixel, 1.95°: the rim's blurred pixels); in a rejected one a sample a
        # pixel, for a dense lattice's cells still miss the crescent (photo 0423 stays
        # rejected read so, and is found 0.43° off read a sample a pixel).
        dense = replace(params, one_ray_pixels=RE_READ_FACTOR * params.one_ray_pixels,
                        cell_samples=params.cell_samples if entry.ok else 1)
        # Only the lost spheres' lattices are made again (a large disc's costs 20 ms).
        denser = {k: fit_pixels(replace(spheres, spheres=[spheres.spheres[k]]), dense)[0]
                  for k in lost}
        again = estimate_photo_light(
            path, capture, spheres, params,
            [denser.get(k, sp) for k, sp in enumerate(pixels)],
            name, reference_exposure, re_read=False)
        if again.ok:
            again.extra["re_read_pixels"] = int(dense.one_ray_pixels)
            return again
    fmt = photo_format(metadata)
    if fmt is not None:
        entry.extra["photo_format"] = fmt
    return entry


# How much denser a rejected photo's crescent-lit large spheres are read again.
RE_READ_FACTOR = 6


def _crescent_lost(entry: LightEntry, spheres: SpheresResult,
                   pixels: Sequence[SpherePixels]) -> list[int]:
    """The spheres a photo lost for their lit-pixel count on a thinned lattice (the cap of a
    sphere fitted one ray a pixel) — the case a denser read can mend."""
    # Fitted one ray a pixel, and capped (`ffls.lights.sphere_pixels.sphere_pixels`).
    thinned = [s.circle_px[2] >= ONE_RAY_FROM_PX and len(sp) < 0.5 * np.pi * s.circle_px[2] ** 2
               for sp, s in zip(pixels, spheres.spheres, strict=True)]
    return sorted(int(row["sphere"]) for row in entry.per_sphere or []
                  if thinned[int(row["sphere"])] and "lit pixels" in (row.get("reason") or ""))


def _gather_one(task) -> tuple | None:
    path, rows, cols, response, reference = task
    from ffls.imaging.windows import gather_radiance

    try:
        return gather_radiance(path, rows, cols, response, reference)
    except FflsError:
        return None


def _gather_photos(paths: Sequence[Path], rows, cols, response, reference, jobs: int = 1
                   ) -> list[tuple | None]:
    """`ffls.imaging.windows.gather_radiance` of each photo (None: unreadable), in `jobs`
    processes when more than one."""
    tasks = [(p, rows, cols, response, reference) for p in paths]
    if jobs <= 1 or len(tasks) <= 1:
        return [_gather_one(t) for t in tasks]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_gather_one, tasks))


def pixel_union(pixels: Sequence[SpherePixels]) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of every sphere's pixel samples (`SpherePixels.samples`), concatenated:
    what a photo's light fit reads."""
    if not pixels:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    return (np.concatenate([sp.samples[0] for sp in pixels]),
            np.concatenate([sp.samples[1] for sp in pixels]))


def sphere_windows(spheres: SpheresResult, reach: float = 1.15, pad: float = 4.0
                   ) -> list[tuple[float, float, float, float]]:
    """The windows (r0, r1, c0, c1) of a photo the light fits read: each sphere's outline
    circle, `reach` radii and `pad` pixels each side (`sphere_pixels` reads within 1.05 radii
    and 2 pixels; the footprint's sub-rays half a pixel more)."""
    from ffls.imaging.windows import circle_window
    from ffls.lights.silhouette import outline_circle

    return [circle_window(*outline_circle(s.center, s.radius, spheres.K, spheres.distortion),
                          reach=reach, pad=pad) for s in spheres.spheres]


def luminance_reader(photo) -> Callable[[Sequence[Sequence[float]]], NDArray]:
    """A photo's linear luminance (H, W) read window by window: given windows (r0, r1, c0, c1),
    the luminance with them and every window read before (zero elsewhere, no NaN), from
    `photo` (`ffls.imaging.windows.RadianceWindows`; only the new windows are converted)."""
    from ffls.imaging.windows import clip_window

    lum = np.zeros(photo.shape, dtype=np.float32)
    done: set = set()

    def read(windows: Sequence[Sequence[float]]) -> NDArray:
        image = photo.read(windows)
        for win in windows:
            box = clip_window(win, photo.shape)
            if box is None or box in done:
                continue
            done.add(box)
            r0, r1, c0, c1 = box
            lum[r0:r1, c0:c1] = np.nan_to_num(luminance(image.radiance[r0:r1, c0:c1]))
        return lum

    return read


def guard_entry(entry: LightEntry) -> LightEntry:
    """A photo whose fit diverged (a non-finite direction, position or irradiance) becomes a
    rejected entry with the reason; other non-finite numbers (per-sphere diagnostics) become
    None.  Nothing non-finite reaches a cache or ``lights.json``."""
    values = [entry.direction, entry.direction_camera, entry.position_camera, entry.irradiance]
    diverged = any(v is not None and not np.all(np.isfinite(np.asarray(v, dtype=float)))
                   for v in values)
    if diverged:
        reason = "the light fit diverged (non-finite direction, position or irradiance)"
        if not entry.ok and entry.reason:
            reason = f"{entry.reason}; {reason}"
        out = _rejected(entry.image, reason, per_sphere=finite_or_none(entry.per_sphere))
        out.extra = finite_or_none(entry.extra)
        return out
    entry.per_sphere = finite_or_none(entry.per_sphere)
    entry.extra = finite_or_none(entry.extra)
    return entry


def photo_format(metadata: dict) -> str | None:
    """The stored sample format of a photo, e.g. ``"8-bit colour"``; None when not known."""
    bits = metadata.get("bit_depth")
    if bits is None:
        return None
    return f"{bits}-bit {'greyscale' if metadata.get('channels') == 1 else 'colour'}"


def reject_odd_formats(results: list[dict]) -> None:
    """Reject, in place, accepted photos whose sample format differs from most of the capture's.

    A greyscale or 16-bit photo among 8-bit colour ones went through another camera setting or
    another conversion, so its values are not on the same radiometric scale as the others and
    cannot enter the same linear combination (issue 5: named, not silently used).
    """
    from collections import Counter

    formats = [r.get("photo_format") for r in results if r.get("photo_format")]
    if not formats:
        return
    common = Counter(formats).most_common(1)[0][0]
    for r in results:
        fmt = r.get("photo_format")
        if fmt and fmt != common and r.get("status") == STATUS_OK:
            r.update(status=STATUS_REJECTED, direction=None, direction_camera=None,
                     position_camera=None, irradiance=None,
                     reason=f"photo is {fmt} but the capture's other photos are {common}; "
                            "mixed formats cannot be combined")


def prepare_spheres(
    capture,
    params: LightsParams | None = None,
    progress: ProgressCallback | None = None,
    use_cache: bool = True,
    count: int | None = None,
    jobs: int = 1,
) -> SpheresResult:
    """The capture's spheres, detected (eq. (1)), screened and calibrated from the shading, cached.

    Reads up to ``params.calibration_photos`` photos (evenly spread); a photo that cannot be
    read is skipped.  Detected candidates must show a sphere's shading and colour in them
    (`ffls.lights.evidence.screen_spheres`; ``[spheres] neutral``), then at most `count` are kept
    (`ffls.lights.evidence.limit_spheres`), then the centres are calibrated from the shading
    (`ffls.lights.calibration.calibrate_spheres`); a sphere whose calibration diverges is
    dropped with the reason (`reject_diverged`).  The result is cached in ``.ffls-cache/lights``,
    keyed by the detection and the parameters.

    Parameters
    ----------
    capture : ffls.capture.manifest.Capture
    progress : callable(done, total), optional — over detection and calibration.
    count : int, optional — keep at most this many detected spheres (``--spheres``, else
        ``[spheres] count``).
    jobs : int — processes decoding the photos (detection and calibration read them).
    """
    from ffls.files import remove_stale_temporaries, write_json_atomic
    from ffls.imaging.linear import reference_exposure
    from ffls.imaging.windows import ScatteredPhotos, load_radiance_windows

    params = params or params_for_capture(capture)
    remove_stale_temporaries(capture.cache_dir / "lights")  # left by a killed run

    def detect_progress(done: int, total: int) -> None:
        if progress:
            progress(done, 2 * total)

    spheres = detect_spheres_for_capture(capture, detect_progress, use_cache=use_cache,
                                         jobs=jobs)
    origin, up = capture.stage.origin, capture.stage.up
    screen = not spheres.hinted and len(spheres.spheres) > 1
    if params.paper:
        return limit_spheres(spheres, count, origin, up)
    cache_file = None
    neutral = bool(getattr(capture.spheres, "neutral", True))
    if use_cache:
        key = hashlib.sha256(f"{spheres.key()}|{params.key()}|{_photos_digest(capture)}|"
                             f"{neutral}|{count}".encode()).hexdigest()[:24]
        cache_file = capture.cache_dir / "lights" / f"calibrated-{key}.json"
        cached = read_cached(cache_file, SpheresResult.from_dict, "sphere calibration")
        if cached is not None:
            cached.percentile = spheres.percentile
            return cached
    paths = list(capture.photos_for_spheres)
    reference = reference_exposure(paths)
    n = len(paths)
    pick = sorted(set(np.linspace(0, n - 1, min(n, params.calibration_photos))
                      .round().astype(int).tolist()))
    photos = []
    # Fewer than three spheres leave the floor's normal to the floor's own shading
    # (`ffls.lights.floor`): its ring around each sphere is read too.
    want_floor = up is None and not spheres.up_known and params.bounce and bool(spheres.spheres)
    # The screening and each calibration round read the spheres' pixels at the geometry they
    # start from; a second round starts from moved centres and may read others.
    if params.calibration_rounds <= 1:
        # With a margin: the calibration moves centres, and a pixel it then needs but that
        # was not read would be taken for a black one.
        rows, cols = spheres.read_pixels(grow_px=2.0,
                                         max_pixels_one_ray=params.one_ray_pixels,
                                         cell_samples=params.cell_samples)
        if want_floor or (params.floor_kappa and params.bounce):
            # The floor's ring: its normal (`with_floor_normal`) or its albedo (`floor_kappa`).
            f_rows, f_cols = ring_pixels([s.circle_px for s in spheres.spheres], spheres.shape)
            rows, cols = np.concatenate([rows, f_rows]), np.concatenate([cols, f_cols])
        # The band across each outline: the silhouettes' depths photo by photo
        # (`ffls.lights.limb`), which set the stage's plane.
        b_rows, b_cols = outline_ring_pixels([s.circle_px for s in spheres.spheres],
                                             spheres.shape)
        width = int(spheres.shape[1])
        flat = np.unique(np.concatenate([rows * width + cols, b_rows * width + b_cols]))
        rows, cols = flat // width, flat % width
        # Decoding is the cost: `jobs` processes, each sending back only these pixels, kept
        # as such and put in full-size images one at a time (`ScatteredPhotos`).
        photos = ScatteredPhotos([
            got for got in _gather_photos([paths[p] for p in pick], rows, cols,
                                          capture.camera.response, reference, jobs)
            if got is not None and tuple(got[0]) == tuple(spheres.shape)])
    else:
        # (1.6 radii and 6 px hold the outline's band of `ffls.lights.limb` too.)
        windows = sphere_windows(spheres, reach=RING[1] + 0.2 if want_floor else 1.6, pad=6.0)
        for p in pick:
            try:
                lin = load_radiance_windows(paths[p], windows, capture.camera.response,
                                            reference)
            except FflsError:
                continue
            if lin.radiance.shape[:2] == tuple(spheres.shape):
                photos.append((lin.radiance, lin.saturated))
    if screen:
        # The photos' evidence (issue 10): shading that follows one light, a neutral colour.
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            spheres = screen_spheres(spheres, photos, params, neutral, origin, up)
    spheres = limit_spheres(spheres, count, origin, up)
    if want_floor and not spheres.up_known and len(photos) >= 4:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            spheres = with_floor_normal(spheres, photos, params, origin)
        if spheres.up_known:
            up = spheres.stage.axes_camera[2]  # kept by the calibration's frame
    if len(photos) >= 3 and not params.calibrate:
        from ffls.lights.calibration import sphere_thresholds

        # No centre refinement, but the poor-fit thresholds still come from the capture.
        spheres.calibration = {**(spheres.calibration or {}),
                               "rms_threshold": sphere_thresholds(spheres, photos, params)}
    elif len(photos) >= 3:
        def cal_progress(done: int, total: int) -> None:
            if progress:
                progress(total + done, 2 * total)

        from threadpoolctl import threadpool_limits

        candidates = spheres.candidates
        before = spheres
        floor = (spheres.calibration or {}).get("floor")
        with threadpool_limits(1):
            spheres = calibrate_spheres(spheres, photos, params, cal_progress, origin, up)
        spheres.candidates = candidates
        if floor is not None:
            # Once more with the calibrated bounce: the first lights, fitted without it,
            # tilt the floor's normal by up to a degree on a bright floor.
            with threadpool_limits(1):
                again = with_floor_normal(spheres, photos, params, origin)
            if "floor" in again.calibration:
                spheres = again
            else:
                spheres.calibration["floor"] = floor
        spheres = reject_diverged(spheres, before, origin, up)
    if cache_file is not None:
        write_json_atomic(cache_file, spheres.to_dict())
    return spheres


def with_floor_normal(spheres: SpheresResult, photos, params: LightsParams,
                      origin=None) -> SpheresResult:
    """`spheres` with the stage's up taken from the floor's shading (`ffls.lights.floor`),
    when the spheres cannot give it and the floor's pixels agree; else `spheres` unchanged.

    The lights come from the spheres (no floor bounce yet: its normal is what is sought); the
    floor's pixels are the ring around each sphere.  Recorded in ``calibration["floor"]``.
    """
    from ffls.conventions import pixels_to_rays
    from ffls.lights.floor import consensus_normal, floor_lights, floor_points, pixel_normals
    from ffls.lights.spheres import stage_frame_of

    pixels = fit_pixels(spheres, params)
    rows, cols = ring_pixels([s.circle_px for s in spheres.spheres], spheres.shape)
    if not len(rows):
        return spheres
    centre = np.mean([s.center for s in spheres.spheres], axis=0)
    values, usable, directions, positions, levels = [], [], [], [], []
    for rad, sat in photos:
        try:
            e = estimate_light(rad, sat, spheres, pixels, params)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            continue
        # Photometric stereo wants the light's intensity on the floor: read from the spheres
        # (a hand-held lamp varies from photo to photo).
        level = e.irradiance
        if not e.ok or not (level is not None and np.isfinite(level) and level > 0):
            continue
        lum = luminance(rad[rows, cols]).astype(np.float64)
        values.append(lum)
        usable.append(np.isfinite(lum) & ~np.asarray(sat[rows, cols], dtype=bool))
        directions.append(np.asarray(e.direction_camera, dtype=np.float64))
        positions.append(None if e.position_camera is None
                         else np.asarray(e.position_camera, dtype=np.float64))
        levels.append(float(level))
    if len(directions) < 4:
        return spheres
    # Each floor pixel in the ring of its sphere, on the plane through that sphere's foot: a
    # near light's direction and intensity there come from where the floor is, so the plane
    # is found three times — first with every pixel taken at its sphere's centre (a near
    # light's direction is then off by the ring's width, a few degrees), then on the plane
    # found.
    rays = pixels_to_rays(np.stack([cols, rows], axis=1).astype(np.float64), spheres.K,
                          spheres.distortion)
    circles = np.array([s.circle_px for s in spheres.spheres])
    owner = np.argmin((cols[:, None] - circles[None, :, 0]) ** 2
                      + (rows[:, None] - circles[None, :, 1]) ** 2, axis=1)
    C = np.array([s.center for s in spheres.spheres])[owner]
    R = np.array([s.radius for s in spheres.spheres])[owner]
    O = spheres.stage.origin_camera
    normal = None
    rounds = 3 if any(p is not None for p in positions) else 1
    for k in range(rounds):
        x = C if normal is None else floor_points(rays, C - R[:, None] * normal[None], normal)
        L, E = floor_lights(x, directions, positions, np.array(levels), O,
                            params.emitter == "lambertian")
        normals, albedo = pixel_normals(np.array(values) / E, np.array(usable), L)
        # The guesses may scatter (pixels taken at their sphere's centre); the last must agree.
        floor = consensus_normal(normals, albedo, -centre,
                                 agree_deg=AGREE_DEG if k == rounds - 1 else 15.0)
        if floor is None:
            return spheres
        normal = floor.normal
    stage = stage_frame_of(spheres.spheres, centre if origin is None else origin,
                           floor.normal)
    out = replace(spheres, stage=stage, up_known=True)
    out.calibration = {**(spheres.calibration or {}), "floor": {
        "normal_camera": [float(v) for v in floor.normal], "support": floor.support,
        "pixels": floor.pixels, "spread_deg": floor.spread_deg, "photos": len(levels)}}
    return out


def reject_diverged(spheres: SpheresResult, before: SpheresResult | None = None,
                    stage_origin=None, stage_up=None) -> SpheresResult:
    """Drop the spheres whose calibration diverged (non-finite centre, κ or residual), with the
    reason in their candidate record; nothing non-finite reaches a cache or ``lights.json``.

    With every sphere diverged, `before` (the uncalibrated spheres) is returned instead, with
    the calibration recorded as failed; without it a `CaptureError` is raised.
    """
    bad = {i: "the shading calibration of its centre diverged (non-finite result)"
           for i, s in enumerate(spheres.spheres)
           if not (np.all(np.isfinite(s.center)) and np.isfinite(s.bounce))}
    if not bad:
        spheres.calibration = finite_or_none(spheres.calibration)
        return spheres
    if len(bad) == len(spheres.spheres):
        if before is None:
            raise CaptureError("the shading calibration of every sphere diverged")
        before.calibration = {"failed": "the shading calibration diverged for every sphere"}
        return before
    out = drop_spheres(spheres, bad, stage_origin, stage_up)
    out.calibration = finite_or_none({
        key: ([v for i, v in enumerate(val) if i not in bad] if isinstance(val, list) else val)
        for key, val in spheres.calibration.items()})
    return out


def _photos_digest(capture) -> str:
    h = hashlib.sha256()
    for p in capture.photos_for_spheres:
        h.update(f"{stamp_line(capture.relative_name(p), p)}\n".encode())
    return h.hexdigest()


def params_for_capture(capture, **overrides: Any) -> LightsParams:
    """Default `LightsParams` for a capture (its sphere albedo when the manifest gives one)."""
    albedo = getattr(capture.spheres, "albedo", None)
    # With the spheres' albedo the irradiance is absolute, and the floor's pixels give κ.
    base: dict[str, Any] = {} if albedo is None else {"sphere_albedo": float(albedo),
                                                       "floor_kappa": True}
    kind = getattr(capture.spheres, "kind", "matte")
    kinds = getattr(capture.spheres, "kinds", None)
    if kind != "matte":
        base["kind"] = kind
    if kinds is not None and capture.spheres.circles is not None:
        base["kinds"] = tuple((float(c[0]), float(c[1]), str(k))
                              for c, k in zip(capture.spheres.circles, kinds, strict=True))
    base.update(overrides)
    return LightsParams(**base)


_WORKER: dict[str, Any] = {}


def _worker_init(capture, spheres_dict: dict, params: LightsParams, reference) -> None:
    from threadpoolctl import threadpool_limits

    _WORKER["limits"] = threadpool_limits(1)
    spheres = SpheresResult.from_dict(spheres_dict)
    _WORKER.update(capture=capture, spheres=spheres, params=params, reference=reference,
                   pixels=fit_pixels(spheres, params))


def _worker_run(task: tuple[int, str, str]) -> tuple[int, dict]:
    i, sphere_photo, name = task
    entry = estimate_photo_light(sphere_photo, _WORKER["capture"], _WORKER["spheres"],
                                 _WORKER["params"], _WORKER["pixels"], name=name,
                                 reference_exposure=_WORKER["reference"])
    return i, entry.to_dict()


def photo_cache_key(capture, object_photo: Path, sphere_photo: Path, spheres: SpheresResult,
                    params: LightsParams, reference=None, spheres_key: str | None = None) -> str:
    """Cache key of one photo's result: its name, size and mtime, the spheres, the parameters
    and the capture's reference exposure.  `spheres_key` is ``spheres.key()`` computed once
    (it serialises every sphere's excluded pixels: 0.1 s a call at 12 MP)."""
    h = hashlib.sha256()
    h.update(f"{LIGHTS_VERSION}|{params.key()}|{spheres_key or spheres.key()}|"
             f"{capture.camera.response}|{reference!r}|".encode())
    for p in (object_photo, sphere_photo):
        h.update(f"{stamp_line(capture.relative_name(Path(p)), p)}|".encode())
    return h.hexdigest()[:32]


# Below this share of near lights among the calibration photos a capture's lights are distant
# (a light stage, the sun, a lamp far away): a stray "near" photo is then a sphere's error
# turned into a position (`capture_light_model`).
NEAR_SHARE = 0.2


def capture_light_model(params: LightsParams, spheres: SpheresResult) -> LightsParams:
    """`params` with ``near`` off when the capture's lights are distant.

    Figure 5 triangulates the spheres' rays to a near light; with three rays and one of them
    off (a sphere partly shadowed by the object, its residual no worse than usual), the bad
    ray and one good one meet at a point and the third, good one, is dropped: a directional
    capture of the generalisation grid had one photo 6.4° off so.  The calibration photos
    tell which kind of capture this is (``calibration["near_lights"]`` [near, fitted]): when
    fewer than `NEAR_SHARE` of at least six fitted ones are near, every photo is fitted as
    lit from a distant light.  Otherwise the lights' distance there (median and spread of
    the photos fitted with three spheres or more, ``calibration["inverse_distance"]``) becomes
    ``capture_inverse_distance``, against which a photo whose light rests on two spheres alone
    is checked (`ffls.lights.model.estimate_light`).  The calibration's ``neighbour_gain``
    (the light between neighbouring spheres its shading showed) becomes
    ``params.neighbour_gain``.  When the glossy centres' fit measured the lights' distances
    (``glossy_refinement`` ``model = "near"`` in the candidates), ``near_known`` is set: a
    photo's glossy rays may be few or grazing (a lamp 14° above the floor: their stated
    errors 7–28°, 9° of parallax, meeting within 0.7–2.3°), and one distant light for them
    was 1.3° off.
    """
    if params.near and any((r.get("glossy_refinement") or {}).get("model") == "near"
                           for r in spheres.candidates if r.get("sphere") is not None):
        params = replace(params, near_known=True)
    params = _measured_glossy_errors(spheres, params)
    calibration = spheres.calibration or {}
    gain = calibration.get("neighbour_gain")
    if gain is not None:
        params = replace(params, neighbour_gain=float(gain))
    near, fitted = calibration.get("near_lights") or (None, 0)
    if not params.near or near is None or fitted < 6 or near >= NEAR_SHARE * fitted:
        held = calibration.get("inverse_distance")
        if params.near and held and params.capture_inverse_distance is None:
            return replace(params, capture_inverse_distance=(float(held["median"]),
                                                             float(held["spread"])))
        return params
    return replace(params, near=False)


def _measured_glossy_errors(spheres: SpheresResult, params: LightsParams) -> LightsParams:
    """`params` with the highlight and shadow-edge errors the glossy centres' fit measured
    (``glossy_refinement``: its median residuals, in units of the errors it states, taken as
    0.6745 standard deviations — the median of |r| for a normal law), and the light's angular
    spread its shadows' edges showed (``source_spread_rad``), when it was accepted.  When the
    long shadows' penumbra is wider than a step (``long_shadow_penumbra_px`` over
    `ffls.lights.penumbra.SHARP_PENUMBRA_PX`: an extended light), ``glossy_shadows`` left to
    the capture (None) is turned off.

    Why: the stated errors are guesses; on the generalisation grid the fit's highlight
    residuals are 0.05–0.14 of theirs, so in a photo's fit to its highlights and its shadows
    (`ffls.lights.glossy_fit.fit_photo_light`) the shadows outweighed the highlights, and an
    area light's soft shadow edges pulled the light 0.2–0.3° up."""
    from ffls.lights.glossy_fit import HIGHLIGHT_SIGMA_PX
    from ffls.lights.penumbra import SHARP_PENUMBRA_PX
    from ffls.lights.robust import MEDIAN_ABS

    for record in spheres.candidates:
        info = record.get("glossy_refinement") or {}
        if record.get("sphere") is None or "refused" in info:
            continue
        h, s = info.get("highlight_rms"), info.get("shadow_rms_px")
        if h is None or s is None or not (np.isfinite(h) and np.isfinite(s) and h > 0 and s > 0):
            continue
        spread, long = info.get("source_spread_rad"), info.get("long_shadow_penumbra_px")
        scale = float(info.get("reduced_by", 1))  # its stated errors' pixels, full-size
        params = replace(params, glossy_highlight_px=float(scale * HIGHLIGHT_SIGMA_PX * h
                                                           / MEDIAN_ABS),
                         glossy_shadow_px=float(s / MEDIAN_ABS),
                         glossy_source_spread=None if spread is None or not np.isfinite(spread)
                         else float(spread))
        if (params.glossy_shadows is None and long is not None
                and not long <= SHARP_PENUMBRA_PX):
            # An extended light: its long shadows are penumbrae, not the point source's steps
            # the shadow fit reads, and its sharp edges near the spheres' feet fix a low
            # light poorly (0.1–0.2 px of bias there, 0.8° of light).  The highlights alone.
            params = replace(params, glossy_shadows=False)
        return params
    return params


# How many photos (evenly spread) are read both in colour and by their luma to decide whether
# the luma may stand for the colour (`photo_reading`).
LUMA_CHECK_PHOTOS = 6


def photo_reading(capture, spheres: SpheresResult, params: LightsParams,
                  sphere_photos: Sequence[Path], reference=None, use_cache: bool = True,
                  spheres_key: str | None = None) -> tuple[LightsParams, dict]:
    """How the capture's photos are read for their fits: by their JPEG luma alone
    (``params.luma_clip_code`` set) or in colour, and the record of why (``lights.json``
    ``photo_reading``, `ffls.imaging.luma.LumaCheck.to_dict`).

    The luma serves matte spheres only (a glossy sphere's highlight is read in colour, whole
    discs), 8-bit colour JPEGs with one transfer for all channels, and only when
    `ffls.imaging.luma.check_luma` finds it proportional to the luminance on
    `LUMA_CHECK_PHOTOS` of them.  The check is cached with the spheres (`spheres_key`:
    ``spheres.key()`` computed once, as for `photo_cache_key`).
    """
    from ffls.files import write_json_atomic
    from ffls.imaging.luma import JPEG_SUFFIXES, check_luma, not_usable
    from ffls.lights.glossy import sphere_kinds

    if params.luma_clip_code is not None:
        return params, {"mode": "jpeg-luma", "luma_clip_code": params.luma_clip_code,
                        "reason": "given"}
    if not params.jpeg_luma:
        return params, not_usable("switched off (--no-jpeg-luma)").to_dict()
    if not sphere_photos or any(Path(p).suffix.lower() not in JPEG_SUFFIXES
                                for p in sphere_photos):
        return params, not_usable("the photos are not all JPEGs").to_dict()
    if "glossy" in sphere_kinds(spheres, params):
        return params, not_usable("glossy spheres are read in colour").to_dict()
    n = len(sphere_photos)
    pick = [Path(sphere_photos[i]) for i in
            sorted(set(np.linspace(0, n - 1, min(n, LUMA_CHECK_PHOTOS)).round().astype(int)))]
    cache_file = None
    if use_cache:
        key = hashlib.sha256(f"{LIGHTS_VERSION}|{params.key()}|{spheres_key or spheres.key()}|"
                             f"{capture.camera.response}|{reference!r}|"
                             f"{'|'.join(stamp_line(p.name, p) for p in pick)}".encode()
                             ).hexdigest()[:24]
        cache_file = capture.cache_dir / "lights" / f"reading-{key}.json"
        record = read_cached(cache_file)
        if record is not None:
            clip = record.get("luma_clip_code")
            usable = record.get("mode") == "jpeg-luma" and clip is not None
            return (replace(params, luma_clip_code=float(clip)) if usable else params), record
    rows, cols = pixel_union(fit_pixels(spheres, params))
    try:
        check = check_luma(pick, rows, cols, capture.camera.response, reference)
    except (FflsError, OSError, ValueError) as exc:
        check = not_usable(f"cannot read the photos to compare ({exc})")
    record = finite_or_none(check.to_dict())
    if cache_file is not None:
        write_json_atomic(cache_file, record)
    if check.usable:
        params = replace(params, luma_clip_code=float(check.clip_code))
    return params, record


def estimate_capture_lights(
    capture,
    spheres: SpheresResult | None = None,
    params: LightsParams | None = None,
    jobs: int = 1,
    progress: ProgressCallback | None = None,
    use_cache: bool = True,
) -> LightsData:
    """The light of every photo of a capture, in parallel, cached per photo.

    Each photo's result is written atomically to ``.ffls-cache/lights/photos/<key>.json`` as
    soon as it is done; a rerun reuses every cached result, so an interrupted run resumes and
    gives the same (byte-identical) ``lights.json``.

    Parameters
    ----------
    capture : ffls.capture.manifest.Capture
    spheres : SpheresResult, optional — default `prepare_spheres`.
    jobs : int — worker processes.
    progress : callable(done, total), optional.

    Returns
    -------
    LightsData — one entry per photo of ``[images] glob`` (named by the object camera's photo).
    """
    from threadpoolctl import threadpool_limits

    from ffls.files import remove_stale_temporaries, write_json_atomic

    params = params or params_for_capture(capture)
    remove_stale_temporaries(capture.cache_dir / "lights")  # left by a killed run
    spheres = spheres or prepare_spheres(capture, params, use_cache=use_cache)
    params = capture_light_model(params, spheres)
    photos = list(capture.images)
    sphere_photos = list(capture.photos_for_spheres)
    if len(sphere_photos) != len(photos):
        raise CaptureError(f"{len(sphere_photos)} sphere photos for {len(photos)} photos")
    names = [capture.relative_name(p) for p in photos]
    cache_dir = capture.cache_dir / "lights" / "photos"
    results: dict[int, dict] = {}
    from ffls.imaging.linear import reference_exposure

    reference = reference_exposure(sphere_photos)
    spheres_key = spheres.key()
    params, reading = photo_reading(capture, spheres, params, sphere_photos, reference,
                                    use_cache, spheres_key)
    keys = [photo_cache_key(capture, p, q, spheres, params, reference, spheres_key)
            for p, q in zip(photos, sphere_photos, strict=True)]
    if use_cache:
        for i, key in enumerate(keys):
            entry = read_cached(cache_dir / f"{key}.json")
            if entry is not None:
                results[i] = entry
    todo = [i for i in range(len(photos)) if i not in results]
    total = len(photos)
    import logging

    logging.getLogger("ffls.lights").info("lights: %d of %d photos cached, %d to estimate",
                                          len(results), total, len(todo))
    if progress:
        progress(len(results), total)

    def done(i: int, entry: dict) -> None:
        if capture.sphere_images is not None:
            entry.setdefault("sphere_image", capture.relative_name(sphere_photos[i]))
        results[i] = json.loads(json.dumps(entry))
        if use_cache:
            write_json_atomic(cache_dir / f"{keys[i]}.json", results[i])
        if progress:
            progress(len(results), total)

    tasks = [(i, str(sphere_photos[i]), names[i]) for i in todo]
    if jobs <= 1 or len(tasks) <= 1:
        with threadpool_limits(1):
            pixels = fit_pixels(spheres, params)
            for i, photo, name in tasks:
                entry = estimate_photo_light(photo, capture, spheres, params, pixels, name=name,
                                             reference_exposure=reference)
                done(i, entry.to_dict())
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs, initializer=_worker_init,
                                 initargs=(capture, spheres.to_dict(), params,
                                           reference)) as pool:
            futures = [pool.submit(_worker_run, t) for t in tasks]
            for fut in as_completed(futures):
                i, entry = fut.result()
                done(i, entry)
    reject_odd_formats([results[i] for i in range(total)])
    entries = [entry_from_dict(results[i], spheres.stage, where=f"photo {i}")
               for i in range(total)]
    records = [SphereRecord(s.center, s.radius, s.edge_residual_px, {
        "circle_px": [float(x) for x in s.circle_px], "edge_points": s.edge_points,
        "silhouette_center": None if s.silhouette_center is None
        else [float(x) for x in s.silhouette_center],
        "bounce": float(s.bounce), "masked_pixels": len(s.excluded),
        "limb_depth": None if s.limb_depth is None else [float(x) for x in s.limb_depth]})
        for s in spheres.spheres]
    extra = {"parameters": asdict(params), "calibration": finite_or_none(spheres.calibration),
             "candidates": finite_or_none(spheres.candidates),
             "photo_reading": finite_or_none(reading)}
    return LightsData(stage=spheres.stage, entries=entries, spheres=records, extra=extra)
