"""The options of the light estimation (`LightsParams`) and the code version of its caches.

One place for every option the fits read (`ffls.lights.model`, `ffls.lights.joint`,
`ffls.lights.robust`, `ffls.lights.calibration`), so that each of them can name the options'
type without importing the others; `lights.json` writes them all under ``parameters``
(`docs/capture-format.md`), and their digest with `LIGHTS_VERSION` keys the per-photo cache.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

# Bump when the estimates change for the same inputs (invalidates the per-photo cache).
# 2: photo_format; 3: robust fit, glossy spheres; 4: crescent re-read; 5: cell means;
# 6: a two-sphere near light checked against the capture's distance; neighbouring spheres;
# 7: a sphere that fits clearly worse than the others weighs less in the joint fit;
# 8: the stage plane from the silhouettes' depths of all photos at once, blur-corrected;
# 9: a small glossy highlight centred by the microfacet lobe fitted to its pixels;
# 10: glossy centres of a mixed set from the matte spheres' lights; 11: glossy photos' lights
# from their highlights and their sharp shadow edges (`ffls.lights.penumbra`); 12: a glossy
# highlight's error as 1/(r cos θ_v) (`ffls.lights.glossy.highlight_sigma`); 13: a photo short
# of spheres fits again, from the others' light, a sphere whose own start led nowhere
LIGHTS_VERSION = 13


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
    near_known : bool — the capture's lights are known to be near (the glossy centres' fit
        measured their distances, `ffls.lights.glossy_fit.fit_glossy_centres`): glossy
        rays that meet in front of the spheres, within `far_factor`, meet at the photo's light
        without the test of their parallax (`ffls.lights.driver.capture_light_model`).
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
        MAD), see `ffls.lights.robust.residual_thresholds`; without a calibration the fixed
        `max_relative_rms`.
    min_lit_cos : float or None — leave out of the robust fit the pixels whose normal sees the
        light at cos ≤ this (None: keep the unlit side; on DiLiGenT's ball the lit side alone
        gave 1.7° median against 1.1°).
    highlight_cone_deg : float — leave out the normals within this angle of the half vector
        (0: none; the biweight already removes a highlight's peak).
    floor_kappa : bool — measure the floor's albedo on the floor's own pixels
        (`ffls.lights.calibration.floor_kappa`) and take it as the floor bounce's κ where
        the spheres' shading sees the bounce (at least half of it), instead of κ fitted to
        the shading, which trades with the light's tilt.  Needs the lights' irradiance in
        absolute units, so `ffls.lights.driver.params_for_capture` sets it when the spheres'
        albedo is given.
    calibration_max_rms : float — a sphere whose shading refinement leaves a larger median
        relative RMS keeps its silhouette centre (its shading is not the model's).
    kind : str — ``"matte"`` or ``"glossy"``: the kind of every sphere (``[spheres] kind``).
    kinds : tuple of (u, v, kind) or None — per circle hint (``[spheres] kinds`` with
        ``circles``); each sphere takes the kind of the hint nearest its circle.
    one_ray_pixels : int — at most this many pixels of a sphere large enough to be modelled
        one ray a pixel (`ffls.lights.sphere_pixels.sphere_pixels`, from 64 px radius): the
        fits' cost grows with it and their noise falls as its square root.  At 1000 a 12-MP
        shoot takes 2.9–3.5 times its decoding read in colour, 1.8 times read by its JPEG luma
        (`jpeg_luma`).  Read one pixel each (``cell_samples = 1``), the issue's
        upscaled 12-MP recipe gave median 0.209° at 1000 and 0.133° at 6000 for about five
        times the fits' cost; read as cell means, 0.093° at 1000 (`docs/benchmarks.md`,
        12 MP, stops 6 and 8).
    glossy_center_px : float — the standard error (pixels) of a glossy sphere's highlight
        centre, which sets its weight against the matte spheres (`ffls.lights.glossy`).
    glossy_shadows : bool or None — with three or more spheres all glossy, refine each
        photo's light with its spheres' shadows on the floor as well as its highlights
        (`ffls.lights.glossy_fit.fit_photo_light`; the entry's ``shadow_fit``), from the shadow
        edges a point source would cast as sharply (`glossy_source_spread`).  None (default):
        unless the capture's long shadows are penumbrae (an extended light,
        `ffls.lights.driver.capture_light_model` turns it off); True, False: always, never.  On the
        generalisation grid it fixes a hand-held lamp 14° above the floor (0.99° → 0.14°);
        with every edge used, a 10 cm light at 2 m, 12° above the floor, was moved 0.6–0.7°
        by its penumbrae (`docs/benchmarks.md`, stops 18 and 19).
    glossy_highlight_px, glossy_shadow_px : float or None — the standard errors (pixels) of
        a highlight's centre and of a shadow's edge point as the capture's glossy centres'
        fit measured them (its median residuals, `ffls.lights.driver.capture_light_model`),
        which weigh the two against each other in `fit_photo_light`; None: the stated ones
        (`ffls.lights.glossy_fit.HIGHLIGHT_SIGMA_PX`, ``SHADOW_SIGMA_PX``).
    glossy_source_spread : float or None — the light's angular spread (radians, one standard
        deviation) that the capture's shadow edges measured at the glossy centres' fit
        (`ffls.lights.penumbra`); a photo's shadow edge points whose penumbra it makes wider
        than a step are left out of `fit_photo_light`.  None: not measured (every edge used).
    cell_samples : int — each of those thinned pixels is read as the mean of this many
        squared image samples over its lattice cell (1: the pixel alone), so that the fits
        see most of the photo's information at the cost of `one_ray_pixels` rays
        (`ffls.lights.sphere_pixels.sphere_pixels`).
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
        (`ffls.lights.model.estimate_light`).  Otherwise its distance is the inverse-variance
        mean of its own and the capture's (`ffls.lights.joint.pair_inverse_distance`).
    pair_direction_error_deg : float — the error of one sphere's ray, in degrees, that a
        two-sphere light's distance is given beyond its fitted standard error
        (`ffls.lights.joint.pair_inverse_distance`): the shading's systematic errors (light
        from the object, the neighbour, the floor), which the pixels' noise does not show.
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
    near_known: bool = False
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
    glossy_shadows: bool | None = None
    glossy_highlight_px: float | None = None
    glossy_shadow_px: float | None = None
    glossy_source_spread: float | None = None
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
