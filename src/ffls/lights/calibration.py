"""Shading calibration of the sphere centres, once per capture (see `ffls.lights.model`).

The silhouettes leave each centre a few hundredths of a pixel off — at 20 px radius already
0.1–0.2° of light direction — so the centres and the floor bounce κ are refined from the shading of
a spread of photos, each sphere on its own with each photo's light free (`refine_center`,
`calibrate_spheres`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import StageFrame, normalize, tangent_basis
from ffls.display import luminance
from ffls.lights.bounce import (
    bounce_factor,
    neighbour_bounce_factor,
    neighbour_shadow,
    neighbours_of,
    second_bounce_factor,
)
from ffls.lights.glossy import sphere_kinds
from ffls.lights.limb import photo_edges, silhouette_depth
from ffls.lights.model import (
    FloatArray,
    _rejected,
    estimate_light,
    fit_pixels,
    fit_sphere_light,
)
from ffls.lights.params import LightsParams
from ffls.lights.robust import residual_thresholds
from ffls.lights.sphere_pixels import SpherePixels
from ffls.lights.spheres import (
    Sphere,
    SpheresResult,
    stage_frame_of,
)
from ffls.progress import ProgressCallback

# The shading moves a centre by at most this many radii along each axis (`refine_center`); a
# centre within `BOUND_TOL` radii of it stopped there (`calibrate_spheres`).
MAX_MOVE = 0.5
BOUND_TOL = 1e-3
# The gain γ of the light between neighbouring spheres is fitted in [0, this]: above 1 it takes
# in an albedo given too low, or light from the object that the model lacks.
MAX_NEIGHBOUR_GAIN = 2.0


def refine_center(
    sp: SpherePixels,
    center: NDArray,
    radius: float,
    values: NDArray,
    usable: NDArray[np.bool_],
    directions: NDArray,
    inverse_distances: NDArray,
    up_camera: NDArray,
    params: LightsParams = LightsParams(),
    bounce: float = 0.0,
    free_lights: bool = True,
    emitter_axes: NDArray | None = None,
    fit_bounce: bool = True,
    neighbours: Sequence[tuple[NDArray, float]] = (),
) -> tuple[FloatArray, float, float, float | None]:
    """Refine one sphere's centre (and its floor-bounce κ) from its shading in J photos.

    The silhouette fixes the centre to a few hundredths of a pixel at best, and a dim rim
    biases it; but a centre error δ moves every normal by about δ/r (r the radius in pixels),
    which at r = 20 px and δ = 0.05 px is already 0.15° of light direction.  The shading pins
    the centre much tighter: with the light of each photo free (its direction from this sphere,
    at the distance the joint fit found), the centre and κ are fitted to all photos at once,
    the scale and ambient of each photo eliminated by linear least squares (variable
    projection), residuals relative to each photo's scale, soft-L1 so that a stray shadow
    counts little.

    Parameters
    ----------
    sp : SpherePixels — the sphere's pixels (their sub-rays are kept, the geometry moves).
    center : (3,) start centre, camera frame; radius : float.
    values : (J, M) float — luminance of the sphere's pixels in J photos.
    usable : (J, M) bool — unsaturated, finite.
    directions : (J, 3) unit — start light directions seen from this sphere, camera frame.
    inverse_distances : (J,) — 1/distance of each light from the sphere centre (0: distant).
    up_camera : (3,); bounce : start κ.
    free_lights : bool — False keeps each photo's light direction as given (then a bias common
        to all spheres' centres survives: the lights were estimated with them).
    emitter_axes : (J, 3) unit, optional — for ``params.emitter == "lambertian"``, the axis of
        each near light (from the scene centre towards it); its intensity falls as the cosine
        off that axis.
    fit_bounce : bool — False holds κ at `bounce` (the floor's albedo measured on its own
        pixels, `floor_kappa`) and refines the centre alone.
    neighbours : sequence of (centre (3,), radius) — the other spheres near enough to light
        this one (`ffls.lights.bounce.neighbours_of`); their light, of albedo
        ``params.sphere_albedo`` under each photo's light, joins the model
        (`ffls.lights.bounce.neighbour_bounce_factor`, at the start geometry) times a gain γ
        fitted here (1: as computed; 0: a renderer without interreflections), and the pixels
        they shadow are left out (`ffls.lights.bounce.neighbour_shadow`).

    Returns
    -------
    center : (3,) float; bounce : float; relative_rms : float (median over photos);
    neighbour_gain : float or None — γ (None: no neighbour).
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    Y = np.where(usable, values, 0.0).astype(np.float64)
    Wm = usable.astype(np.float64)
    J, M = Y.shape
    up = np.asarray(up_camera, dtype=np.float64)
    c0 = np.asarray(center, dtype=np.float64)
    D0 = normalize(directions)
    E1 = np.empty_like(D0)
    E2 = np.empty_like(D0)
    for j in range(J):
        E1[j], E2[j] = tangent_basis(D0[j])
    wR = np.asarray(inverse_distances, dtype=np.float64) * radius
    wts = sp.weights
    facing = params.emitter == "lambertian" and emitter_axes is not None and np.any(wR > 0)
    A_e = normalize(emitter_axes) if facing else None
    use_k = params.bounce
    fit_k = use_k and fit_bounce
    # The centre moves across the line of sight, and along it only with `calibrate_depth`:
    # depth changes the shading little, so interreflections the model misses can pull it.
    if params.calibrate_depth:
        basis = np.eye(3)
    else:
        basis = np.stack(tangent_basis(normalize(c0)), axis=1)  # (3, 2)
    n_c = basis.shape[1]
    fit_g = len(neighbours) > 0
    n_g = n_c + int(fit_k)  # γ's index
    n_glob = n_g + int(fit_g)

    # The sphere's own shadow on the floor, per photo, at the start geometry (it moves little).
    uniform0 = bounce_factor(sp, up)
    shadow = np.zeros((J, M))
    if use_k and params.bounce_shadow:
        for j in range(J):
            shadow[j] = uniform0 - bounce_factor(sp, up, c0, radius, D0[j])
    # Its second order (per unit κ, the sphere's albedo in it), at the start geometry too.
    second = np.zeros((J, M))
    if use_k and params.second_bounce:
        for j in range(J):
            second[j] = params.sphere_albedo * second_bounce_factor(sp, up, D0[j])

    # What the neighbouring spheres send this one, per photo, and where they shadow it (at the
    # start geometry too).
    neighbour = np.zeros((J, M))
    if len(neighbours):
        n0 = normalize(sp.mean_normals)
        for c_b, r_b in neighbours:
            neighbour += params.sphere_albedo * neighbour_bounce_factor(
                c0 + radius * n0, n0, c_b, r_b, D0)
        Wm = Wm * ~neighbour_shadow(c0 + radius * n0, D0, list(neighbours))
        Y = Y * Wm

    def evaluate(x: FloatArray) -> FloatArray:
        geo = sp.moved(c0 + radius * (basis @ x[:n_c]), radius)
        N = geo.normals                                       # (M, S, 3)
        F = bounce_factor(geo, up)[None] - shadow             # (J, M)
        kappa = (x[n_c] if fit_k else bounce) if use_k else 0.0
        if free_lights:
            t = x[n_glob:].reshape(J, 2)
            D = normalize(D0 + t[:, :1] * E1 + t[:, 1:] * E2)  # (J, 3)
        else:
            D = D0
        nd = np.einsum("msk,jk->jms", N, D)                   # (J, M, S)
        # Point light at distance 1/w from the centre: v = d − wR N (units of distance).
        nv = nd - wR[:, None, None]
        vn2 = 1.0 - 2.0 * wR[:, None, None] * nd + wR[:, None, None] ** 2
        if facing:
            # Emitter cosine (axis · v)/|v| with v = d − wR N.
            q = (np.einsum("jk,jk->j", D, A_e)[:, None, None]
                 - wR[:, None, None] * np.einsum("msk,jk->jms", N, A_e))
            direct = (np.maximum(nv, 0.0) * q / (vn2 * vn2)) @ wts           # (J, M)
        else:
            direct = (np.maximum(nv, 0.0) / (vn2 * np.sqrt(vn2))) @ wts     # (J, M)
        shape = direct + kappa * (np.maximum(D @ up, 0.0)[:, None] * F + second)
        if fit_g:
            shape = shape + x[n_g] * neighbour
        cols = [shape] + ([np.ones_like(shape)] if params.ambient else [])
        A = np.stack(cols, axis=-1) * Wm[..., None]                      # (J, M, p)
        AtA = np.einsum("jmp,jmq->jpq", A, A) + 1e-12 * np.eye(len(cols))[None]
        Aty = np.einsum("jmp,jm->jp", A, Y)
        coef = np.linalg.solve(AtA, Aty[..., None])[..., 0]              # (J, p)
        pred = np.einsum("jmp,jp->jm", A, coef)
        scale = np.maximum(coef[:, 0], 1e-12)
        return ((pred - Y * Wm) / scale[:, None]).ravel()

    n_loc = 2 * J if free_lights else 0
    sparsity = lil_matrix((J * M, n_glob + n_loc), dtype=np.int8)
    sparsity[:, :n_glob] = 1
    for j in range(J if free_lights else 0):
        sparsity[j * M:(j + 1) * M, n_glob + 2 * j:n_glob + 2 * j + 2] = 1
    x0 = np.zeros(n_glob + n_loc)
    lo = np.full_like(x0, -np.inf)
    hi = np.full_like(x0, np.inf)
    lo[:n_c], hi[:n_c] = -MAX_MOVE, MAX_MOVE  # the centre moves by less than half a radius
    if fit_k:
        # Strictly inside the bounds: trf measures the gradient of a variable at its bound as 0.
        x0[n_c] = min(max(bounce, 0.01), 0.9 * params.max_bounce)
        lo[n_c], hi[n_c] = 0.0, params.max_bounce
    if fit_g:
        x0[n_g], lo[n_g], hi[n_g] = 1.0, 0.0, MAX_NEIGHBOUR_GAIN
    res = least_squares(evaluate, x0, jac_sparsity=sparsity.tocsr() if free_lights else None,
                        bounds=(lo, hi),
                        method="trf", loss="soft_l1", f_scale=0.02, x_scale="jac",
                        xtol=1e-8, ftol=1e-9, gtol=1e-9, max_nfev=40)
    r = res.fun.reshape(J, M)
    per_photo = np.sqrt(np.sum(r**2, axis=1) / np.maximum(Wm.sum(axis=1), 1))
    kappa = (float(res.x[n_c]) if fit_k else float(bounce)) if use_k else 0.0
    gain = float(res.x[n_g]) if fit_g else None
    return c0 + radius * (basis @ res.x[:n_c]), kappa, float(np.median(per_photo)), gain


def calibrate_spheres(
    spheres: SpheresResult,
    photos: Sequence[tuple[NDArray, NDArray]],
    params: LightsParams = LightsParams(),
    progress: ProgressCallback | None = None,
    stage_origin: NDArray | None = None,
    stage_up: NDArray | None = None,
) -> SpheresResult:
    """Refine every sphere's centre and floor-bounce coefficient from the shading of photos.

    Alternates (``params.calibration_rounds`` times): the light of every photo with the
    current centres (`estimate_light`), then each sphere's centre and κ with those lights as
    starting points (`refine_center`, the light directions free per sphere, so that one
    sphere's error does not pass to the others).  The stage frame is rebuilt from the refined
    centres.

    Parameters
    ----------
    spheres : SpheresResult — from the silhouettes (eq. (1)).
    photos : sequence of (radiance (H, W, 3), saturated (H, W)) — a spread of photos.
    stage_origin, stage_up : ``[stage]`` overrides, camera frame.

    Returns
    -------
    SpheresResult — with ``calibration`` recording photos used, the shift of each centre
    (pixels) and the median relative RMS.
    """
    from ffls.conventions import rays_to_pixels

    current = spheres
    # The rejection threshold of each sphere, from its fits in these photos (before anything
    # is rejected with it).
    thresholds = sphere_thresholds(spheres, photos, params)
    current.calibration = {**(current.calibration or {}), "rms_threshold": thresholds}
    if not spheres.up_known:
        # Without the floor's normal there is no floor bounce to calibrate.
        params = replace(params, bounce=False)
    K = len(spheres.spheres)
    shifts = [0.0] * K
    gains: list[float | None] = [None] * K  # γ of the spheres with a neighbour
    rms: list[float | None] = [None] * K
    used = [0] * K
    failed: list[str | None] = [None] * K
    steps = params.calibration_rounds * (len(photos) + K)
    step = 0
    # κ from the floor's own pixels (`floor_kappa`) when the spheres' albedo is known.
    kappa_floor: float | None = None
    floor_record: dict | None = None
    for _ in range(params.calibration_rounds):
        at_bound = [False] * K  # this round's centres that stopped at the bound of their move
        pixels = fit_pixels(current, params)
        up = current.stage.axes_camera[2]
        entries = []
        for rad, sat in photos:
            entries.append(_estimate_or_reject(rad, sat, current, pixels, params))
            step += 1
            if progress:
                progress(step, steps)
        if params.bounce and params.floor_kappa and kappa_floor is None:
            kappa_floor, floor_record = floor_kappa(current, photos, entries, params, pixels)
        kinds = sphere_kinds(current, params)
        shading = []  # per sphere: (pixels, Y, U, D, W, axes) of its refinement, or None
        for k, (sph, sp_all) in enumerate(zip(current.spheres, pixels, strict=True)):
            step += 1
            if progress:
                progress(step, steps)
            if kinds[k] != "matte":
                # A glossy sphere's shading is not the Lambertian model's: its silhouette
                # centre stands.
                shading.append(None)
                continue
            stride = int(np.ceil(len(sp_all) / max(params.calibration_pixels, 1)))
            sp = sp_all.subset(np.arange(0, len(sp_all), stride))
            rows = []
            for (rad, sat), e in zip(photos, entries, strict=True):
                if not e.ok or not e.per_sphere[k]["used"]:
                    continue
                if e.per_sphere[k]["lit_pixels"] < 0.2 * len(sp_all):
                    continue
                d = axis = np.asarray(e.direction_camera)
                if e.position_camera is not None:
                    to_light = np.asarray(e.position_camera) - sph.center
                    dist = float(np.linalg.norm(to_light))
                    d, w = to_light / dist, 1.0 / dist
                else:
                    w = 0.0
                lum = luminance(sp.read(rad)).astype(np.float64)
                ok = np.isfinite(lum) & ~np.asarray(sp.read(sat, any_of=True), dtype=bool)
                rows.append((lum, ok, d, w, axis))
            if len(rows) < 3:
                shading.append(None)
                continue
            shading.append((sp, np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                            np.array([r[2] for r in rows]), np.array([r[3] for r in rows]),
                            np.array([r[4] for r in rows])))
        centers = np.array([x.center for x in current.spheres])
        radii = np.array([x.radius for x in current.spheres])
        is_matte = np.array([kind == "matte" for kind in kinds])
        near_by = [neighbours_of(centers, radii, k, senders=is_matte) for k in range(K)]
        refined = [None if inputs is None else
                   refine_center(inputs[0], sph.center, sph.radius, *inputs[1:5], up, params,
                                 sph.bounce, emitter_axes=inputs[5], neighbours=near_by[k])
                   for k, (sph, inputs) in enumerate(zip(current.spheres, shading,
                                                         strict=True))]
        seen = [r[1] for r in refined if r is not None and np.isfinite(r[1])]
        if (kappa_floor is not None and np.isfinite(kappa_floor) and seen
                and max(seen) >= HOLD_SHARE * kappa_floor):
            # The spheres' shading sees the floor's bounce (one of them at least half of what
            # a floor of that albedo sends): κ is the floor's own measure, and the centres are
            # refined with it held.  Far below it on every sphere, the bounce does not reach
            # them (a cloth under them, a renderer without interreflections) and the shading's
            # κ stands.
            for k, (sph, inputs) in enumerate(zip(current.spheres, shading, strict=True)):
                if inputs is None:
                    continue
                held = refine_center(inputs[0], sph.center, sph.radius, *inputs[1:5], up,
                                     params, kappa_floor, emitter_axes=inputs[5],
                                     fit_bounce=False, neighbours=near_by[k])
                if np.all(np.isfinite(held[0])) and np.isfinite(held[2]):
                    refined[k] = held
        new_spheres = []
        for k, (sph, result) in enumerate(zip(current.spheres, refined, strict=True)):
            if result is None:
                new_spheres.append(sph)
                continue
            c_new, kappa, rel, gain = result
            if not (np.all(np.isfinite(c_new)) and np.isfinite(kappa)):
                # The refinement diverged: keep the silhouette's centre (never a NaN on file).
                new_spheres.append(sph)
                failed[k] = "the shading refinement diverged; the silhouette centre is kept"
                continue
            if rel > params.calibration_max_rms:
                # A real sphere's shading departs from the model by a few per cent (gloss, a
                # soft terminator): fitted to it, the centre would follow that departure
                # (DiLiGenT's ball: 0.3–0.5 px, 0.3° of light direction), and a large sphere's
                # silhouette is the better measure.  Its floor bounce κ is kept while the model
                # still nearly fits (a bright floor: κ 0.35 at floor albedo 0.3, residual
                # 2.0 %); beyond twice the limit κ soaks up whatever the model lacks (a room's
                # light: residual 8 %, κ 0.3–0.5, directions 8° off) and stays as it was.
                keep_kappa = np.isfinite(kappa) and rel <= 2 * params.calibration_max_rms
                new_spheres.append(replace(sph, bounce=kappa) if keep_kappa else sph)
                rms[k] = float(rel)
                failed[k] = (f"shading residual {100 * rel:.1f} % of the scale: the silhouette "
                             "centre is kept")
                continue
            sil = sph.silhouette_center if sph.silhouette_center is not None else sph.center
            px = rays_to_pixels(np.stack([c_new, sil]), current.K, current.distortion)
            shifts[k] = float(np.linalg.norm(px[0] - px[1]))
            rms[k] = rel if np.isfinite(rel) else None
            used[k] = len(shading[k][1])
            if gain is not None and np.isfinite(gain):
                gains[k] = gain
            # Stopped at the bound of its move (half a radius along a camera axis): the
            # shading's cost had its minimum beyond it — light the model lacks (the object's)
            # pulling it, or a silhouette start a radius off — and the depth is no measurement.
            at_bound[k] = bool(params.calibrate_depth and np.max(np.abs(
                c_new - np.asarray(sph.center))) >= (MAX_MOVE - BOUND_TOL) * sph.radius)
            new_spheres.append(Sphere(c_new, sph.radius, sph.circle_px, sph.edge_residual_px,
                                      sph.edge_points, sil, kappa, sph.excluded))
        stage = calibrated_stage(new_spheres, rms, stage_origin, stage_up)
        current = SpheresResult(new_spheres, stage, current.shape, current.K,
                                current.distortion, current.hinted,
                                {"rms_threshold": thresholds}, current.percentile,
                                current.up_known)
    moved, glossy_record = glossy_centres_by_matte_lights(current, photos, params, rms,
                                                          stage_origin, stage_up)
    if moved is not current:
        # The photos' lights again with the glossy spheres where their highlights put them.
        current = moved
        pixels = fit_pixels(current, params)
        entries = [_estimate_or_reject(rad, sat, current, pixels, params) for rad, sat in photos]
    # The silhouettes' depths at l·v = 0, all photos at once under the lights just fitted
    # (`ffls.lights.limb.silhouette_depth`): freed of the limb's shading, of the blur and of the
    # shading's line of sight, within 1–2 mm on the generalisation grid (`docs/benchmarks.md`,
    # stop 14), where light the model lacks pulls the shading's depth by up to 18 mm (the
    # object's, on issue 10's stage A).  The plane takes both kinds, each sphere weighed by
    # the error their disagreement shows (`frame_centers`); set on every sphere or none.  The
    # light fits keep the calibrated centres.
    images = [rad for rad, _ in photos]
    limbs: list[list[float] | None] = [None] * K
    for k, sph in enumerate(current.spheres):
        if kinds[k] != "matte":
            continue
        towards = [light_towards(e, sph.center) for e in entries]
        edges, cosines = photo_edges(images, towards, sph.center, sph.radius, current.K,
                                     current.distortion)
        fit = silhouette_depth(edges, cosines, sph.center, sph.radius, current.K,
                               current.distortion)
        if fit is not None and np.isfinite(fit[0]) and fit[0] > sph.radius:
            limbs[k] = list(fit)
    # Three spheres or more: the plane is the centres' (with fewer it comes from the floor).
    use_limb = K >= 3 and all(x is not None for x in limbs)
    if use_limb:
        current.spheres = [replace(sph, limb_depth=(x[0], x[1]))
                           for sph, x in zip(current.spheres, limbs, strict=True)]
        current.stage = calibrated_stage(current.spheres, rms, stage_origin, stage_up)
    fitted = [e for e in entries if e.ok]
    current.calibration = {
        "photos": len(photos), "rounds": params.calibration_rounds,
        "photos_per_sphere": used, "center_shift_px": shifts, "relative_rms": rms,
        "rms_threshold": sphere_thresholds(current, photos, params),
        # [near, fitted]: how many of these photos' lights the spheres place at a finite
        # distance (`ffls.lights.driver.capture_light_model`).
        "near_lights": [sum(1 for e in fitted if e.position_camera is not None), len(fitted)],
    }
    measured_gains = [g for g in gains if g is not None]
    if measured_gains:
        # How much of the computed light between neighbouring spheres the shading shows (1 on
        # a real stage; 0 in a renderer without interreflections), for the photos' fits
        # (`LightsParams.neighbour_gain`).
        current.calibration["neighbour_gain"] = float(np.median(measured_gains))
    w = [1.0 / float(np.linalg.norm(np.asarray(e.position_camera) - current.stage.origin_camera))
         for e in fitted if e.position_camera is not None
         and e.extra.get("spheres_used", 0) >= 3]
    if len(w) >= 6:
        # The lights' distance where three spheres or more vouch for it
        # (`ffls.lights.driver.capture_light_model`, `LightsParams.capture_inverse_distance`).
        med = float(np.median(w))
        current.calibration["inverse_distance"] = {
            "median": med, "spread": float(1.4826 * np.median(np.abs(np.array(w) - med))),
            "photos": len(w)}
    current.calibration["depth_at_bound"] = at_bound
    if any(x is not None for x in limbs):
        # Per sphere: [depth at l·v = 0, its standard error, depth per unit l·v, photos].
        current.calibration["limb_depth"] = limbs
        current.calibration["limb_plane"] = use_limb
    if floor_record is not None:
        current.calibration["floor_albedo"] = floor_record
    if any(failed):
        current.calibration["failed"] = failed
    if glossy_record is not None:
        current.calibration["glossy_by_matte_lights"] = glossy_record
    return current


def _estimate_or_reject(rad, sat, spheres: SpheresResult, pixels, params: LightsParams):
    """`estimate_light`; a diverging fit rejects that photo here as it does in `ffls lights`."""
    try:
        return estimate_light(rad, sat, spheres, pixels, params)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        return _rejected("", f"light estimation failed ({exc})")


class _LuminanceAt:
    """A photo's linear luminance read at pixel indices (``image[rows, cols]``) from its
    radiance (an array or `ffls.imaging.windows.PixelImage`), made only where read."""

    def __init__(self, radiance) -> None:
        self.radiance = radiance
        self.shape = tuple(radiance.shape[:2])

    def __getitem__(self, index) -> NDArray:
        return luminance(np.asarray(self.radiance[index], dtype=np.float64))


def glossy_centres_by_matte_lights(
    spheres: SpheresResult, photos: Sequence[tuple[NDArray, NDArray]], params: LightsParams,
    relative_rms: Sequence[float | None], stage_origin: NDArray | None = None,
    stage_up: NDArray | None = None,
) -> tuple[SpheresResult, list[dict | None] | None]:
    """A mixed set's glossy centres fitted to their highlights under the lights its matte
    spheres measure (`ffls.lights.glossy_fit.fit_glossy_centre_to_lights`), and the stage
    frame rebuilt with them (`calibrated_stage`, the matte spheres' `relative_rms`).

    The matte spheres' lights come from them alone (`estimate_light` on the matte spheres):
    a glossy sphere at eq. (1)'s centre, 2–4 cm off, would pull them.

    Returns
    -------
    spheres : SpheresResult — `spheres` itself when there is nothing to do (no glossy sphere,
        fewer than two matte ones) or every fit refused.
    record : list or None — for ``calibration["glossy_by_matte_lights"]``: per sphere the
        fit's ``photos``, ``highlight_rms``, ``moved_px`` and ``refused``, None for a matte
        sphere; None when nothing was tried.
    """
    from ffls.lights.glossy_fit import fit_glossy_centre_to_lights

    kinds = sphere_kinds(spheres, params)
    matte = [k for k, kind in enumerate(kinds) if kind == "matte"]
    glossy = [k for k, kind in enumerate(kinds) if kind == "glossy"]
    if not glossy or len(matte) < 2 or len(photos) < 3:
        return spheres, None
    only_matte = replace(spheres, spheres=[spheres.spheres[k] for k in matte])
    pixels = fit_pixels(only_matte, params)
    entries = [_estimate_or_reject(rad, sat, only_matte, pixels, params) for rad, sat in photos]
    directions = np.array([e.direction_camera if e.ok else np.full(3, np.nan)
                           for e in entries], dtype=np.float64)
    positions = [None if not e.ok or e.position_camera is None
                 else np.asarray(e.position_camera, dtype=np.float64) for e in entries]
    images = [_LuminanceAt(rad) for rad, _ in photos]
    record: list[dict | None] = [None] * len(spheres.spheres)
    new = list(spheres.spheres)
    for k in glossy:
        sph = spheres.spheres[k]
        center, info = fit_glossy_centre_to_lights(images, sph.center, sph.radius, spheres.K,
                                                   spheres.distortion, directions, positions)
        record[k] = {key: info.get(key) for key in ("photos", "highlight_rms", "moved_px",
                                                    "refused")}
        if "refused" not in info:
            new[k] = replace(sph, center=np.asarray(center, dtype=np.float64))
    if all(r is None or r["refused"] is not None for r in record):
        return spheres, record
    return replace(spheres, spheres=new,
                   stage=calibrated_stage(new, relative_rms, stage_origin, stage_up)), record


def calibrated_stage(spheres: Sequence[Sphere], relative_rms: Sequence[float | None],
                     origin: NDArray | None, up: NDArray | None) -> StageFrame:
    """The stage frame of calibrated spheres: the plane's normal from `frame_centers`, each
    centre weighed by the inverse variance of its depth (`frame_weights`), the scene centre
    from the calibrated centres (a near light's direction is taken from it: silhouette depths
    moved it by millimetres, and the hand-held directions by 0.15°), unless ``[stage]`` gives
    `origin` or `up` (camera frame)."""
    centers = np.array([x.center for x in spheres])
    return stage_frame_of(spheres, centers.mean(axis=0) if origin is None else origin, up,
                          relative_rms)


def light_towards(entry, center: NDArray) -> NDArray | None:
    """Unit direction from `center` towards the light of a fitted photo (camera frame), or
    None for a rejected one."""
    if not entry.ok or entry.direction_camera is None:
        return None
    if entry.position_camera is not None:
        return normalize(np.asarray(entry.position_camera, dtype=np.float64) - center)
    return normalize(np.asarray(entry.direction_camera, dtype=np.float64))


# The floor's measured albedo replaces the shading's κ when one sphere's shading sees at least
# this share of it (`calibrate_spheres`).
HOLD_SHARE = 0.5


def floor_kappa(spheres: SpheresResult, photos: Sequence[tuple[NDArray, NDArray]],
                entries: Sequence, params: LightsParams,
                pixels: Sequence[SpherePixels] | None = None, max_photos: int = 8
                ) -> tuple[float | None, dict | None]:
    """The floor's albedo measured on its own pixels (`ffls.lights.floor.floor_albedo`): the
    floor bounce's κ.

    Fitted to a sphere's shading alone, κ trades with the light's tilt towards the floor and
    takes in whatever light the model lacks on the sphere's lower half (floor albedo 0.3: κ
    0.333–0.349, every light 0.35–0.56° too high; held at the floor's 0.304, 0.480° at most).
    `calibrate_spheres` holds it there when the shading of one sphere at least sees
    `HOLD_SHARE` of it: a shading κ far below on every sphere means the bounce does not reach
    them (a cloth under them, a renderer without interreflections: held at 0.3 there, 3.7°
    off).  The floor ring around each sphere (`ring_pixels`, the pixels read with the
    spheres') measures it directly once the floor's plane is known and the lights'
    irradiance is absolute, i.e. the spheres' albedo is given (`LightsParams.floor_kappa`,
    set by `params_for_capture`): 0.297 there.

    The irradiance depends on κ in turn (the spheres' fits with κ = 0 put the bounce's light
    into the ambient and direct terms: the irradiance 3 % low, κ 0.355 for 0.30), so the
    floor is measured twice on up to `max_photos` of the photos — with their lights at the
    spheres' κ, then again at the κ found — and κ is the fixed point of the line through the
    two (0.299 there; a third pass moves it by 0.001).

    Under a light that stays from photo to photo (a room's, seen as the spheres' ambient term
    once the bounce is modelled) the floor's pixels would each need an offset, and a free
    offset takes in part of every photo's error as well; κ is then not measured here (None,
    ``steady_light`` true in the record) and the shading calibration fits it as before.

    Parameters
    ----------
    spheres : SpheresResult — with the floor's plane (``up_known``).
    photos : (radiance, saturated) pairs; entries : their light estimates (`estimate_light`)
        with `spheres`; pixels : the spheres' pixels those used.

    Returns
    -------
    (κ, record) — κ None when it cannot be measured (too few floor pixels, an unknown floor);
    record for ``calibration["floor_albedo"]``.
    """
    from ffls.conventions import pixels_to_rays
    from ffls.lights.floor import (
        MIN_PIXELS,
        floor_albedo,
        floor_lights,
        floor_points,
        ring_pixels,
    )

    if not spheres.up_known or not spheres.spheres:
        return None, None
    rows, cols = ring_pixels([s.circle_px for s in spheres.spheres], spheres.shape)
    lit = [j for j, e in enumerate(entries)
           if e.ok and e.irradiance is not None and np.isfinite(e.irradiance)
           and e.irradiance > 0]
    if len(rows) < MIN_PIXELS or len(lit) < 4:
        return None, None
    pick = [lit[i] for i in np.unique(np.linspace(0, len(lit) - 1, max_photos).astype(int))]
    up = spheres.stage.axes_camera[2]
    rays = pixels_to_rays(np.stack([cols, rows], axis=1).astype(np.float64), spheres.K,
                          spheres.distortion)
    circles = np.array([s.circle_px for s in spheres.spheres])
    owner = np.argmin((cols[:, None] - circles[None, :, 0]) ** 2
                      + (rows[:, None] - circles[None, :, 1]) ** 2, axis=1)
    feet = np.array([s.center - s.radius * up for s in spheres.spheres])[owner]
    points = floor_points(rays, feet, up)
    values = np.array([luminance(photos[j][0][rows, cols]) for j in pick], dtype=np.float64)
    usable = np.isfinite(values) & ~np.array([np.asarray(photos[j][1][rows, cols], dtype=bool)
                                              for j in pick])
    centers = np.array([s.center for s in spheres.spheres])
    radii = np.array([s.radius for s in spheres.spheres])

    def steady_light(lights: Sequence) -> bool:
        """A light that stays from photo to photo (a room's) shows on the spheres as their
        ambient term (once the bounce is in the fits: without it, the bounce's light goes
        there), and on the floor as an offset per pixel (`floor_albedo`)."""
        share = [abs(ps["ambient"]) / ps["scale"] for e in lights for ps in e.per_sphere
                 if ps.get("used") and ps.get("ambient") is not None and ps.get("scale")]
        return params.ambient and bool(share) and float(np.median(share)) > 0.01

    def measure(lights: Sequence) -> tuple[float, int]:
        L, E = floor_lights(points, [np.asarray(e.direction_camera) for e in lights],
                            [None if e.position_camera is None
                             else np.asarray(e.position_camera) for e in lights],
                            np.array([e.irradiance for e in lights]),
                            spheres.stage.origin_camera, params.emitter == "lambertian")
        # The spheres' own shadows on the floor are known: a floor point whose ray towards
        # the light passes within 1.1 radii of a centre (a penumbra's margin) is left out.
        to_c = centers[None, None] - points[None, :, None]                # (1, P, K, 3)
        along = np.einsum("jpkd,jpd->jpk", to_c, L)                        # (J, P, K)
        miss2 = np.sum(to_c**2, axis=-1) - along**2
        shadow = np.any((along > 0) & (miss2 < (1.1 * radii) ** 2), axis=-1)
        return floor_albedo(values, usable & ~shadow, E, np.einsum("jpk,k->jp", L, up),
                            offset=False)

    if pixels is None:
        pixels = fit_pixels(spheres, params)
    # The fixed point κ = g(κ), g the floor's albedo measured with the lights fitted at κ:
    # secant steps from the spheres' κ (two passes of the picked photos' fits at most).
    k_prev = float(np.mean([s.bounce for s in spheres.spheres]))
    g_prev, n = measure([entries[j] for j in pick])
    rho, k_next = g_prev, g_prev
    for _ in range(2):
        if not (np.isfinite(k_next) and n >= MIN_PIXELS) or abs(k_next - k_prev) < 2e-3:
            break
        k_next = float(np.clip(k_next, 0.0, params.max_bounce))
        again = replace(spheres, spheres=[replace(s, bounce=k_next) for s in spheres.spheres])
        redo = [estimate_light(photos[j][0], photos[j][1], again, pixels, params)
                for j in pick]
        if not all(e.ok and e.irradiance is not None and np.isfinite(e.irradiance)
                   for e in redo):
            break
        if steady_light(redo):
            # A light that stays from photo to photo (a room's), seen now that the bounce is
            # modelled: the floor's pixels would need an offset each, which takes in part of
            # every photo's error too (an analytic floor of 0.30 read 0.292 so, and the
            # room-light row of the generalisation grid went from 0.105° to 0.361° median).
            # The spheres' shading keeps κ there.
            return None, {"kappa": None, "pixels": int(n), "photos": len(pick),
                          "steady_light": True}
        g_next, n = measure(redo)
        rho = g_next
        # The line through (k_prev, g_prev) and (k_next, g_next) meets g = κ at:
        slope = (g_next - g_prev) / (k_next - k_prev)
        if not (np.isfinite(slope) and slope < 0.9):
            break
        k_prev, g_prev = k_next, g_next
        k_next = rho = (g_next - slope * k_next) / (1.0 - slope)
    record = {"kappa": None, "pixels": int(n), "photos": len(pick), "steady_light": False}
    if n < MIN_PIXELS or not np.isfinite(rho) or not 0.0 <= rho <= params.max_bounce:
        return None, record
    return float(rho), {**record, "kappa": float(rho)}


def sphere_thresholds(spheres: SpheresResult, photos: Sequence[tuple[NDArray, NDArray]],
                      params: LightsParams = LightsParams()) -> list[float | None]:
    """Each sphere's poor-fit threshold from its own fits in `photos` (`residual_thresholds`).

    Parameters
    ----------
    spheres : SpheresResult; photos : sequence of (radiance (H, W, 3), saturated (H, W)).

    Returns
    -------
    list of K float or None.
    """
    pixels = fit_pixels(spheres, params)
    up = spheres.stage.axes_camera[2]
    R = np.full((len(photos), len(spheres.spheres)), np.nan)
    kinds = sphere_kinds(spheres, params)
    for j, (rad, sat) in enumerate(photos):
        if rad.shape[:2] != tuple(spheres.shape):
            continue
        for k, (sph, sp) in enumerate(zip(spheres.spheres, pixels, strict=True)):
            if kinds[k] != "matte":
                continue
            kappa = sph.bounce if spheres.up_known else 0.0
            # Only the sphere's pixels: a 12-MP image read at a few thousand is zero elsewhere.
            f = fit_sphere_light(luminance(sp.read(rad)).astype(np.float64),
                                 np.asarray(sp.read(sat, any_of=True), dtype=bool), sp, up,
                                 params, k, kappa, sph.center, sph.radius)
            if f.ok and np.isfinite(f.relative_rms):
                R[j, k] = f.relative_rms
    return residual_thresholds(R, params)
