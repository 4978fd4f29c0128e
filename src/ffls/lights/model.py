"""The light of every photo from the shading of the diffuse spheres (paper section 5, figure 5).

**Per sphere** (the paper's steps), equation (2) — Iₚ = ρ I_L (Nₚ · L) — is solved by linear
least squares on the lit pixels for g = ρ I_L L, then refined by a model of what each pixel
really records:

    Iₚ = Σⱼ wⱼ max(0, Nⱼ · g) + a + κ max(0, g · up) Fₚ + κ ρ |g| Gₚ

with the sum over the sub-pixel rays j of the pixel footprint (`ffls.lights.spheres.Footprint`), an
optional constant a (ambient light, black level) and the floor bounce: a floor of albedo κ lit
by the same light sends radiance ∝ κ (g · up) onto the sphere's lower half, Fₚ being the form
factor of the lit floor seen from the pixel — (1 − N·up)/2 for the whole plane below (the
sphere-to-plane form factor; Sillion & Puech, *Radiosity and Global Illumination*, 1994) minus
the ellipse of the sphere's own shadow (`bounce_factor`); Gₚ is its second order, the light the
sphere (albedo ρ) throws on the floor at its foot and gets back (`second_bounce_factor`, held at
the light and |g| of the linear start; 2.5 % of the scale on the lower half under a low light
on a floor of albedo 0.3).  The bounce's strength follows the light (g · up) and κ is
calibrated once per capture: free per photo it would trade places with a tilt of L, which on
the lit side it mimics exactly.

**All spheres of a photo** then share one light: its direction d from the scene centre O and its
inverse distance w ≥ 0 (w = 0: a light at infinity), fitted jointly to every sphere's pixels,

    Iₖₚ = sₖ [Σⱼ wⱼ max(0, Nⱼ·v) c(v)/|v|³ + κₖ bₖ Fₚ] + aₖ,   v = d + w (O − Pⱼ),

which is the near-light model I = σ max(0, N·(X − P))/|X − P|³ with X = O + d/w, rescaled so
that it stays finite and smooth down to w = 0; c(v) = d·v/|v| is the cosine falloff of a
Lambertian emitter aimed at the scene centre (the paper's 10 cm light; 1 for a bare bulb,
``emitter="isotropic"``).  The fit starts from the paper's figure 5: the least-squares
intersection of the per-sphere rays (Cₖ, dₖ), or their weighted mean direction when the rays
are near-parallel.  sₖ = ρE/π is the irradiance E the light gives at O (normal incidence) seen
through sphere k, so E = π mean(sₖ)/ρ corrects the hand-held light's changing distance (the
paper ignored it).

Spheres that stand close together (within `ffls.lights.bounce.NEIGHBOUR_REACH` radii) light
and shadow each other: the light a matte neighbour throws on a sphere, γ ρ Hₚ per unit of its
direct scale (`ffls.lights.bounce.neighbour_bounce_factor`, at the start light), is added to the
shape, and the pixels a neighbour hides from the light are left out; the gain γ is calibrated
once per capture (`LightsParams.neighbour_gain`: 1 on a real stage, 0 in a renderer without
interreflections).  A photo whose light rests on two
spheres alone, in a capture of near lights, is checked against the distance of the capture's
other lights (`LightsParams.capture_inverse_distance`): two rays always nearly meet, so two
spheres cannot vouch for the point they meet at; the nearer they stand across the light, the
more its distance is the capture's (`pair_inverse_distance`).

**Calibration** (`calibrate_spheres`, once per capture): the silhouettes leave each centre a few
hundredths of a pixel off — at 20 px radius already 0.1–0.2° of light direction — so the centres
and κ are refined from the shading of a spread of photos, each sphere on its own with each
photo's light free (`refine_center`).

Spheres whose fit is poor (a shadow of the object, an occlusion, saturation) or whose ray
disagrees with the others are dropped; a photo with too few good spheres is rejected with the
reason, as is a photo that cannot be read.  A sphere kept with a residual well above the
others' in its photo weighs less in the joint fit (`ffls.lights.robust.sphere_weights`).
Everything here is a pure function of arrays except `prepare_spheres`, `estimate_photo_light`
and `estimate_capture_lights`, which read photos through `ffls.imaging.linear.load_radiance`
and keep caches.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import angle_between_deg, normalize
from ffls.display import luminance
from ffls.lights.bounce import BounceShapes, _tangent_basis, neighbour_light_shapes
from ffls.lights.glossy import glossy_highlights, sphere_kinds
from ffls.lights.lightsfile import (
    STATUS_OK,
    STATUS_REJECTED,
    LightEntry,
)
from ffls.lights.lsq import levenberg_marquardt
from ffls.lights.robust import direction_se, rms_limits, robust_fit, sphere_weights
from ffls.lights.spheres import SpherePixels, SpheresResult, footprint_from_name

FloatArray = NDArray[np.float64]

# Bump when the estimates change for the same inputs (invalidates the per-photo cache).
# 2: photo_format; 3: robust fit, glossy spheres; 4: crescent re-read; 5: cell means;
# 6: a two-sphere near light checked against the capture's distance; neighbouring spheres;
# 7: a sphere that fits clearly worse than the others weighs less in the joint fit
LIGHTS_VERSION = 7


@dataclass(frozen=True)
class LightsParams:
    """Options of the light estimation (all part of the per-photo cache key).

    Attributes
    ----------
    footprint : str — pixel footprint of the sub-ray model: ``box4`` (4 × 4 rays over the
        pixel square), ``center`` (the paper's one ray per pixel) or ``gauss<σ>x<n>``.
    min_cos_view : float — pixels whose most grazing sub-ray sees the sphere at cos < this are
        left out (the rim, where a centre error moves normals most).
    lit_fraction : float — pixels above this fraction of a sphere's 99th percentile form the
        lit set of the paper's linear start (eq. 2).
    ambient : bool — fit a constant term per sphere (ambient light, black level).
    bounce : bool — model the floor bounce, with κ calibrated once per capture.
    max_bounce : float — upper bound of κ (a floor albedo).
    bounce_shadow : bool — leave the sphere's own shadow on the floor out of the bounce (False:
        a uniformly lit floor).
    second_bounce : bool — add the bounce's second order: the light the sphere throws on the
        floor at its foot and gets back, κ ρ (`ffls.lights.bounce.second_bounce_factor`).
    near : bool — fit the light's distance (False: every light is at infinity).
    near_significance : float — the fitted inverse distance must exceed this many standard
        errors, else the light is taken as distant (position null).
    far_factor : float — a light farther than this many times the spheres' distance from the
        scene centre is distant too (its position would mean nothing).
    emitter : str — a near light's emission: ``"lambertian"`` (a panel or diffuser aimed at the
        scene centre, as the paper's 10 cm light: intensity ∝ cos of the angle off its axis)
        or ``"isotropic"`` (a bare bulb).
    min_spheres : int or None — fewest good spheres for a photo to be accepted (default
        min(2, number of spheres)).
    min_lit_pixels : int — fewest lit, unsaturated pixels for a sphere to count.
    max_disagreement_deg : float — a sphere whose own direction is farther than this from
        where the others put the light is dropped (object shadow, occlusion).
    max_relative_rms : float — a sphere whose RMS residual exceeds this fraction of its scale
        (and three times the median of the others) is dropped.
    sphere_albedo : float — the spheres' diffuse reflectance ρ, for absolute irradiance.
    unlit_margin : float or None — None fits every pixel of a sphere; a number keeps only
        the pixels whose normal has N·L > −margin (the lit side and a band past the
        terminator) in the joint fit of all spheres.  The deep unlit side holds nothing but
        interreflections, and the object's there is not modelled at all: its lit face turned
        to a sphere's dark side under a low light put five spheres' worst photo 0.50° off
        (0.38° without them).  A real sphere's soft terminator reaches well past N·L = 0
        (DiLiGenT's ball: median 1.11° with 0.35, 1.16° with 0.2, 1.44° with 0.1), so the
        band is 0.35 (≈ 20° past the terminator); `docs/benchmarks.md` has the sweep.
    paper : bool — the paper's recipe instead (a baseline): eq. (2) per sphere by linear least
        squares on the lit pixels, then figure 5 (intersection of the rays, or their mean);
        no joint fit.  Combine with ``footprint="center"``, ``calibrate=False``.
    calibrate : bool — refine the sphere centres and κ from the shading of several photos.
    calibration_photos : int — how many photos (evenly spread) the calibration uses.
    calibration_rounds : int — alternations of light estimation and centre refinement (one
        suffices: the lights are free per sphere in the refinement).
    calibration_pixels : int — at most this many pixels per sphere in the refinement (a
        regular subset; the centre has three unknowns and needs no more).
    calibrate_depth : bool — refine the centres along the line of sight too (False: only
        across it, the depth stays that of the silhouette).
    robust : bool — fit each sphere by iteratively reweighted least squares with Tukey's
        biweight, so that a highlight, dust or a shadow edge drops out (False: plain least
        squares); robust_rounds : int — its re-weighting rounds.
    robust_c : float — the biweight's cut-off in robust standard deviations (4.685: 95 %
        efficiency on Gaussian noise).
    noise_floor : float — the robust scale never falls below this fraction of the sphere's
        scale (the residual an exact render leaves is model misfit, not an outlier).
    adaptive_k : float — a sphere is dropped as a poor fit when its relative RMS exceeds the
        capture's median for that sphere by more than this many robust deviations (1.4826
        MAD), see `residual_thresholds`; without a calibration the fixed `max_relative_rms`.
    min_lit_cos : float or None — leave out of the robust fit the pixels whose normal sees the
        light at cos ≤ this (None: keep the unlit side; on DiLiGenT's ball the lit side alone
        gave 1.7° median against 1.1°).
    highlight_cone_deg : float — leave out the normals within this angle of the half vector
        (0: none; the biweight already removes a highlight's peak).
    floor_kappa : bool — measure the floor's albedo on the floor's own pixels
        (`ffls.lights.calibration.floor_kappa`) and take it as the floor bounce's κ where
        the spheres' shading sees the bounce (at least half of it), instead of κ fitted to
        the shading, which trades with the light's tilt.  Needs the lights' irradiance in
        absolute units, so `params_for_capture` sets it when the spheres' albedo is given.
    calibration_max_rms : float — a sphere whose shading refinement leaves a larger median
        relative RMS keeps its silhouette centre (its shading is not the model's).
    kind : str — ``"matte"`` or ``"glossy"``: the kind of every sphere (``[spheres] kind``).
    kinds : tuple of (u, v, kind) or None — per circle hint (``[spheres] kinds`` with
        ``circles``); each sphere takes the kind of the hint nearest its circle.
    one_ray_pixels : int — at most this many pixels of a sphere large enough to be modelled
        one ray a pixel (`ffls.lights.spheres.sphere_pixels`, from 64 px radius): the fits' cost
        grows with it and their noise falls as its square root.  At 1000 a 12-MP shoot takes
        2.9–3.5 times its decoding read in colour, 1.8 times read by its JPEG luma
        (`jpeg_luma`).  Read one pixel each (``cell_samples = 1``), the issue's
        upscaled 12-MP recipe gave median 0.209° at 1000 and 0.133° at 6000 for about five
        times the fits' cost; read as cell means, 0.093° at 1000 (`docs/benchmarks.md`,
        12 MP, stops 6 and 8).
    glossy_center_px : float — the standard error (pixels) of a glossy sphere's highlight
        centre, which sets its weight against the matte spheres (`ffls.lights.glossy`).
    cell_samples : int — each of those thinned pixels is read as the mean of this many
        squared image samples over its lattice cell (1: the pixel alone), so that the fits
        see most of the photo's information at the cost of `one_ray_pixels` rays
        (`ffls.lights.spheres.sphere_pixels`).
    jpeg_luma : bool — read the photos of matte spheres by their JPEG luma alone when the
        capture allows it (`ffls.imaging.luma.check_luma`): five times faster to decode at
        12 MP, the same luminance for neutral spheres under a white light.
    luma_clip_code : float or None — set by `ffls.lights.driver.estimate_capture_lights`
        when the luma reading is used: luma codes at or above it are saturated (None: the
        photos are read in colour).
    capture_inverse_distance : (float, float) or None — set by
        `ffls.lights.driver.capture_light_model` for a capture of near lights: the median
        inverse distance (1/capture units) of the calibration photos' lights fitted with three
        spheres or more, and its robust spread (1.4826 MAD).  A photo whose light rests on two
        spheres alone — two rays always nearly meet, so they cannot vouch for each other — and
        lies farther from it than `near_significance` times the combined errors is fitted
        again at that distance, and rejected if its two spheres then disagree
        (`estimate_light`).  Otherwise its distance is the inverse-variance mean of its own
        and the capture's (`pair_inverse_distance`).
    pair_direction_error_deg : float — the error of one sphere's ray, in degrees, that a
        two-sphere light's distance is given beyond its fitted standard error
        (`pair_inverse_distance`): the shading's systematic errors (light from the object,
        the neighbour, the floor), which the pixels' noise does not show.
    sphere_weight_ratio : float or None — in a photo's joint fit, a sphere whose own fit's
        relative RMS exceeds this many times the photo's median over the spheres used weighs
        by the inverse square of the excess (`ffls.lights.robust.sphere_weights`); None: every
        sphere by its pixels alone.
    neighbour_gain : float — how much of the computed light between spheres standing close
        together (`ffls.lights.bounce.neighbour_bounce_factor`) the photos' fits add: 1 as
        computed; set by `ffls.lights.driver.capture_light_model` from the calibration, which
        fits it (0 for a renderer without interreflections).
    """

    footprint: str = "box4"
    min_cos_view: float = 0.2
    lit_fraction: float = 0.2
    ambient: bool = True
    bounce: bool = True
    max_bounce: float = 0.5
    bounce_shadow: bool = True
    second_bounce: bool = True
    near: bool = True
    near_significance: float = 4.0
    far_factor: float = 50.0
    emitter: str = "lambertian"
    min_spheres: int | None = None
    min_lit_pixels: int = 25
    max_disagreement_deg: float = 3.0
    max_relative_rms: float = 0.03
    sphere_albedo: float = 1.0
    unlit_margin: float | None = 0.35
    paper: bool = False
    calibrate: bool = True
    calibration_photos: int = 24
    calibration_rounds: int = 1
    calibration_pixels: int = 1200
    calibrate_depth: bool = True
    robust: bool = True
    robust_rounds: int = 4
    robust_c: float = 4.685
    noise_floor: float = 0.05
    adaptive_k: float = 5.0
    min_lit_cos: float | None = None
    highlight_cone_deg: float = 0.0
    glossy_center_px: float = 0.25
    one_ray_pixels: int = 1000
    cell_samples: int = 5
    calibration_max_rms: float = 0.02
    floor_kappa: bool = False
    kind: str = "matte"
    kinds: tuple[tuple[float, float, str], ...] | None = None
    jpeg_luma: bool = True
    luma_clip_code: float | None = None
    capture_inverse_distance: tuple[float, float] | None = None
    pair_direction_error_deg: float = 0.5
    sphere_weight_ratio: float | None = 2.0
    neighbour_gain: float = 1.0

    def key(self) -> str:
        """Digest of the parameters (with the code version) for cache keys."""
        blob = json.dumps({"v": LIGHTS_VERSION, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()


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
# Figure 5: combine the spheres
# --------------------------------------------------------------------------------------------


def triangulate(centers: NDArray, directions: NDArray, weights: NDArray | None = None,
                min_conditioning: float = 1e-4) -> FloatArray | None:
    """Least-squares intersection of the rays Cₖ + t dₖ (paper figure 5).

    Minimises Σ wₖ ‖(I − dₖdₖᵀ)(X − Cₖ)‖².  Returns None when the rays are near-parallel (the
    smallest eigenvalue of Σ wₖ (I − dₖdₖᵀ) below `min_conditioning` of the largest: a distant
    light) or when the point lies behind any sphere.

    Parameters
    ----------
    centers : (K, 3) float; directions : (K, 3) unit float; weights : (K,) float, optional.

    Returns
    -------
    (3,) float or None — the light position, same frame as the inputs.
    """
    C = np.asarray(centers, dtype=np.float64)
    D = normalize(directions)
    wts = np.ones(len(C)) if weights is None else np.asarray(weights, dtype=np.float64)
    if len(C) < 2:
        return None
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d, wk in zip(C, D, wts, strict=True):
        P = np.eye(3) - np.outer(d, d)
        A += wk * P
        b += wk * P @ c
    ev = np.linalg.eigvalsh(A)
    if ev[0] < min_conditioning * ev[-1]:
        return None
    X = np.linalg.solve(A, b)
    if np.any(np.einsum("kj,kj->k", X - C, D) <= 0):
        return None
    return X


def mean_direction(directions: NDArray, weights: NDArray | None = None) -> FloatArray:
    """Weighted mean of unit directions, renormalised (the distant-light combination)."""
    D = normalize(directions)
    wts = np.ones(len(D)) if weights is None else np.asarray(weights, dtype=np.float64)
    return normalize(np.sum(D * wts[:, None], axis=0))


@dataclass
class JointFit:
    """The light shared by all spheres (camera frame).

    Attributes
    ----------
    direction : (3,) unit — from the scene centre towards the light.
    inverse_distance : float — w = 1/|X − O| (0: at infinity).
    inverse_distance_se : float — its standard error (NaN when not fitted).
    scales, ambients : (K,) — sₖ (= ρE/π at O through sphere k) and aₖ.
    relative_rms : (K,) — per-sphere RMS residual / sₖ.
    """

    direction: FloatArray
    inverse_distance: float
    inverse_distance_se: float
    scales: FloatArray
    ambients: FloatArray
    relative_rms: FloatArray

    @property
    def near(self) -> bool:
        return self.inverse_distance > 0


def fit_joint(
    values: Sequence[NDArray],
    saturated: Sequence[NDArray],
    pixels: Sequence[SpherePixels],
    centers: NDArray,
    origin: NDArray,
    up_camera: NDArray,
    d0: NDArray,
    w0: float,
    s0: NDArray,
    params: LightsParams = LightsParams(),
    bounces: NDArray | None = None,
    fit_distance: bool = True,
    _pass: int = 0,
    weights: Sequence[NDArray | None] | None = None,
    bounce_shapes: BounceShapes | None = None,
    a0: NDArray | None = None,
    held_inverse_distance: float = 0.0,
    neighbour_light: Sequence[NDArray | None] | None = None,
) -> JointFit:
    """One light for all spheres: the near-light model of the module docstring.

    Iₖₚ = sₖ [Σⱼ wⱼ max(0, Nⱼ·v) c(v)/|v|³ + κₖ bₖ Fₚ] + aₖ with v = d + w (O − Pⱼ), where
    c(v) = d·v/|v| for a Lambertian emitter aimed at O (``params.emitter``, else 1) and
    bₖ = max(0, vₖ·up)/|vₖ|³ (vₖ at the sphere centre) scales the floor bounce Fₚ.

    Parameters
    ----------
    values, saturated, pixels : per sphere, as for `fit_sphere_light`.
    centers : (K, 3) sphere centres; origin : (3,) scene centre; up_camera : (3,) — camera frame.
    d0 : (3,) start direction; w0 : start inverse distance; s0 : (K,) start scales.
    bounces : (K,) calibrated κₖ (default 0).
    fit_distance : bool — False keeps w at `held_inverse_distance` (default 0: a light at
        infinity).
    neighbour_light : per sphere (Mₖ,) float or None, optional — the light the neighbouring
        spheres send each pixel, per unit of this sphere's direct scale
        (`neighbour_light_shapes`), added to the model's shape.
    weights : per sphere (M,) float or None — robust weights of the pixels (from each sphere's
        own fit, `SphereFit.weights`); pixels at 0 are left out, the others' residuals are
        scaled by √w (a weighted least-squares step of the same IRLS).
    bounce_shapes : BounceShapes, optional — the photo's bounce integrals, shared.
    a0 : (K,) start ambients (default 0).
    """
    shapes = bounce_shapes if bounce_shapes is not None else BounceShapes(tol_deg=0.0)

    K = len(pixels)
    up = np.asarray(up_camera, dtype=np.float64)
    O = np.asarray(origin, dtype=np.float64)
    d0 = normalize(d0)
    kappa = np.zeros(K) if bounces is None or not params.bounce else np.asarray(bounces, float)
    def selection(d_at: FloatArray, w_at: float) -> list[tuple[NDArray, Any, Any]]:
        """Per sphere, for a light (d_at, w_at): the pixels fitted, and the bounce's first
        and second order shapes over all its pixels (None: no bounce)."""
        out = []
        for k, (y, sat, sp) in enumerate(zip(values, saturated, pixels, strict=True)):
            good = np.isfinite(y) & ~np.asarray(sat, bool)
            wk = None if weights is None else weights[k]
            if wk is not None:
                good &= np.asarray(wk) > 0
            at_sphere = normalize(d_at + max(w_at, 0.0) * (O - centers[k]))
            if params.unlit_margin is not None:
                # Only the lit side (and a band past the terminator): the unlit side carries
                # nothing but the interreflections, which the bounce term models only roughly.
                good &= sp.mean_normals @ at_sphere > -params.unlit_margin
            F_all = G_all = None
            if kappa[k] > 0:
                # The bounce's shape depends on where the sphere's own shadow falls, so on the
                # light: taken at the start direction, and refitted once if the fit moved it.
                radius = float(np.linalg.norm(sp.points[0, 0] - centers[k]))
                F_all = shapes.get(sp, up, centers[k], radius,
                                   at_sphere if params.bounce_shadow else None)
                G_all = shapes.second(sp, up, at_sphere) if params.second_bounce else None
            out.append((good, F_all, G_all))
        return out

    chosen = selection(d0, w0)
    N_list, OP_list, y_list, F_list, G_list, k_list, sw_list = [], [], [], [], [], [], []
    H_list: list[NDArray] = []
    for k, ((good, F_all, G_all), y, sp) in enumerate(zip(chosen, values, pixels, strict=True)):
        wk = None if weights is None else weights[k]
        n_good = int(good.sum())
        N_list.append(sp.normals[good])
        OP_list.append(O[None, None] - sp.points[good])
        y_list.append(np.asarray(y, np.float64)[good])
        F_list.append(F_all[good] if F_all is not None else np.zeros(n_good))
        G_list.append(G_all[good] if G_all is not None else np.zeros(n_good))
        nb = None if neighbour_light is None else neighbour_light[k]
        H_list.append(np.asarray(nb, np.float64)[good] if nb is not None
                      else np.zeros(n_good))
        k_list.append(np.full(n_good, k))
        sw_list.append(np.ones(n_good) if wk is None
                       else np.sqrt(np.asarray(wk, np.float64)[good]))
    N = np.concatenate(N_list)
    OP = np.concatenate(OP_list)
    y = np.concatenate(y_list)
    F = np.concatenate(F_list)
    G = np.concatenate(G_list)
    H = np.concatenate(H_list)
    k2 = kappa * params.sphere_albedo  # (K,) the second order's κ ρ
    kid = np.concatenate(k_list)
    sw = np.concatenate(sw_list)
    C_off = O[None] - np.asarray(centers, float)
    rows = np.arange(len(y))
    wts = pixels[0].weights
    d0 = normalize(d0)
    e1, e2 = _tangent_basis(d0)
    use_a = params.ambient
    n_geo = 3 if fit_distance else 2
    held_w = 0.0 if fit_distance else float(held_inverse_distance)
    facing = params.emitter == "lambertian" and (fit_distance or held_w > 0)

    def split(x: FloatArray):
        w = x[2] if fit_distance else held_w
        s = x[n_geo:n_geo + K]
        a = x[n_geo + K:n_geo + 2 * K] if use_a else np.zeros(K)
        return x[0], x[1], w, s, a

    def direction(t1: float, t2: float) -> tuple[FloatArray, float]:
        raw = d0 + t1 * e1 + t2 * e2
        n = float(np.linalg.norm(raw))
        return raw / n, n

    # Sub-rays flattened and split by component: the model below is a few dozen operations on
    # (M·S,) arrays, evaluated a score of times per photo (at 12 MP, 20 000 rays and more).
    M_, S_ = N.shape[:2]
    Nc = [np.ascontiguousarray(N[..., i].reshape(-1)) for i in range(3)]
    OPc = [np.ascontiguousarray(OP[..., i].reshape(-1)) for i in range(3)]

    def per_pixel(values: FloatArray) -> FloatArray:
        """(M·S,) sub-ray values → (M,) footprint sums."""
        return values if S_ == 1 else values.reshape(M_, S_) @ wts

    def model(x: FloatArray, want_jac: bool):
        t1, t2, w, s, a = split(x)
        d, dn = direction(t1, t2)
        v = [d[i] + w * OPc[i] for i in range(3)]        # (M·S,) each
        vn2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        nv = Nc[0] * v[0] + Nc[1] * v[1] + Nc[2] * v[2]
        on = nv > 0
        nvp = np.maximum(nv, 0.0)
        if facing:
            # A Lambertian emitter aimed at the scene centre: its intensity towards P falls
            # as the cosine d·v/|v| (v ∝ X − P, d the emitter's axis).
            q = v[0] * d[0] + v[1] * d[1] + v[2] * d[2]
            inv4 = 1.0 / (vn2 * vn2)
            b_ = nvp * inv4
            direct = per_pixel(b_ * q)
        else:
            inv3 = 1.0 / (vn2 * np.sqrt(vn2))
            direct = per_pixel(nvp * inv3)               # (M,)
        vc = d[None] + w * C_off                         # (K, 3)
        vcn = np.linalg.norm(vc, axis=-1)
        vcu = vc @ up
        bu = kappa * np.maximum(vcu, 0.0) / vcn**3       # (K,)
        bg = k2 / vcn**3                                 # (K,) the second order's strength
        shape = direct + bu[kid] * F + bg[kid] * G + H
        pred = s[kid] * shape + a[kid]
        if not want_jac:
            return pred, None
        if facing:
            # d(max(0, N·v)(d·v)/|v|⁴)/dv = on (N q + (N·v) d)/|v|⁴ − 4 (N·v) q v/|v|⁶,
            # plus the explicit (N·v) v/|v|⁴ for d itself.
            a_ = np.where(on, q * inv4, 0.0)
            c_ = 4.0 * b_ * q / vn2
            dv = [a_ * Nc[i] + b_ * d[i] - c_ * v[i] for i in range(3)]
            g_v = np.stack([per_pixel(dv[i] + b_ * v[i]) for i in range(3)], axis=1)
        else:
            # d(max(0, N·v)/|v|³)/dv = on · (N/|v|³ − 3 (N·v) v/|v|⁵)
            coef = np.where(on, inv3, 0.0)
            coef2 = 3.0 * nvp * inv3 / vn2
            dv = [coef * Nc[i] - coef2 * v[i] for i in range(3)]
            g_v = np.stack([per_pixel(dv[i]) for i in range(3)], axis=1)   # (M, 3)
        dbu = (kappa * (vcu > 0))[:, None] * (up[None] / vcn[:, None] ** 3
                                              - 3.0 * (vcu / vcn**5)[:, None] * vc)  # (K, 3)
        dbg = -3.0 * (k2 / vcn**5)[:, None] * vc                          # (K, 3)
        P_t = (np.eye(3) - np.outer(d, d)) / dn
        dd_dt = np.stack([P_t @ e1, P_t @ e2], axis=1)                   # (3, 2)
        sk = s[kid]
        cols = [sk[:, None] * ((g_v + F[:, None] * dbu[kid] + G[:, None] * dbg[kid])
                               @ dd_dt)]
        if fit_distance:
            g_w = per_pixel(dv[0] * OPc[0] + dv[1] * OPc[1] + dv[2] * OPc[2])
            g_wb = (F * np.sum(dbu * C_off, axis=1)[kid]
                    + G * np.sum(dbg * C_off, axis=1)[kid])
            cols.append((sk * (g_w + g_wb))[:, None])
        S_cols = np.zeros((len(y), K))
        S_cols[rows, kid] = shape
        cols.append(S_cols)
        if use_a:
            A_cols = np.zeros((len(y), K))
            A_cols[rows, kid] = 1.0
            cols.append(A_cols)
        return pred, np.concatenate(cols, axis=1)

    x0 = [0.0, 0.0] + ([max(w0, 0.0)] if fit_distance else []) + list(np.maximum(s0, 1e-12))
    if use_a:
        x0 += [0.0] * K if a0 is None else [float(v) for v in a0]
    # The light must stay outside the spheres' region: w |O − P| < 1.
    w_max = 1.0 / max(1.2 * float(np.max(np.linalg.norm(OP, axis=-1))), 1e-9)
    if fit_distance:
        x0[2] = min(x0[2], 0.5 * w_max)
    def residual_and_jacobian(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        pred, jac = model(x, True)
        return (pred - y) * sw, jac * sw[:, None]

    # Levenberg–Marquardt, unbounded (`ffls.lights.lsq`): w is free and checked afterwards.
    x_fit, r, J = levenberg_marquardt(lambda x: (model(x, False)[0] - y) * sw,
                                      residual_and_jacobian, np.array(x0, dtype=np.float64),
                                      max_evaluations=200)
    if not (np.all(np.isfinite(x_fit)) and np.all(np.isfinite(r))):
        raise FloatingPointError("the joint fit diverged (no finite solution)")
    t1, t2, w, s, a = split(x_fit)
    d, _ = direction(t1, t2)
    rel = np.array([np.sqrt(np.mean(r[kid == k] ** 2)) / max(s[k], 1e-300) if np.any(kid == k)
                    else np.nan for k in range(K)])
    se = float("nan")
    if fit_distance and not 0.0 <= w <= w_max:
        # A light behind the scene centre or inside the spheres' region is no near light.
        return fit_joint(values, saturated, pixels, centers, origin, up_camera, d, 0.0, s,
                         params, bounces, fit_distance=False, weights=weights,
                         bounce_shapes=shapes, neighbour_light=neighbour_light)
    if (_pass == 0 and np.any(kappa > 0) and angle_between_deg(d, d0) > 0.01
            and not _same_selection(chosen, selection(d, w))):
        return fit_joint(values, saturated, pixels, centers, origin, up_camera, d, w, s,
                         params, bounces, fit_distance, _pass=1, weights=weights,
                         bounce_shapes=shapes, a0=a if use_a else None,
                         held_inverse_distance=held_w, neighbour_light=neighbour_light)
    if fit_distance:
        dof = max(len(y) - len(x_fit), 1)
        sigma2 = float(r @ r) / dof
        cov = np.linalg.pinv(J.T @ J) * sigma2
        se = float(np.sqrt(max(cov[2, 2], 0.0)))
    return JointFit(direction=d, inverse_distance=float(w), inverse_distance_se=se,
                    scales=np.asarray(s, float), ambients=np.asarray(a, float),
                    relative_rms=rel)


def _same_selection(a: Sequence[tuple], b: Sequence[tuple]) -> bool:
    """Whether two `fit_joint` selections fit the same pixels with the same bounce shapes
    (the shapes are shared through `BounceShapes`, so the same shape is the same array): a
    refit of the light would then solve the problem it has just solved."""
    return all(np.array_equal(ga, gb) and fa is fb and ha is hb
               for (ga, fa, ha), (gb, fb, hb) in zip(a, b, strict=True))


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
        fits = _glossy_fits(np.nan_to_num(luminance(rad)), sat, spheres, fits, kinds, params)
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
        # The fixed share also asks for three times the other spheres' RMS in this photo; a
        # threshold measured on this sphere over the capture already knows its usual residual.
        ref = 0.0 if measured[f.index] or not len(others) else float(np.median(others))
        if f.relative_rms > limits[f.index] and f.relative_rms > 3 * ref:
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
    if len(idx) < min_spheres:
        problems = "; ".join(f"sphere {f.index}: {f.reason}" for f in fits if not f.ok)
        return _rejected(image, f"only {len(idx)} of {K} spheres usable (need {min_spheres}): "
                         f"{problems}", per_sphere=_per_sphere(fits, stage, disagreement),
                         saturated=total_sat)
    if any_glossy:
        return _glossy_entry(image, stage, fits, idx, origins, centers, params, disagreement,
                             total_sat, values, sats, pixels, up, kappa, radii)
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
    joint = fit_joint(sub(values), sub(sats), sub(pixels), centers[idx], O, up, d0, w0, s0,
                      params, kappa[idx], fit_distance=fit_distance, weights=wts_px,
                      bounce_shapes=shapes, neighbour_light=neighbour)
    stage_radius = float(np.max(np.linalg.norm(centers - O, axis=1)))
    if fit_distance and not (joint.inverse_distance > params.near_significance
                             * joint.inverse_distance_se
                             and joint.inverse_distance * params.far_factor * stage_radius > 1):
        joint = fit_joint(sub(values), sub(sats), sub(pixels), centers[idx], O, up,
                          joint.direction, 0.0, joint.scales, params, kappa[idx],
                          fit_distance=False, weights=wts_px, bounce_shapes=shapes,
                          neighbour_light=neighbour)
    if fit_distance and len(idx) == 2 and params.capture_inverse_distance is not None:
        w_c, spread = params.capture_inverse_distance

        def held_at(w: float) -> JointFit:
            """The two spheres' light fitted again with its inverse distance held at w."""
            return fit_joint(sub(values), sub(sats), sub(pixels), centers[idx], O, up,
                             joint.direction, w, joint.scales, params, kappa[idx],
                             fit_distance=False, weights=wts_px, bounce_shapes=shapes,
                             held_inverse_distance=w, neighbour_light=neighbour)

        if not distance_plausible(joint, w_c, spread, params.near_significance):
            held = held_at(w_c)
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
            joint = held_at(pair_inverse_distance(joint, centers[idx], w_c, spread,
                                                  params.pair_direction_error_deg))
    position = None
    if joint.inverse_distance > 0:
        position = O + joint.direction / joint.inverse_distance
    entry = _entry(image, stage, joint.direction, position, joint.scales, params, fits,
                   disagreement, centers, idx, total_sat, joint.relative_rms)
    for i, wk in zip(idx, weight_k, strict=True):
        entry.per_sphere[i]["joint_weight"] = float(wk)
    return entry


def _with_shadows(saturated: Sequence[NDArray], shadowed: Sequence[NDArray | None]
                  ) -> list[NDArray]:
    """Per sphere, its unusable pixels with those a neighbour shadows added: the fits leave
    both out alike."""
    return [q if h is None else q | h for q, h in zip(saturated, shadowed, strict=True)]


def distance_plausible(joint: JointFit, inverse_distance: float, spread: float,
                       significance: float) -> bool:
    """Whether a photo's fitted light lies at this capture's distance: its inverse distance
    within `significance` times the combined error (its standard error and the capture's
    spread) of the capture's median `inverse_distance` (1/capture units)."""
    se = joint.inverse_distance_se if np.isfinite(joint.inverse_distance_se) else 0.0
    tol = significance * float(np.hypot(se, spread))
    return abs(joint.inverse_distance - inverse_distance) <= tol


def pair_inverse_distance(joint: JointFit, centers: NDArray, inverse_distance: float,
                          spread: float, direction_error_deg: float) -> float:
    """A two-sphere light's inverse distance from the scene centre: the inverse-variance mean
    of its own fit and the capture's lights (1/capture units).

    Two rays meet wherever they are aimed, so the fitted point is as good as the rays' angle
    of parallax allows: with each ray off by σ (radians), the inverse distance is off by about
    √2 σ / b⊥, b⊥ the spheres' baseline across the light.  Issue 10's stage A has its two
    front spheres 6.5 cm apart: a light behind the back pair rests on them alone, and rays
    off by 0.8° and 1.2° from the fitted point put it at 1.16 m for 1.54 m — 1.9° of
    direction at the scene centre (24 photos, seed 4; 0.46° so).  The fit's own standard
    error (the pixels' noise, 0.05 m⁻¹ there) misses that; `direction_error_deg` adds it in
    quadrature (0.5° by default: the largest per-photo errors of the generalisation grid's
    rows are 0.2–0.5°).  The capture's lights (median `inverse_distance`, robust `spread` of
    the photos fitted with three spheres or more) are the prior.  A long baseline keeps the
    photo's own distance (0.46 m across the light: moved by a few per cent); a short one
    leans on the capture's.

    Parameters
    ----------
    joint : JointFit — the two spheres' joint fit (distance free).
    centers : (2, 3) — their centres, camera frame.
    inverse_distance, spread : the capture's lights (`LightsParams.capture_inverse_distance`).
    direction_error_deg : float — σ (`LightsParams.pair_direction_error_deg`).

    Returns
    -------
    float — the inverse distance to hold the photo's light at.
    """
    d = normalize(np.asarray(joint.direction, dtype=np.float64))
    b = np.asarray(centers[0], dtype=np.float64) - np.asarray(centers[1], dtype=np.float64)
    across = float(np.linalg.norm(b - (b @ d) * d))
    se = joint.inverse_distance_se if np.isfinite(joint.inverse_distance_se) else 0.0
    own = float(np.hypot(se, np.sqrt(2.0) * np.radians(direction_error_deg)
                         / max(across, 1e-12)))
    if not own > 0:
        return float(joint.inverse_distance)  # an exact fit (no error given)
    if not spread > 0:
        return float(inverse_distance)  # every light of the capture at one distance
    w_own, w_capture = own**-2, spread**-2
    return float((w_own * joint.inverse_distance + w_capture * inverse_distance)
                 / (w_own + w_capture))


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
                    and parallax > params.near_significance * spread):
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


