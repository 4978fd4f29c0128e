"""``ffls composite`` as a library call: two capture folders, a background, a map → composite.

Order of work: every alignment check first (`ffls.composite.align`, cheap: manifests, one photo
header, the lights files, the background), so a mismatch fails before anything is built or
written; then both reflectance fields (`ffls.field.build_field`, cached in each capture), the
automatic matte (`ffls.composite.matte`) unless one is given, both relit under the same map by
`ffls.relight.relight_capture` (the weights are the relighting's own), and the differential
composite (`ffls.composite.differential`).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ffls.composite import align
from ffls.composite.differential import differential_composite
from ffls.composite.matte import MatteResult, estimate_matte
from ffls.conventions import StageFrame
from ffls.errors import FflsError, LightsFileError
from ffls.progress import ProgressCallback
from ffls.relight.envmap import EnvMap


@dataclass
class CompositeResult:
    """What `composite_captures` made.

    Attributes
    ----------
    image : (H, W, 3) float32 — the composite, linear (the background's units).
    relit_object, relit_surface : (H, W, 3) float32 — both captures under the map.
    matte : (H, W) float32 — the α used.
    matte_result : MatteResult or None — the automatic matte's details (None when given).
    irradiance : bool — whether the weights were divided by each photo's irradiance.
    hard_light : HardLightTerms or None — the hard light's terms (``hard_light="carve"``).
    """

    image: NDArray[np.float32]
    relit_object: NDArray[np.float32]
    relit_surface: NDArray[np.float32]
    matte: NDArray[np.float32]
    matte_result: MatteResult | None
    irradiance: bool
    hard_light: object = None


def photo_size(capture) -> tuple[int, int]:
    """(width, height) of a capture's photos: ``[camera]`` width/height, else the first photo."""
    if capture.camera.width and capture.camera.height:
        return int(capture.camera.width), int(capture.camera.height)
    from ffls.imaging.codec import read_image

    h, w = read_image(capture.images[0]).shape
    return int(w), int(h)


def read_lights_data(capture, lights: str | os.PathLike[str] | None):
    """The capture's ``LightsData`` (its ``lights.json`` by default)."""
    from ffls.lights.lightsfile import read_lights

    path = Path(capture.lights_path if lights is None else lights)
    if not path.exists():
        raise LightsFileError("file not found (run 'ffls lights CAPTURE' first, or give the "
                              "lights file)", path)
    return read_lights(path)


def read_mask(path: str | os.PathLike[str], size: tuple[int, int], what: str
              ) -> NDArray[np.float32]:
    """A matte or local mask file → (H, W) float32 in [0, 1] (mean of its channels; integer
    images scaled by their white level)."""
    from ffls.imaging.linear import load_radiance

    img = load_radiance(path, "linear").radiance
    a = np.asarray(img, dtype=np.float32)
    if a.ndim == 3:
        a = a.mean(axis=-1)
    h, w = a.shape
    if (w, h) != tuple(size):
        raise FflsError(f"the {what} is {w}×{h} but the capture's photos are "
                        f"{size[0]}×{size[1]}", path)
    return np.clip(a, 0.0, 1.0)


def read_background(path: str | os.PathLike[str], response: str = "auto"
                    ) -> NDArray[np.float32]:
    """The background as linear radiance (EXR/HDR/PFM as is; 8/16-bit through `response`)."""
    from ffls.imaging.linear import load_radiance

    return np.asarray(load_radiance(path, response).radiance, dtype=np.float32)


def composite_captures(object_capture, surface_capture, background: NDArray | str | os.PathLike,
                       envmap: EnvMap, object_lights: str | os.PathLike[str] | None = None,
                       surface_lights: str | os.PathLike[str] | None = None,
                       matte: NDArray | str | os.PathLike | None = None,
                       local_mask: NDArray | str | os.PathLike | None = None,
                       response: str = "auto", domain: str = "upper",
                       use_irradiance: bool = True, method: str = "voronoi",
                       dtype: str = "auto", cache: bool = True, jobs: int = 1,
                       progress: ProgressCallback | None = None,
                       surface_weights: str = "matched",
                       mask_spheres: bool = False, hard_light: str = "off") -> CompositeResult:
    """Composite the object of `object_capture` into `background` (module docstring).

    Parameters
    ----------
    object_capture, surface_capture : ffls.capture.Capture — the object on the surface, and
        the surface alone, same camera and stage.
    background : (H, W, 3) linear array or an image file (read with `response`).
    envmap : the light map at the object's place, in the object capture's stage frame.
    object_lights, surface_lights : lights files (default: each capture's ``lights.json``).
    matte, local_mask : (H, W) arrays or image files; None for the automatic matte / no mask.
    domain, use_irradiance, method : as `ffls.relight.relight_capture`.
    mask_spheres : also leave the object capture's calibration spheres (``lights.json``
        circles) out of the difference (`ffls.composite.differential.outside_circles`).
    surface_weights : ``"matched"`` (default): the surface is relit through the object
        capture's lights — each object photo's weight goes to the surface image predicted
        under that photo's light (`relight_matched`), so the two relit images share their
        lighting error and it cancels in O − S; ``"own"``: the surface capture's own Voronoi
        (or linear) weights.

    Raises
    ------
    FflsError
        Misaligned inputs (`ffls.composite.align`), unreadable files, missing lights.
    """
    from ffls.relight.combine import load_lights, relight_capture
    from ffls.relight.field import build_field

    size = photo_size(object_capture)
    align.check_same_camera(object_capture, surface_capture, size, photo_size(surface_capture))
    odata = read_lights_data(object_capture, object_lights)
    sdata = read_lights_data(surface_capture, surface_lights)
    if odata.stage is not None and sdata.stage is not None:
        align.check_same_stage(odata.stage, sdata.stage, object_capture.unit,
                               sdata.source or surface_capture.root)
    else:
        warnings.warn("a lights file has no stage frame; the two captures' stages cannot be "
                      "compared", stacklevel=2)
    bg_where = None
    if not isinstance(background, np.ndarray):
        bg_where = background
        background = read_background(background, response)
    align.check_background(np.shape(background), size, bg_where)
    given_matte = None
    if matte is not None:
        given_matte = (read_mask(matte, size, "matte") if not isinstance(matte, np.ndarray)
                       else np.asarray(matte, dtype=np.float32))
        align.check_background(given_matte.shape, size, None)
    mask = None
    if local_mask is not None:
        mask = (read_mask(local_mask, size, "local mask")
                if not isinstance(local_mask, np.ndarray)
                else np.asarray(local_mask, dtype=np.float32))
        align.check_background(mask.shape, size, None)

    if mask_spheres:
        from ffls.composite.differential import outside_circles

        circles = sphere_circles(odata, object_capture.camera.K)
        if not circles:
            raise FflsError("--mask-spheres: the lights file records no sphere circles",
                            odata.source)
        spheres = outside_circles(circles, size)
        mask = spheres if mask is None else mask * spheres
    olights = load_lights(object_capture, odata)
    slights = load_lights(surface_capture, sdata)
    irr = use_irradiance and olights.irradiance is not None and slights.irradiance is not None
    if use_irradiance and not irr:
        warnings.warn("not every photo of both captures has an irradiance; weights are not "
                      "divided by irradiance", stacklevel=2)
    ofield = build_field(object_capture, dtype=dtype, cache=cache, jobs=jobs, progress=progress)
    sfield = build_field(surface_capture, dtype=dtype, cache=cache, jobs=jobs, progress=progress)
    result = None
    if given_matte is None:
        result = estimate_matte(ofield, olights.images, olights.directions, sfield,
                                slights.images, slights.directions,
                                olights.irradiance if irr else None,
                                slights.irradiance if irr else None)
        alpha = result.alpha
    else:
        alpha = given_matte
    terms = None
    if hard_light == "carve":
        terms = _hard_light(envmap, ofield, olights, sfield, slights, irr, alpha, odata,
                            object_capture, size, domain)
        if terms is not None:
            envmap = terms.light.rest
    elif hard_light != "off":
        raise ValueError(f"hard_light must be 'off' or 'carve', got {hard_light!r}")
    ores = relight_capture(object_capture, olights, envmap, None, domain, irr, field=ofield,
                           method=method)
    obj = ores.images[0]
    if surface_weights == "own":
        surf = relight_capture(surface_capture, slights, envmap, None, domain, irr,
                               field=sfield, method=method).images[0]
    elif surface_weights == "matched":
        surf = relight_matched(ores.weights[0], ofield, olights, sfield, slights, irr)
    else:
        raise ValueError(f"surface_weights must be 'matched' or 'own', got {surface_weights!r}")
    if terms is not None:
        obj = obj + terms.relit_object
        surf = surf + terms.relit_surface
    image = differential_composite(background, obj, surf, alpha, mask)
    return CompositeResult(image, obj, surf, alpha, result, irr, terms)


def _hard_light(envmap, ofield, olights, sfield, slights, irr, alpha, odata, capture, size,
                domain):
    """`ffls.composite.hardlight.hard_light_terms` for two captures (None: no hard light)."""
    from ffls.composite import hardlight
    from ffls.composite.matte import surface_prediction_weights

    if odata.stage is None or not odata.spheres:
        raise FflsError("--hard-light carve needs the stage frame and the spheres (their "
                        "radius puts the table at z = −R) in the object capture's lights file",
                        odata.source)
    radius = float(np.median([s.radius for s in odata.spheres]))
    plane = hardlight.table_plane(capture.camera.K, odata.stage, size, -radius,
                                  getattr(capture.camera, "distortion", None))
    p = surface_prediction_weights(olights.directions, slights.directions,
                                   olights.irradiance if irr else None,
                                   slights.irradiance if irr else None)
    ws = np.zeros((len(olights.images), sfield.n_images))
    ws[:, sfield.index_of(slights.images)] = p
    circles = sphere_circles(odata, capture.camera.K)
    return hardlight.hard_light_terms(
        envmap, ofield, ofield.index_of(olights.images), olights.directions, sfield, ws,
        olights.irradiance if irr else None, alpha, plane, circles or None, domain,
        tolerance_deg=direction_tolerance_deg(odata))


def direction_tolerance_deg(lights_data) -> float:
    """How far the lights file's directions may be off, degrees: the median over its accepted
    photos of the median ``disagreement_deg`` of their spheres (``ffls lights`` records how far
    each sphere's direction is from the joint one); 0 for a file that records none (exact
    lights: a gantry's, or a synthetic capture's truth)."""
    per = []
    for e in lights_data.entries:
        if not e.ok:
            continue
        d = [float(p["disagreement_deg"]) for p in e.per_sphere
             if p.get("used", True) and p.get("disagreement_deg") is not None]
        if d:
            per.append(float(np.median(d)))
    return float(np.median(per)) if per else 0.0


def relight_matched(object_weights: NDArray, object_field, object_lights, surface_field,
                    surface_lights, use_irradiance: bool) -> NDArray[np.float32]:
    """The surface relit through the object capture's lights.

    ``S = Σ_i w_i Ŝ_i`` with ``Ŝ_i = Σ_j p_ij S_j`` the surface under object light i
    (`ffls.composite.matte.surface_prediction_weights`) and w_i the object photo's own weight
    from `ffls.relight.relight_capture` (already divided by E_i): the surface's weights are
    ``Pᵀ w``.  When both captures have the same lights P is the identity and this is the
    surface's own relighting.

    Parameters
    ----------
    object_weights : (N_O_field, 3) — the object field's weights for the map.
    object_lights, surface_lights : `ffls.relight.combine.Lights` of the accepted photos.

    Returns
    -------
    (H, W, 3) float32
    """
    from ffls.composite.matte import surface_prediction_weights
    from ffls.relight.combine import relight_field

    oidx = object_field.index_of(object_lights.images)
    p = surface_prediction_weights(
        object_lights.directions, surface_lights.directions,
        object_lights.irradiance if use_irradiance else None,
        surface_lights.irradiance if use_irradiance else None)
    ws = np.zeros((surface_field.n_images, 3))
    ws[surface_field.index_of(surface_lights.images)] = p.T @ np.asarray(object_weights)[oidx]
    return relight_field(surface_field, ws)


def sphere_circles(lights_data, K: NDArray) -> list[list[float]]:
    """The fitted spheres' image circles ``[u, v, r]`` (pixels) from a ``LightsData``: the
    recorded ``circle_px``, else the centre's projection with r = fx·R / √(|c|² − R²)."""
    from ffls.conventions import rays_to_pixels

    out = []
    for sph in lights_data.spheres:
        c = sph.extra.get("circle_px")
        if c is not None and len(c) == 3:
            out.append([float(v) for v in c])
            continue
        centre = np.asarray(sph.center, dtype=np.float64)
        d2 = float(centre @ centre) - float(sph.radius) ** 2
        if d2 <= 0:
            continue
        u, v = rays_to_pixels(centre[None], K)[0]
        out.append([float(u), float(v), float(K[0, 0] * sph.radius / np.sqrt(d2))])
    return out


def stage_of(capture, lights: str | os.PathLike[str] | None = None) -> StageFrame | None:
    """The stage frame of a capture's lights file, or None."""
    return read_lights_data(capture, lights).stage
