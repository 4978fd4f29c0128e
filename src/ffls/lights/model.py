"""The light of every photo from the shading of the diffuse spheres (paper section 5, figure 5).

**Per sphere** (the paper's steps), equation (2) — Iₚ = ρ I_L (Nₚ · L) — is solved by linear
least squares on the lit pixels for g = ρ I_L L, then refined by a model of what each pixel
really records:

    Iₚ = Σⱼ wⱼ max(0, Nⱼ · g) + a + κ max(0, g · up) Fₚ + κ ρ |g| Gₚ

with the sum over the sub-pixel rays j of the pixel footprint
(`ffls.lights.footprint.Footprint`), an optional constant a (ambient light, black level) and the
floor bounce: a floor of albedo κ lit by the same light sends radiance ∝ κ (g · up) onto the
sphere's lower half, Fₚ being the form factor of the lit floor seen from the pixel — (1 − N·up)/2
for the whole plane below (the sphere-to-plane form factor; Sillion & Puech, *Radiosity and
Global Illumination*, 1994) minus the ellipse of the sphere's own shadow (`bounce_factor`); Gₚ is
its second order, the light the sphere (albedo ρ) throws on the floor at its foot and gets back
(`second_bounce_factor`, held at the light and |g| of the linear start; 2.5 % of the scale on the
lower half under a low light on a floor of albedo 0.3).  The bounce's strength follows the light
(g · up) and κ is calibrated once per capture: free per photo it would trade places with a tilt
of L, which on the lit side it mimics exactly.

**All spheres of a photo** then share one light, fitted jointly to every sphere's pixels
(`ffls.lights.joint`: the near-light model, the neighbouring spheres' light, figure 5's
intersection of rays, and a two-sphere light's distance checked against the capture's).

**Calibration** (`calibrate_spheres`, once per capture): the silhouettes leave each centre a few
hundredths of a pixel off — at 20 px radius already 0.1–0.2° of light direction — so the centres
and κ are refined from the shading of a spread of photos, each sphere on its own with each
photo's light free (`refine_center`).

Spheres whose fit is poor (a shadow of the object, an occlusion, saturation) or whose ray
disagrees with the others are dropped; a photo with too few good spheres is rejected with the
reason, as is a photo that cannot be read.  A sphere kept with a residual well above the
others' in its photo weighs less in the joint fit (`ffls.lights.robust.sphere_weights`); one
whose own fit led nowhere is fitted again from the others' light when the photo would
otherwise have too few (`_started_again`).
Everything here is a pure function of arrays except
`prepare_spheres`, `estimate_photo_light` and `estimate_capture_lights`, which read photos
through `ffls.imaging.linear.load_radiance` and keep caches.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import angle_between_deg, normalize, pixels_to_rays
from ffls.display import luminance
from ffls.lights.bounce import BounceShapes, neighbour_light_shapes
from ffls.lights.footprint import footprint_from_name
from ffls.lights.glossy import glossy_highlights, sphere_kinds
from ffls.lights.joint import (
    JointFit,
    distance_plausible,
    fit_joint,
    mean_direction,
    pair_inverse_distance,
    rays_meet_significantly,
    triangulate,
)
from ffls.lights.lightsfile import (
    STATUS_OK,
    STATUS_REJECTED,
    LightEntry,
)
from ffls.lights.params import LightsParams
from ffls.lights.robust import direction_se, rms_limits, robust_fit, sphere_weights
from ffls.lights.sphere_pixels import SpherePixels
from ffls.lights.spheres import SpheresResult

FloatArray = NDArray[np.float64]

def fit_pixels(spheres: SpheresResult, params: LightsParams) -> list[SpherePixels]:
    """Each sphere's pixels as the light fits read them: `params`' footprint, rim cut
    (``min_cos_view``) and cap on a large sphere (``one_ray_pixels``) — one place, so that the
    screening, calibration and photos' fits read a sphere alike."""
    return spheres.pixels(footprint_from_name(params.footprint), params.min_cos_view,
                          params.one_ray_pixels, params.cell_samples)


# --------------------------------------------------------------------------------------------
# One sphere: equation (2), then the footprint model with ambient and floor bounce
# --------------------------------------------------------------------------------------------


@dataclass
class SphereFit:
    """The light as one sphere sees it (camera frame, distant-light model).

    Attributes
    ----------
    index : int — the sphere.
    ok : bool; reason : str or None — why it cannot be used.
    direction : (3,) float — unit vector towards the light, camera frame.
    scale : float — |g| = ρ E/π at the sphere (radiance units).
    ambient : float — the fitted constant a.
    rms : float — RMS residual (radiance units); relative_rms = rms / scale.
    pixels : int — pixels fitted; lit_pixels : int; saturated_pixels : int.
    weights : (M,) float or None — each pixel's final robust weight (0: an outlier, a
        saturated or unusable pixel); outlier_fraction : float — share of usable pixels at 0.
    direction_se : float — angular standard error of `direction` (radians).
    kind : ``"matte"`` or ``"glossy"``; origin : (3,) or None — where the ray towards the light
        starts (a glossy sphere's highlight point; None: the sphere centre).
    highlight_px : (2,) or None — a glossy sphere's highlight centre (u, v).
    led_nowhere : bool — the fit diverged, or ended at a light that leaves nothing lit: its
        start, not the sphere, is in doubt (`estimate_light` may start it again).
    """

    index: int
    ok: bool
    reason: str | None = None
    direction: FloatArray | None = None
    scale: float = 0.0
    ambient: float = 0.0
    rms: float = float("nan")
    relative_rms: float = float("nan")
    pixels: int = 0
    lit_pixels: int = 0
    saturated_pixels: int = 0
    weights: FloatArray | None = None
    outlier_fraction: float = 0.0
    direction_se: float = float("nan")
    kind: str = "matte"
    origin: FloatArray | None = None
    highlight_px: FloatArray | None = None
    led_nowhere: bool = False


def fit_sphere_light(
    values: NDArray,
    saturated: NDArray[np.bool_],
    sp: SpherePixels,
    up_camera: NDArray,
    params: LightsParams = LightsParams(),
    index: int = 0,
    bounce: float = 0.0,
    center: NDArray | None = None,
    radius: float | None = None,
    bounce_shapes: BounceShapes | None = None,
    start: NDArray | None = None,
) -> SphereFit:
    """Fit the light of one sphere: eq. (2), then the footprint model (module docstring).

    Parameters
    ----------
    values : (M,) float — linear luminance at the sphere's pixels (``sp.rows, sp.cols``).
    saturated : (M,) bool — clipped pixels (left out).
    sp : SpherePixels — the sphere's pixel geometry (camera frame).
    up_camera : (3,) float — the stage's up axis (z) in camera coordinates.
    bounce : float — the sphere's calibrated floor-bounce coefficient κ (kept fixed).
    center, radius : the sphere, camera frame — to leave its own shadow out of the bounce.
    bounce_shapes : BounceShapes, optional — the photo's bounce integrals, shared.
    start : (3,) float, optional — a unit direction towards the light (camera frame) to start
        the footprint model's fit from, instead of eq. (2)'s: the other spheres' light, for a
        sphere whose own start led nowhere (`estimate_light`).

    Returns
    -------
    SphereFit
    """
    y = np.asarray(values, dtype=np.float64)
    sat = np.asarray(saturated, dtype=bool)
    good = np.isfinite(y) & ~sat
    n_sat = int(np.count_nonzero(sat))
    fit = SphereFit(index=index, ok=False, pixels=int(good.sum()), saturated_pixels=n_sat)
    if good.sum() < params.min_lit_pixels:
        fit.reason = "too few usable pixels (saturated or outside the photo)"
        return fit
    peak = float(np.percentile(y[good], 99))
    if not peak > 0:
        fit.reason = "sphere is dark (shadowed or occluded)"
        return fit
    nbar = sp.mean_normals
    lit = good & (y > params.lit_fraction * peak)
    fit.lit_pixels = int(lit.sum())
    if fit.lit_pixels < params.min_lit_pixels:
        fit.reason = f"only {fit.lit_pixels} lit pixels (shadowed, occluded or saturated)"
        return fit
    # Paper eq. (2): linear least squares on the lit pixels (plus a constant, see `ambient`).
    A = nbar[lit]
    if params.ambient:
        A = np.concatenate([A, np.ones((fit.lit_pixels, 1))], axis=1)
    sol, *_ = np.linalg.lstsq(A, y[lit], rcond=None)
    if start is not None:
        # The scale (and constant) under the given light, by linear least squares.
        d = normalize(np.asarray(start, dtype=np.float64))
        B = np.maximum(nbar[lit] @ d, 0.0)[:, None]
        if params.ambient:
            B = np.concatenate([B, np.ones((fit.lit_pixels, 1))], axis=1)
        at, *_ = np.linalg.lstsq(B, y[lit], rcond=None)
        sol = np.concatenate([max(float(at[0]), 1e-12) * d, at[1:]])
    g0 = sol[:3]
    if not np.linalg.norm(g0) > 0:
        fit.reason = "no shading gradient on the sphere"
        return fit
    if params.paper:
        return _paper_fit(fit, y, good, nbar, g0, params)
    up = np.asarray(up_camera, dtype=np.float64)
    kappa = float(bounce) if params.bounce else 0.0
    shadow_light = g0 / np.linalg.norm(g0) if kappa and params.bounce_shadow else None
    shapes = bounce_shapes if bounce_shapes is not None else BounceShapes(tol_deg=0.0)
    Fg = shapes.get(sp, up, center, radius, shadow_light)[good]
    k2 = kappa * params.sphere_albedo if (kappa and params.second_bounce
                                          and center is not None and radius) else 0.0
    # The second order as a fixed offset, at the linear start's light: it is a few per cent of
    # the scale, and free to grow with |g| it let a shadowed sphere's fit turn the light
    # behind it and explain the shading by the bounce alone.
    second = (k2 * float(np.linalg.norm(g0))
              * shapes.second(sp, up, g0 / np.linalg.norm(g0))[good]
              if k2 else 0.0)
    normals = sp.normals[good]
    w = sp.weights
    yg = y[good]
    use_a = params.ambient
    n_sub = len(w)
    rays_n = normals.reshape(-1, 3)  # (M·S, 3): one matrix product a call

    def residual(x: FloatArray) -> FloatArray:
        g = x[:3]
        a = x[3] if use_a else 0.0
        lit_sub = np.maximum(rays_n @ g, 0.0)
        direct = lit_sub if n_sub == 1 else lit_sub.reshape(-1, n_sub) @ w
        return direct + a + kappa * max(float(g @ up), 0.0) * Fg + second - yg

    def jacobian(x: FloatArray) -> FloatArray:
        g = x[:3]
        on_n = rays_n * (rays_n @ g > 0)[:, None]
        Jg = on_n if n_sub == 1 else np.einsum("msk,s->mk", on_n.reshape(-1, n_sub, 3), w)
        if kappa and float(g @ up) > 0:
            Jg = Jg + kappa * Fg[:, None] * up[None]
        if use_a:
            return np.concatenate([Jg, np.ones((len(yg), 1))], axis=1)
        return Jg

    x0 = np.concatenate([g0, sol[3:4]]) if use_a else g0
    nbar_good = nbar[good]
    view_good = -normalize(np.einsum("msk,s->mk", sp.points[good], w))

    def unit(x: FloatArray) -> FloatArray:
        return x[:3] / max(float(np.linalg.norm(x[:3])), 1e-300)

    def half_cos(x: FloatArray) -> FloatArray:
        return np.einsum("mk,mk->m", nbar_good, normalize(view_good + unit(x)[None]))

    x, inlier = robust_fit(residual, jacobian, x0, params, lambda x: nbar_good @ unit(x),
                            half_cos)
    if x is None:
        fit.reason = "the fit diverged (no finite solution)"
        fit.led_nowhere = True
        return fit
    g = x[:3]
    s = float(np.linalg.norm(g))
    if not (np.isfinite(s) and s > 0):
        fit.reason = "fit failed"
        return fit
    r = residual(x)
    fit.direction = g / s
    fit.scale = s
    fit.ambient = float(x[3]) if use_a else 0.0
    # The RMS over every usable pixel, outliers included: a shadow or an occluder shows in it,
    # and `estimate_light` compares it with the capture's own distribution.  Light the sphere
    # reflects (a highlight: brighter than the model beyond the cut-off, r = model − photo
    # < 0) is left out of it.
    keep = (inlier > 0) | (r > 0)
    fit.rms = float(np.sqrt(np.mean(r[keep] ** 2))) if keep.any() else float("nan")
    fit.relative_rms = fit.rms / s
    fit.weights = np.zeros(len(y))
    fit.weights[np.nonzero(good)[0]] = inlier
    fit.outlier_fraction = float(np.mean(inlier <= 0))
    fit.direction_se = direction_se(jacobian(x), r, inlier, g)
    lit_now = int(np.count_nonzero((nbar[good] @ fit.direction > 0.05) & (inlier > 0)))
    fit.lit_pixels = lit_now
    if lit_now < params.min_lit_pixels:
        fit.reason = f"only {lit_now} lit pixels (light nearly behind the sphere)"
        fit.led_nowhere = True
        return fit
    fit.ok = True
    return fit


def _paper_fit(fit: SphereFit, y: FloatArray, good: NDArray, nbar: FloatArray, g: FloatArray,
               params: LightsParams, margin: float = 0.1) -> SphereFit:
    """The paper's own recipe (§5, eq. 2): linear least squares Iₚ = Nₚ · g over the lit
    pixels, dropping those with Nₚ · L ≤ margin and refitting (a benchmark baseline)."""
    for _ in range(3):
        use = good & (nbar @ normalize(g) > margin) & (y > 0)
        if use.sum() < params.min_lit_pixels:
            fit.reason = f"only {int(use.sum())} lit pixels"
            return fit
        g, *_ = np.linalg.lstsq(nbar[use], y[use], rcond=None)
    s = float(np.linalg.norm(g))
    r = nbar[use] @ g - y[use]
    fit.direction, fit.scale, fit.lit_pixels = g / s, s, int(use.sum())
    fit.rms = float(np.sqrt(np.mean(r**2)))
    fit.relative_rms = fit.rms / s
    fit.ok = True
    return fit


# --------------------------------------------------------------------------------------------
# One photo
# --------------------------------------------------------------------------------------------


def estimate_light(
    radiance: NDArray,
    saturated: NDArray[np.bool_],
    spheres: SpheresResult,
    pixels: Sequence[SpherePixels],
    params: LightsParams = LightsParams(),
    image: str = "",
    at_pixels: tuple[Sequence[NDArray], Sequence[NDArray]] | None = None,
    read_luminance: Callable[[Sequence[Sequence[float]]], NDArray] | None = None,
) -> LightEntry:
    """The light of one photo from its linear radiance (no file access).

    Parameters
    ----------
    radiance : (H, W, 3) float — linear; saturated : (H, W) bool.
    spheres : SpheresResult — geometry and stage frame; pixels : its `SpheresResult.pixels`.
    image : str — the photo's name for the entry.
    at_pixels : (values, saturated), optional — instead of `radiance` and `saturated` (then
        None): per sphere, the linear luminance (Mₖ,) and clipping (Mₖ,) at ``pixels[k]``'s
        pixels, as read from the photo (`ffls.lights.driver.estimate_photo_light`: no
        full-size image is made).  Matte spheres only.
    read_luminance : callable, optional — given windows (r0, r1, c0, c1), the photo's linear
        luminance (H, W) with them read (`ffls.imaging.windows.RadianceWindows`): the glossy
        spheres' shadows on the floor lie outside a windowed `radiance`.  Default: the
        luminance of `radiance` as given.

    Returns
    -------
    LightEntry — ``status`` ``"ok"`` with the direction (stage frame), or ``"rejected"`` with
    the reason.
    """
    stage = spheres.stage
    K = len(spheres.spheres)
    min_spheres = params.min_spheres or min(2, K)
    up = stage.axes_camera[2]
    kinds = sphere_kinds(spheres, params)
    if at_pixels is not None:
        if "glossy" in kinds:
            raise ValueError("a glossy sphere's highlight needs the photo's whole discs")
        rad = sat = None
        values = [np.asarray(v, dtype=np.float64) for v in at_pixels[0]]
        sats = [np.asarray(q, dtype=bool) for q in at_pixels[1]]
    else:
        # Array-likes with a shape (`ffls.imaging.windows.PixelImage`: a photo known at its
        # spheres' pixels) are read as they are, at the pixels the fits need.
        rad = radiance if hasattr(radiance, "ndim") else np.asarray(radiance)
        if rad.ndim != 3 or rad.shape[:2] != tuple(spheres.shape):
            return size_mismatch(image, rad.shape[:2], spheres)
        sat = (saturated if getattr(saturated, "dtype", None) == np.bool_
               else np.asarray(saturated, dtype=bool))
        # Only the spheres' pixels: a 12-megapixel photo read in windows is zero elsewhere.
        values = [luminance(sp.read(rad)).astype(np.float64) for sp in pixels]
        sats = [sp.read(sat, any_of=True) for sp in pixels]
    kappa = np.array([s.bounce if spheres.up_known else 0.0 for s in spheres.spheres])
    shapes = BounceShapes()  # the bounce integrals of this photo, shared by its fits
    fits = [fit_sphere_light(v, s, sp, up, params, k, kappa[k], sph.center, sph.radius,
                             bounce_shapes=shapes)
            for k, (v, s, sp, sph) in enumerate(zip(values, sats, pixels, spheres.spheres,
                                                    strict=True))]
    if "glossy" in kinds:
        lum_full = np.nan_to_num(luminance(rad))
        fits = _glossy_fits(lum_full, sat, spheres, fits, kinds, params)
        if read_luminance is None:
            def read_luminance(windows: Sequence[Sequence[float]]) -> NDArray:
                return lum_full
    centers = np.array([s.center for s in spheres.spheres])
    radii = np.array([s.radius for s in spheres.spheres])
    # Where each sphere's ray towards the light starts: a glossy sphere's highlight point.
    origins = np.array([f.origin if f.origin is not None else c
                        for f, c in zip(fits, centers, strict=True)])
    any_glossy = "glossy" in kinds
    O = stage.origin_camera
    total_sat = int(sum(f.saturated_pixels for f in fits))
    # Poor fits: a shadow edge or an occluder leaves structure the model cannot explain.
    ok = [f.ok for f in fits]
    rel = np.array([f.relative_rms if f.ok else np.nan for f in fits])
    limits, measured = rms_limits(spheres, params)
    for f in fits:
        if not f.ok:
            continue
        others = rel[[i for i in range(K) if ok[i] and i != f.index]]
        if _poor_fit(f.relative_rms, limits[f.index], measured[f.index], others):
            f.ok = False
            f.reason = (f"poor fit (RMS {100 * f.relative_rms:.1f} % of its scale, above the "
                        f"{100 * limits[f.index]:.1f} % this sphere reaches in this capture: "
                        "shadowed or occluded?)")
    # Figure 5: triangulate, dropping the sphere whose ray disagrees most, one at a time.
    disagreement = np.full(K, np.nan)
    while True:
        idx = [f.index for f in fits if f.ok]
        if len(idx) < min_spheres or not idx:
            break
        D = np.array([fits[i].direction for i in idx])
        wts = _ray_weights(fits, idx, any_glossy)
        X = triangulate(origins[idx], D, wts) if params.near else None
        if X is None:
            consensus = np.repeat(mean_direction(D, wts)[None], len(idx), axis=0)
        else:
            consensus = normalize(X[None] - origins[idx])
        dis = angle_between_deg(D, consensus)
        disagreement[idx] = dis
        worst = int(np.argmax(dis))
        if len(idx) <= 2 or dis[worst] <= params.max_disagreement_deg:
            if len(idx) == 2 and dis[worst] > params.max_disagreement_deg:
                # Two spheres that disagree: nothing says which one is right.
                for i in idx:
                    fits[i].ok = False
                    fits[i].reason = (f"disagrees with the other sphere by "
                                      f"{2 * dis[worst]:.1f}°")
            break
        f = fits[idx[worst]]
        f.ok = False
        f.reason = (f"its light direction disagrees with the other spheres by {dis[worst]:.1f}° "
                    "(shadowed or occluded?)")
    idx = [f.index for f in fits if f.ok]
    if idx and len(idx) < min_spheres and not any_glossy:
        # Only to save the photo: a sphere whose own start led nowhere has a thin crescent,
        # and fitted again it is the least sure of them (on the generalisation grid at 24
        # photos, taken in every photo, it raised three rows' worst errors by 0.02–0.04°).
        for k, dis in _started_again(fits, idx, values, sats, pixels, spheres, up, params,
                                     kappa, shapes, limits, measured, rel).items():
            disagreement[k] = dis
        idx = [f.index for f in fits if f.ok]
    if len(idx) < min_spheres:
        problems = "; ".join(f"sphere {f.index}: {f.reason}" for f in fits if not f.ok)
        return _rejected(image, f"only {len(idx)} of {K} spheres usable (need {min_spheres}): "
                         f"{problems}", per_sphere=_per_sphere(fits, stage, disagreement),
                         saturated=total_sat)
    if any_glossy:
        entry = _glossy_entry(image, stage, fits, idx, origins, centers, params, disagreement,
                              total_sat, values, sats, pixels, up, kappa, radii)
        if (params.glossy_shadows is not False and all(fits[i].kind == "glossy" for i in idx)
                and K >= 3 and np.allclose(radii, radii[0])):
            entry = _with_shadow_light(entry, stage, fits, idx, origins, spheres, params,
                                       read_luminance)
        return entry
    D = np.array([fits[i].direction for i in idx])
    wts = np.array([fits[i].lit_pixels for i in idx], dtype=np.float64)
    X = triangulate(centers[idx], D, wts) if params.near and len(idx) >= 2 else None
    if X is None:
        d0, w0 = mean_direction(D, wts), 0.0
    else:
        d0 = normalize(X - O)
        w0 = 1.0 / float(np.linalg.norm(X - O))
    s0 = np.array([fits[i].scale for i in idx])
    if params.paper:
        # Figure 5 as the paper does it: the intersection of the spheres' rays, or their mean.
        return _entry(image, stage, d0, X, s0, params, fits, disagreement, centers, idx,
                      total_sat, None)

    def sub(seq: Sequence) -> list:
        return [seq[i] for i in idx]

    fit_distance = params.near and len(idx) >= 2
    wts_px = sub([f.weights for f in fits]) if params.robust else None
    # A sphere whose own fit is clearly worse than the others' in this photo (a shadow across
    # its crescent) weighs less in the joint fit (`sphere_weights`).
    weight_k = sphere_weights(np.array([fits[i].relative_rms for i in idx]),
                              params.sphere_weight_ratio)
    if np.any(weight_k < 1.0):
        wts_px = [(np.ones(len(values[i])) if wp is None else np.asarray(wp, np.float64)) * wk
                  for wp, wk, i in zip(wts_px or [None] * len(idx), weight_k, idx, strict=True)]
    # The light the spheres throw on each other, and their shadows on each other (none on most
    # stages: they stand apart).
    neighbour, shadowed = neighbour_light_shapes(pixels, centers, radii, O, d0, w0,
                                                 params.neighbour_gain * params.sphere_albedo)
    neighbour = sub(neighbour)
    sats = _with_shadows(sats, shadowed)

    def fit(d: FloatArray, w: float, scales: FloatArray, free_distance: bool,
            held: float = 0.0) -> JointFit:
        """The spheres' joint light from (d, w, scales); `held`: the inverse distance kept
        when the distance is not free."""
        return fit_joint(sub(values), sub(sats), sub(pixels), centers[idx], O, up, d, w, scales,
                         params, kappa[idx], fit_distance=free_distance, weights=wts_px,
                         bounce_shapes=shapes, held_inverse_distance=held,
                         neighbour_light=neighbour)

    joint = fit(d0, w0, s0, fit_distance)
    stage_radius = float(np.max(np.linalg.norm(centers - O, axis=1)))
    if fit_distance and not (joint.inverse_distance > params.near_significance
                             * joint.inverse_distance_se
                             and joint.inverse_distance * params.far_factor * stage_radius > 1):
        joint = fit(joint.direction, 0.0, joint.scales, False)
    if fit_distance and len(idx) == 2 and params.capture_inverse_distance is not None:
        w_c, spread = params.capture_inverse_distance
        if not distance_plausible(joint, w_c, spread, params.near_significance):
            held = fit(joint.direction, w_c, joint.scales, False, w_c)
            X = O + held.direction / w_c
            dis = angle_between_deg(D, normalize(X[None] - centers[idx]))
            disagreement[idx] = dis
            if float(np.max(dis)) > params.max_disagreement_deg:
                placed = (f"{1 / joint.inverse_distance:.3g} from the scene centre"
                          if joint.inverse_distance > 0 else "at infinity")
                for i in idx:
                    fits[i].ok = False
                    fits[i].reason = (f"the two spheres place the light {placed} (this "
                                      f"capture's lights: {1 / w_c:.3g}); there they "
                                      f"disagree by {float(np.sum(dis)):.1f}° (shadowed or "
                                      "occluded?)")
                return _rejected(image, f"only 0 of {K} spheres usable (need {min_spheres}): "
                                 + "; ".join(f"sphere {f.index}: {f.reason}"
                                             for f in fits if not f.ok),
                                 per_sphere=_per_sphere(fits, stage, disagreement),
                                 saturated=total_sat)
            joint = held
        else:
            w_pair = pair_inverse_distance(joint, centers[idx], w_c, spread,
                                           params.pair_direction_error_deg)
            joint = fit(joint.direction, w_pair, joint.scales, False, w_pair)
    position = None
    if joint.inverse_distance > 0:
        position = O + joint.direction / joint.inverse_distance
    entry = _entry(image, stage, joint.direction, position, joint.scales, params, fits,
                   disagreement, centers, idx, total_sat, joint.relative_rms)
    for i, wk in zip(idx, weight_k, strict=True):
        entry.per_sphere[i]["joint_weight"] = float(wk)
    return entry


def _started_again(fits: list[SphereFit], idx: list[int], values, sats, pixels,
                   spheres: SpheresResult, up: FloatArray, params: LightsParams,
                   kappa: FloatArray, shapes: BounceShapes, limits: FloatArray,
                   measured: Sequence[bool], rel: FloatArray) -> dict[int, float]:
    """Fit again, started at the other spheres' light, each sphere whose own fit led nowhere
    (no lit pixel left at the light it found, or no finite solution); keep the new fit when
    it passes the tests the first ones passed: its residual (`rms_limits`) and its
    agreement with the others.  `estimate_light` asks for it when the photo has too few
    spheres without them.

    Eq. (2)'s linear start reads every pixel above a share of the peak as lit; on a thin
    crescent under a light near the horizon, the floor's light on the lower half and the
    render's noise make that start point below the horizon, where the robust fit finds a
    minimum with nothing lit (the generalisation grid's "3 spheres" stage, 24 photos: a
    photo rejected with one sphere left, accepted 0.35° off with two).

    Returns the spheres taken so, each with its angle from the others' light (degrees).
    """
    lost = [f for f in fits if f.kind == "matte" and not f.ok and f.led_nowhere]
    taken: dict[int, float] = {}
    if not lost:
        return taken
    D = np.array([fits[i].direction for i in idx])
    consensus = mean_direction(D, np.array([fits[i].lit_pixels for i in idx], np.float64))
    for f in lost:
        k = f.index
        sph = spheres.spheres[k]
        again = fit_sphere_light(values[k], sats[k], pixels[k], up, params, k, kappa[k],
                                 sph.center, sph.radius, bounce_shapes=shapes,
                                 start=consensus)
        if not again.ok:
            continue
        if _poor_fit(again.relative_rms, limits[k], measured[k], rel[idx]):
            continue
        dis = float(angle_between_deg(again.direction, consensus))
        if dis > params.max_disagreement_deg:
            continue
        fits[k] = again
        rel[k] = again.relative_rms
        taken[k] = dis
    return taken


def _poor_fit(relative_rms: float, limit: float, measured: bool, others: NDArray) -> bool:
    """Whether a sphere's fit is poor: its RMS above its limit (`rms_limits`) and, when that
    limit is the fixed share, also above three times the other spheres' median RMS in the
    photo (`others`); a threshold measured on this sphere over the capture already knows
    its usual residual."""
    ref = 0.0 if measured or not len(others) else float(np.median(others))
    return relative_rms > limit and relative_rms > 3 * ref


def _with_shadows(saturated: Sequence[NDArray], shadowed: Sequence[NDArray | None]
                  ) -> list[NDArray]:
    """Per sphere, its unusable pixels with those a neighbour shadows added: the fits leave
    both out alike."""
    return [q if h is None else q | h for q, h in zip(saturated, shadowed, strict=True)]


def _glossy_fits(lum: NDArray, sat: NDArray, spheres: SpheresResult, fits: list[SphereFit],
                 kinds: Sequence[str], params: LightsParams) -> list[SphereFit]:
    """The glossy spheres' fits replaced by their highlights' directions (`ffls.lights.glossy`):
    the reflected direction, its standard error, the highlight point as the ray's origin, no
    scale (no irradiance) — or ``ok=False`` with the reason."""
    out = list(fits)
    for k, (h, n) in glossy_highlights(lum, sat, spheres, fits, kinds, params).items():
        f = SphereFit(index=k, ok=False, kind="glossy", pixels=n,
                      saturated_pixels=fits[k].saturated_pixels)
        if h is None:
            f.reason = "no highlight on the glossy sphere (light behind it or out of view)"
        elif not np.all(np.isfinite(h.direction)):
            f.reason = "the highlight's reflection is not finite"
        else:
            f.ok, f.direction, f.direction_se = True, h.direction, h.sigma_rad
            f.origin, f.highlight_px, f.lit_pixels = h.point, h.center_px, h.pixels
        out[k] = f
    return out


def _ray_weights(fits: Sequence[SphereFit], idx: Sequence[int], by_error: bool) -> FloatArray:
    """Weights of the spheres' rays in figure 5: their lit pixels (matte spheres only, as
    before) or, once a glossy sphere takes part, the inverse variance 1/σ² of each direction."""
    if not by_error:
        return np.array([fits[i].lit_pixels for i in idx], dtype=np.float64)
    se = np.array([fits[i].direction_se for i in idx], dtype=np.float64)
    se = np.where(np.isfinite(se) & (se > 0), se, np.nanmax(np.r_[se, 1e-3]))
    return 1.0 / np.maximum(se, 1e-6) ** 2


def _glossy_entry(image: str, stage, fits: list[SphereFit], idx: list[int], origins: FloatArray,
                  centers: FloatArray, params: LightsParams, disagreement: FloatArray,
                  total_sat: int, values, sats, pixels, up: FloatArray,
                  kappa: FloatArray, radii: FloatArray) -> LightEntry:
    """The photo's light when glossy spheres take part (issue 10).

    Matte spheres used give one direction by the joint fit (and the irradiance); every sphere
    used gives a ray — a matte sphere's from its centre, a glossy sphere's from its highlight
    point — and the rays combine by their uncertainty: weighted by 1/σ², their least-squares
    intersection when they meet (a near light, `triangulate`) and their weighted mean direction
    otherwise.  Glossy spheres alone give no irradiance (None: the relighting then weighs the
    photos equally, as the paper does).
    """
    O = stage.origin_camera
    matte = [i for i in idx if fits[i].kind == "matte"]
    D = np.array([fits[i].direction for i in idx])
    se = np.array([fits[i].direction_se for i in idx], dtype=np.float64)
    scales = None
    if matte:
        def sub(seq: Sequence) -> list:
            return [seq[i] for i in matte]

        Dm = np.array([fits[i].direction for i in matte])
        wm = np.array([fits[i].lit_pixels for i in matte], dtype=np.float64)
        s0 = np.array([fits[i].scale for i in matte])
        wpx = sub([f.weights for f in fits]) if params.robust else None
        Xm = triangulate(centers[matte], Dm, wm) if params.near and len(matte) >= 2 else None
        d0 = mean_direction(Dm, wm) if Xm is None else normalize(Xm - O)
        w0 = 0.0 if Xm is None else 1.0 / float(np.linalg.norm(Xm - O))
        near = params.near and len(matte) >= 2
        # The light of the matte spheres on each other (glossy ones send next to none).
        is_matte = np.array([f.kind == "matte" for f in fits])
        nb, shadowed = neighbour_light_shapes(
            [sp if m else None for sp, m in zip(pixels, is_matte, strict=True)], centers, radii,
            O, d0, w0, params.neighbour_gain * params.sphere_albedo, senders=is_matte)
        sats = _with_shadows(sats, shadowed)
        joint = fit_joint(sub(values), sub(sats), sub(pixels), centers[matte], O, up, d0, w0,
                          s0, params, kappa[matte], fit_distance=near, weights=wpx,
                          neighbour_light=sub(nb))
        stage_radius = float(np.max(np.linalg.norm(centers - O, axis=1)))
        if near and not (joint.inverse_distance > params.near_significance
                         * joint.inverse_distance_se
                         and joint.inverse_distance * params.far_factor * stage_radius > 1):
            joint = fit_joint(sub(values), sub(sats), sub(pixels), centers[matte], O, up,
                              joint.direction, 0.0, joint.scales, params, kappa[matte],
                              fit_distance=False, weights=wpx, neighbour_light=sub(nb))
        scales = joint.scales
        X_joint = (None if joint.inverse_distance <= 0
                   else O + joint.direction / joint.inverse_distance)
        # The joint fit replaces each matte ray's direction; its error is that of all of them.
        m_se = np.array([fits[i].direction_se for i in matte])
        m_se = m_se[np.isfinite(m_se) & (m_se > 0)]
        joint_se = float(1.0 / np.sqrt(np.sum(1.0 / m_se**2))) if len(m_se) else 1e-3
        for j, i in enumerate(idx):
            if fits[i].kind == "matte":
                D[j] = (joint.direction if X_joint is None
                        else normalize(X_joint - origins[i]))
                se[j] = joint_se * np.sqrt(len(matte))
    se = np.where(np.isfinite(se) & (se > 0), se, 1e-3)
    wts = 1.0 / se**2
    position = None
    if params.near and len(idx) >= 2:
        X = triangulate(origins[idx], D, wts)
        if X is not None:
            stage_radius = float(np.max(np.linalg.norm(centers - O, axis=1)))
            parallax = float(np.max(angle_between_deg(D, mean_direction(D, wts))))
            spread = float(np.degrees(np.sqrt(np.mean(se**2))))
            if (np.linalg.norm(X - O) < params.far_factor * stage_radius
                    and (params.near_known or parallax > params.near_significance * spread
                         or rays_meet_significantly(origins[idx], D, wts, X,
                                                    params.near_significance))):
                position = X
    d = normalize(position - O) if position is not None else mean_direction(D, wts)
    entry = _entry(image, stage, d, position, scales, params, fits, disagreement, centers,
                   matte, total_sat, None)
    for i in idx:
        seen = d if position is None else normalize(position - origins[i])
        entry.per_sphere[i]["disagreement_deg"] = float(angle_between_deg(fits[i].direction,
                                                                          seen))
    entry.extra["spheres_used"] = len(idx)
    return entry


def _with_shadow_light(entry: LightEntry, stage, fits: Sequence[SphereFit], idx: Sequence[int],
                       origins: FloatArray, spheres: SpheresResult, params: LightsParams,
                       read_luminance: Callable[[Sequence[Sequence[float]]], NDArray]
                       ) -> LightEntry:
    """The glossy-only photo's light refitted to its highlights *and* its spheres' shadows
    (`ffls.lights.glossy_fit.fit_photo_light`), the centres held; the entry's ``shadow_fit``
    says what the shadows gave, and why not when the highlights' light stands."""
    from ffls.lights.glossy_fit import fit_photo_light

    centers = np.array([s.center for s in spheres.spheres])
    O = stage.origin_camera
    d0 = np.asarray(entry.direction_camera, dtype=np.float64)
    p0 = None if entry.position_camera is None else np.asarray(entry.position_camera,
                                                                dtype=np.float64)
    rays = pixels_to_rays(np.array([fits[i].highlight_px for i in idx], dtype=np.float64),
                          spheres.K, spheres.distortion)
    # The errors the capture's centres' fit measured, when it did (`glossy_highlight_px`).
    scale = (1.0 if params.glossy_highlight_px is None
             else params.glossy_highlight_px / params.glossy_center_px)
    highlights = [(i, r, scale * float(fits[i].direction_se))
                  for i, r in zip(idx, rays, strict=True)]
    got = fit_photo_light(read_luminance, centers, float(spheres.spheres[0].radius), spheres.K,
                          spheres.distortion, highlights, d0, p0,
                          near=params.near and params.near_known,
                          shadow_sigma_px=params.glossy_shadow_px,
                          source_spread=params.glossy_source_spread or 0.0)
    if got.position is not None and not params.near:
        got.refused = got.refused or "a near light, but the fits take every light as distant"
    if got.position is not None and (np.linalg.norm(got.position - O) > params.far_factor
                                     * float(np.max(np.linalg.norm(centers - O, axis=1)))):
        got.position = None  # as `_glossy_entry`: too far for its position to mean anything
    d = got.direction if got.position is None else normalize(got.position - O)
    record = {"used": got.refused is None, "shadow_points": got.shadow_points,
              "highlight_rms": got.highlight_rms, "shadow_rms_px": got.shadow_rms_px,
              "moved_deg": float(angle_between_deg(d, d0)), "refused": got.refused}
    entry.extra["shadow_fit"] = record
    if got.refused is not None:
        return entry
    entry.direction_camera, entry.position_camera = d, got.position
    entry.direction = normalize(stage.directions_to_stage(d))
    entry.extra["model"] = "distant" if got.position is None else "near"
    entry.extra["distance"] = (None if got.position is None
                               else float(np.linalg.norm(got.position - O)))
    for i in idx:
        seen = d if got.position is None else normalize(got.position - origins[i])
        entry.per_sphere[i]["disagreement_deg"] = float(angle_between_deg(fits[i].direction,
                                                                          seen))
    return entry


def _entry(image: str, stage, d_cam: FloatArray, position: FloatArray | None,
           scales: FloatArray | None, params: LightsParams, fits: Sequence[SphereFit],
           disagreement: FloatArray, centers: FloatArray, idx: Sequence[int], total_sat: int,
           rms: FloatArray | None) -> LightEntry:
    """The accepted photo's entry: direction (stage and camera), position, irradiance."""
    d_cam = normalize(d_cam)
    # Irradiance at the scene centre, normal incidence: sₖ = ρE/π for every sphere (None: only
    # glossy spheres saw the light, and a highlight's brightness is no measure of it).
    irradiance = (None if scales is None or len(scales) == 0
                  else float(np.pi * np.mean(scales) / params.sphere_albedo))
    for i in idx:
        seen = d_cam if position is None else normalize(position - centers[i])
        disagreement[i] = float(angle_between_deg(fits[i].direction, seen))
    per_sphere = _per_sphere(fits, stage, disagreement)
    if rms is not None:
        for j, i in enumerate(idx):
            per_sphere[i]["joint_relative_rms"] = float(rms[j])
            per_sphere[i]["joint_scale"] = float(scales[j])
    distance = None
    if position is not None:
        distance = float(np.linalg.norm(position - stage.origin_camera))
    return LightEntry(
        image=image, status=STATUS_OK, reason=None,
        direction=normalize(stage.directions_to_stage(d_cam)), direction_camera=d_cam,
        position_camera=position, irradiance=irradiance, per_sphere=per_sphere,
        extra={
            "model": "distant" if position is None else "near",
            "distance": distance,
            "spheres_used": len(idx),
            "rms_residual": None if rms is None else float(np.sqrt(np.mean(np.square(rms)))),
            "saturated_pixels": total_sat,
        },
    )


# --------------------------------------------------------------------------------------------
# Calibration: sphere centres and floor bounce from the shading of many photos
# --------------------------------------------------------------------------------------------


def _per_sphere(fits: Sequence[SphereFit], stage, disagreement: NDArray) -> list[dict[str, Any]]:
    out = []
    for f in fits:
        row: dict[str, Any] = {
            "sphere": f.index, "used": bool(f.ok), "reason": f.reason,
            "direction": None if f.direction is None
            else [float(x) for x in normalize(stage.directions_to_stage(f.direction))],
            "scale": float(f.scale), "ambient": float(f.ambient),
            "relative_rms": None if not np.isfinite(f.relative_rms) else float(f.relative_rms),
            "pixels": int(f.pixels), "lit_pixels": int(f.lit_pixels),
            "saturated_pixels": int(f.saturated_pixels),
            "disagreement_deg": None if not np.isfinite(disagreement[f.index])
            else float(disagreement[f.index]),
        }
        if f.kind != "matte":
            row["kind"] = f.kind
            row["highlight_px"] = (None if f.highlight_px is None
                                   else [float(x) for x in f.highlight_px])
        out.append(row)
    return out


def size_mismatch(image: str, shape: Sequence[int], spheres: SpheresResult) -> LightEntry:
    """The rejected entry of a photo of (H, W) `shape` that is not the spheres' size."""
    return _rejected(image, f"photo is {shape[1]}×{shape[0]} px but the spheres were found in "
                     f"{spheres.shape[1]}×{spheres.shape[0]} px photos")


def _rejected(image: str, reason: str, per_sphere: list | None = None,
              saturated: int | None = None) -> LightEntry:
    extra = {} if saturated is None else {"saturated_pixels": saturated}
    return LightEntry(image=image, status=STATUS_REJECTED, reason=reason,
                      per_sphere=per_sphere or [], extra=extra)


# --------------------------------------------------------------------------------------------
# A whole capture: parallel, cached, resumable
# --------------------------------------------------------------------------------------------


