"""The diffuse spheres' geometry: centres by equation (1), the fitted spheres of a capture.

Masselus et al. 2002, section 5: a matte singles out each sphere, edge detection finds its
silhouette, the silhouette rays sᵢ give the centre C by minimising equation (1),

    ‖C‖² − R² − (sᵢ · C)² = 0,

with the known radius R, and every sphere pixel's ray intersected with the sphere gives its point
P and normal Nₚ = (P − C)/R.  ffls adds what the paper leaves to the reader:

* **detection** (`ffls.lights.detect`) finds the circles the spheres are seen at;
* **sub-pixel edges** (`ffls.lights.silhouette`): half-level crossings along radial profiles of
  the percentile image, refined about the projected outline of the fitted sphere;
* **centre fit** of eq. (1) in its angular form (every silhouette ray makes the angle
  asin(R/‖C‖) with C — the same zero set, with residuals in pixels), robust
  (`scipy.optimize.least_squares`, soft-L1 loss), rays through `conventions.pixels_to_rays` so
  lens distortion is undone (`fit_center`, `fit_sphere`);
* **pixel footprints** (`ffls.lights.footprint`): each pixel's normal is sampled by sub-pixel
  rays, so that the shading model can average over the pixel as the sensor does; the pixels
  and their normals are `ffls.lights.sphere_pixels`.

The fitted spheres (`Sphere`) and the stage frame they define (`SpheresResult`, cached as JSON,
`SPHERES_VERSION`) are here too.

All geometry is in the camera frame (x right, y down, z forward), lengths in capture units.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import StageFrame, pixels_to_rays, stage_frame_from_spheres

# The footprints, silhouettes and pixel sets have rooms of their own; their public names stay
# importable from here (`ffls.lights.spheres.Footprint` …) for callers of the old home.
from ffls.lights.footprint import (  # noqa: F401
    Footprint,
    box_footprint,
    footprint_from_name,
    gaussian_footprint,
)
from ffls.lights.silhouette import (  # noqa: F401
    fit_circle,
    outline_circle,
    outline_edges,
    profile_half_width,
    radial_edges,
    refine_circle,
    sign_step,
    silhouette_outline,
)
from ffls.lights.sphere_pixels import (  # noqa: F401
    MAX_CELL_SPAN,
    ONE_RAY_FROM_PX,
    SpherePixels,
    cell_offsets,
    cell_span,
    intersect_sphere,
    occluded_pixels,
    sphere_pixels,
    sphere_read_pixels,
)

FloatArray = NDArray[np.float64]

# 5: candidates, evidence; 6: blob candidates, size range, lattice; 7: second-order bounce;
# 8: glossy spheres found without hints, sub-pixel peaks of small highlights;
# 9: refine_circle iterates to convergence; 10: limb depths; 11: glossy centres fitted with
# the highlights' errors as 1/(r cos θ_v), a chrome sphere found astride its rim kept;
# 12: the stage plane weighted by each centre's depth variance
SPHERES_VERSION = 12


# --------------------------------------------------------------------------------------------
# Equation (1): the sphere centre from silhouette rays
# --------------------------------------------------------------------------------------------


def center_from_circle(circle: Sequence[float], radius: float, K: ArrayLike,
                       distortion: ArrayLike | None = None) -> FloatArray:
    """Rough centre (camera frame) from an image circle: the ray through its centre, and the
    distance R / sin α with α the half-angle the circle subtends."""
    u, v, r = (float(x) for x in circle)
    c_ray = pixels_to_rays(np.array([[u, v]]), K, distortion)[0]
    rim = pixels_to_rays(np.array([[u + r, v], [u - r, v], [u, v + r], [u, v - r]]), K,
                         distortion)
    alpha = float(np.mean(np.arccos(np.clip(rim @ c_ray, -1.0, 1.0))))
    return c_ray * radius / np.sin(max(alpha, 1e-6))


def fit_center(
    edge_px: ArrayLike,
    radius: float,
    K: ArrayLike,
    distortion: ArrayLike | None = None,
    initial: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    loss_scale_px: float = 0.3,
) -> tuple[FloatArray, FloatArray]:
    """Sphere centre from silhouette pixels by equation (1) (Masselus et al. 2002, §5).

    Every silhouette ray sᵢ is tangent to the sphere: ‖C‖² − R² − (sᵢ·C)² = 0.  Equivalently
    the angle between sᵢ and C equals asin(R/‖C‖); that angle difference times the focal
    length is the residual minimised here (pixels), with a soft-L1 loss so that stray edge
    points (an object touching the outline) count little.

    Parameters
    ----------
    edge_px : (M, 2) array_like — sub-pixel silhouette points (u, v).
    radius : float — sphere radius, capture units.
    K : (3, 3) array_like; distortion : (5,) array_like or None.
    initial : (3,) array_like, optional — starting centre (default from a circle fit).
    weights : (M,) array_like, optional — per-point weights (e.g. edge contrast).
    loss_scale_px : float — where the soft-L1 loss turns linear (pixels).

    Returns
    -------
    center : (3,) float — camera frame, capture units.
    residual_px : (M,) float — each point's distance from the fitted outline (pixels, signed,
        positive outside).
    """
    from scipy.optimize import least_squares

    pts = np.asarray(edge_px, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 5:
        raise ValueError("need at least 5 silhouette points")
    K = np.asarray(K, dtype=np.float64)
    s = pixels_to_rays(pts, K, distortion)
    focal = 0.5 * (K[0, 0] + K[1, 1])
    wts = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=np.float64)
    wts = np.sqrt(wts / np.mean(wts))
    if initial is None:
        initial = center_from_circle(fit_circle(pts), radius, K, distortion)
    c0 = np.asarray(initial, dtype=np.float64)
    scale = float(np.linalg.norm(c0))

    def residual(x: FloatArray) -> FloatArray:
        c = x * scale
        dist = np.linalg.norm(c)
        ang = np.arccos(np.clip(s @ c / dist, -1.0, 1.0))
        return wts * focal * (ang - np.arcsin(min(radius / dist, 1.0)))

    sol = least_squares(residual, c0 / scale, loss="soft_l1", f_scale=loss_scale_px,
                        x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    c = sol.x * scale
    dist = np.linalg.norm(c)
    ang = np.arccos(np.clip(s @ c / dist, -1.0, 1.0))
    return c, focal * (ang - np.arcsin(min(radius / dist, 1.0)))


# --------------------------------------------------------------------------------------------
# One sphere, fitted; all spheres of a capture
# --------------------------------------------------------------------------------------------


@dataclass
class Sphere:
    """One fitted sphere.

    Attributes
    ----------
    center : (3,) float — camera frame, capture units.
    radius : float — capture units.
    circle_px : (u, v, r) — the image circle it was found at (pixels).
    edge_residual_px : float — RMS distance of the inlier silhouette points from the outline.
    edge_points : int — how many silhouette points the fit used.
    silhouette_center : (3,) float or None — the centre by eq. (1) alone, when `center` was
        refined afterwards from the shading (`ffls.lights.calibrate_spheres`).
    bounce : float — the floor-bounce coefficient κ calibrated for this sphere (0: none).
    excluded : list of (row, col) — pixels inside the outline that do not show the sphere
        (something in front of it; see `ffls.lights.sphere_pixels.occluded_pixels`), left
        out of every fit.
    limb_depth : (depth, standard error) or None — the silhouettes' depth at l·v = 0 from
        all photos at once (`ffls.lights.limb.silhouette_depth`), taken along the line of
        sight of `center` by the stage plane (`frame_centers`), capture units.
    """

    center: FloatArray
    radius: float
    circle_px: tuple[float, float, float]
    edge_residual_px: float
    edge_points: int
    silhouette_center: FloatArray | None = None
    bounce: float = 0.0
    excluded: list = field(default_factory=list)
    limb_depth: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return {
            "center": [float(x) for x in self.center], "radius": float(self.radius),
            # NaN: no outline fit (a glossy sphere's centre from its circle); JSON has no NaN.
            "edge_residual_px": float(self.edge_residual_px)
            if np.isfinite(self.edge_residual_px) else None,
            "circle_px": [float(x) for x in self.circle_px], "edge_points": int(self.edge_points),
            "silhouette_center": None if self.silhouette_center is None
            else [float(x) for x in self.silhouette_center],
            "bounce": float(self.bounce),
            "excluded": [[int(r), int(c)] for r, c in self.excluded],
            "limb_depth": None if self.limb_depth is None
            else [float(x) for x in self.limb_depth],
        }

    @classmethod
    def from_dict(cls, d: dict) -> Sphere:
        sc = d.get("silhouette_center")
        return cls(np.asarray(d["center"], float), float(d["radius"]),
                   tuple(float(x) for x in d["circle_px"]),
                   float("nan") if d["edge_residual_px"] is None else float(d["edge_residual_px"]),
                   int(d["edge_points"]), None if sc is None else np.asarray(sc, float),
                   float(d.get("bounce", 0.0)),
                   [(int(r), int(c)) for r, c in d.get("excluded", [])],
                   None if d.get("limb_depth") is None
                   else tuple(float(x) for x in d["limb_depth"]))


@dataclass
class SpheresResult:
    """The spheres of a capture and the stage frame they define.

    Attributes
    ----------
    spheres : list of Sphere — in a stable order (by image row, then column).
    stage : StageFrame — from `conventions.stage_frame_from_spheres`.
    shape : (H, W) — size of the photos the spheres were measured in.
    K : (3, 3) float; distortion : (5,) float — the camera they were measured with.
    hinted : bool — the circles came from ``[spheres] circles``.
    calibration : dict — how the centres were refined from the shading (empty: eq. (1) only).
    up_known : bool — the stage's up axis (the floor's normal) is measured: three or more
        spheres not in a line, or ``[stage] up``; otherwise it is only the camera's image-up
        and no floor bounce can be modelled.
    percentile : (H, W) float32 or None — the percentile image (not saved in caches).
    candidates : list of dict — every circle detection considered, kept or not, with the
        reason (`ffls.lights.evidence.candidate_record`); written to ``lights.json``.
    """

    spheres: list[Sphere]
    stage: StageFrame
    shape: tuple[int, int]
    K: FloatArray
    distortion: FloatArray
    hinted: bool = False
    calibration: dict = field(default_factory=dict)
    percentile: NDArray[np.float32] | None = field(default=None, repr=False)
    up_known: bool = True
    candidates: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "version": SPHERES_VERSION, "candidates": self.candidates,
            "spheres": [s.to_dict() for s in self.spheres],
            "stage": self.stage.to_dict(), "shape": list(self.shape),
            "K": np.asarray(self.K).tolist(), "distortion": np.asarray(self.distortion).tolist(),
            "hinted": self.hinted, "calibration": self.calibration, "up_known": self.up_known,
        }

    @classmethod
    def from_dict(cls, d: dict) -> SpheresResult:
        return cls([Sphere.from_dict(s) for s in d["spheres"]], StageFrame.from_dict(d["stage"]),
                   tuple(d["shape"]), np.asarray(d["K"], float),
                   np.asarray(d["distortion"], float), bool(d.get("hinted", False)),
                   dict(d.get("calibration") or {}), None, bool(d.get("up_known", True)),
                   list(d.get("candidates") or []))

    def key(self) -> str:
        """A digest of the geometry (for per-photo cache keys)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()

    def pixels(self, footprint: Footprint | None = None, min_cos_view: float = 0.2,
               max_pixels_one_ray: int = 1000, cell_samples: int = 1) -> list[SpherePixels]:
        """The shading pixels of every sphere (see `sphere_pixels`)."""
        return [sphere_pixels(s.center, s.radius, self.K, self.distortion, self.shape,
                              footprint, min_cos_view, excluded=s.excluded,
                              max_pixels_one_ray=max_pixels_one_ray, cell_samples=cell_samples)
                for s in self.spheres]

    def read_pixels(self, grow_px: float = 2.0, max_pixels_one_ray: int = 1000,
                    cell_samples: int = 1) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(rows, cols) covering every sphere's pixels, and their cells' samples, after its
        centre moves by up to `grow_px` pixels (see `sphere_read_pixels`), concatenated."""
        sets = [sphere_read_pixels(s.center, s.radius, self.K, self.distortion, self.shape,
                                   excluded=s.excluded, grow_px=grow_px,
                                   max_pixels_one_ray=max_pixels_one_ray,
                                   cell_samples=cell_samples)
                for s in self.spheres]
        if not sets:
            return np.zeros(0, np.intp), np.zeros(0, np.intp)
        return (np.concatenate([r for r, _ in sets]), np.concatenate([c for _, c in sets]))


def frame_centers(spheres: Sequence[Sphere],
                  relative_rms: Sequence[float | None] | None = None) -> FloatArray:
    """(K, 3) the centres the stage frame's plane is fitted to, camera frame
    (`frame_centers_and_variances` without the variances)."""
    return frame_centers_and_variances(spheres, relative_rms)[0]


def frame_weights(spheres: Sequence[Sphere],
                  relative_rms: Sequence[float | None] | None = None) -> FloatArray:
    """(K,) the weights of the centres in the stage plane's fit: the inverse variances of
    their depths (`frame_centers_and_variances`), largest 1.  The depth is what a centre
    knows least (a 5 px sphere's by a factor of ten), and an unweighted plane lets the
    worst-measured sphere tilt it: on issue 10's stage B (seed 3, 24 photos) a far 5 px
    sphere 12.5 mm too deep tilted five centres' plane by 0.42°."""
    return _inverse_variances(frame_centers_and_variances(spheres, relative_rms)[1])


def _inverse_variances(variance: FloatArray) -> FloatArray:
    w = 1.0 / np.asarray(variance, dtype=np.float64)
    return w / w.max()


def stage_frame_of(spheres: Sequence[Sphere], origin: ArrayLike,
                   up: ArrayLike | None = None,
                   relative_rms: Sequence[float | None] | None = None) -> StageFrame:
    """The stage frame of `spheres`: the plane of `frame_centers`, each centre weighed as
    `frame_weights` says, about the scene centre `origin` (camera frame); `up` as
    `conventions.stage_frame_from_spheres` takes it."""
    centers, variance = frame_centers_and_variances(spheres, relative_rms)
    return stage_frame_from_spheres(centers, origin, up, _inverse_variances(variance))


def frame_centers_and_variances(spheres: Sequence[Sphere],
                                relative_rms: Sequence[float | None] | None = None
                                ) -> tuple[FloatArray, FloatArray]:
    """(K, 3) the centres the stage frame's plane is fitted to, camera frame, and (K,) the
    variances of their depths (capture units²).

    The shading pins a centre across the line of sight far better than the silhouette, but
    its depth less surely: interreflections the model lacks pull it by millimetres, and the
    plane of four centres 0.5 m apart tilts by a quarter of a degree.  The silhouette's depth
    (eq. 1) is as good as its radius: δz = z · σᵣ / r, σᵣ the standard error of the mean edge
    radius (edge residual / √edge points) — fine on a 35 px sphere, poor on a 12 px one.  Each
    centre keeps its calibrated line of sight, at the inverse-variance mean of the two depths,
    the shading's error taken as its residual share of the radius (R × relative RMS of the
    calibration; R when not calibrated).  Generalisation grid: stage tilt 0.25° → 0.06° with six
    spheres, 0.58° → 0.10° on a bright floor, 0.012° → 0.007° direct only.

    When every sphere carries its depth from the silhouettes of all photos at l·v = 0
    (``limb_depth``, `ffls.lights.limb.silhouette_depth`, with its standard error; the
    calibration sets it on every sphere or none), each centre's depth is the inverse-variance
    mean of that and the one above, whose error is then measured on the capture
    (`depth_disagreement`): light the model lacks pulls the shading's depth by an amount no
    residual shows (on issue 10's stage A the object's light pulls the front spheres' to the
    bound of their move, 5–18 mm; direct light alone leaves it within 0.1 mm), and where the
    two kinds disagree beyond the silhouettes' own error, the excess is the shading's.  A
    depth error from an image grows as depth over image radius, so the excess is τ z/r, τ in
    pixels; the silhouettes are brought to the shading's common level first, so that the
    weights, which differ from sphere to sphere, do not tilt the plane by the offset between
    the kinds.  The light fits keep the calibrated centres.

    A sphere whose centre the calibration did not refine (``silhouette_center`` None: the
    shading's refinement failed, or none was run) has eq. (1)'s depth, with the silhouette's
    error — not the share of its radius a calibrated centre is given.

    Parameters
    ----------
    spheres : the spheres (``center`` calibrated, ``silhouette_center`` by eq. (1),
        ``limb_depth`` optional).
    relative_rms : (K,) each sphere's calibration residual, optional.
    """
    rel = list(relative_rms) if relative_rms is not None else [None] * len(spheres)
    sight, depth, variance = [], [], []
    for s, rr in zip(spheres, rel, strict=True):
        c = np.asarray(s.center, dtype=np.float64)
        z_cal = float(np.linalg.norm(c))
        sigma_cal = s.radius * (float(rr) if rr is not None and np.isfinite(rr) else 1.0)
        if s.silhouette_center is None:
            sigma_own = _silhouette_depth_error(s, z_cal)
            if sigma_own is not None:
                sigma_cal = sigma_own
        z, var = z_cal, sigma_cal ** 2
        if s.silhouette_center is not None:
            z_sil = float(np.linalg.norm(np.asarray(s.silhouette_center, dtype=np.float64)))
            sigma_sil = _silhouette_depth_error(s, z_sil) or float("nan")
            if np.isfinite(sigma_sil) and sigma_sil > 0 and sigma_cal > 0:
                w = sigma_sil ** 2 / (sigma_sil ** 2 + sigma_cal ** 2)  # the calibrated weight
                z = w * z_cal + (1.0 - w) * z_sil
                var = w * sigma_cal ** 2
        sight.append(c / z_cal)
        depth.append(z)
        variance.append(var)
    depth_arr, var_arr = np.array(depth), np.array(variance)
    with_limb = len(spheres) >= 3 and all(
        s.limb_depth is not None and np.all(np.isfinite(s.limb_depth)) for s in spheres)
    if with_limb:
        z_limb = np.array([float(s.limb_depth[0]) for s in spheres])
        se = np.array([max(float(s.limb_depth[1]), 1e-9 * z) for s, z in zip(spheres, z_limb,
                                                                            strict=True)])
        per_px = z_limb / np.array([max(float(s.circle_px[2]), 1e-9) for s in spheres])
        tau, offset = depth_disagreement(depth_arr - z_limb, se, per_px)
        var_shading = var_arr + (tau * per_px) ** 2
        w = se ** 2 / (se ** 2 + var_shading)  # the shading's weight
        depth_arr = w * depth_arr + (1.0 - w) * (z_limb + offset)
        var_arr = 1.0 / (1.0 / se ** 2 + 1.0 / var_shading)
    # A variance of zero (no edge points, no residual) would give one sphere the whole plane.
    var_arr = np.maximum(var_arr, (1e-6 * depth_arr) ** 2)
    return np.array(sight) * depth_arr[:, None], var_arr


def _silhouette_depth_error(s: Sphere, depth: float) -> float | None:
    """The standard error of eq. (1)'s depth, δz = z σᵣ / r (σᵣ = edge residual / √edge
    points, r the image radius), or None when the outline gives none."""
    sigma = depth * s.edge_residual_px / np.sqrt(max(s.edge_points, 1)) \
        / max(float(s.circle_px[2]), 1e-9)
    return float(sigma) if np.isfinite(sigma) and sigma > 0 else None


def depth_disagreement(difference: ArrayLike, standard_error: ArrayLike,
                       depth_per_px: ArrayLike) -> tuple[float, float]:
    """The excess error τ (pixels) of one kind of depth over another whose standard errors
    are known, and the common offset between them, by maximum likelihood.

    Model: differenceₖ = μ + eₖ, eₖ ~ N(0, σₖ² + τ² sₖ²) — σₖ the known kind's standard
    error, sₖ the sphere's depth per pixel of image radius (z/r).  A random-effects model
    (the meta-analysts' between-study variance, DerSimonian & Laird 1986, with its scale
    per sphere): τ = 0 when the kinds agree as well as σ says, growing with what they don't.

    Parameters
    ----------
    difference : (K,) — depths of the unknown-error kind minus the known kind's, capture units.
    standard_error : (K,) — σₖ, capture units.  depth_per_px : (K,) — sₖ.

    Returns
    -------
    (τ in pixels, μ in capture units).
    """
    from scipy.optimize import minimize_scalar

    d = np.asarray(difference, dtype=np.float64)
    var0 = np.asarray(standard_error, dtype=np.float64) ** 2
    scale2 = np.asarray(depth_per_px, dtype=np.float64) ** 2

    def weighted_offset(tau: float) -> tuple[FloatArray, float]:
        v = var0 + tau ** 2 * scale2
        return v, float(np.sum(d / v) / np.sum(1.0 / v))

    def neg_log_likelihood(log_tau: float) -> float:
        v, mu = weighted_offset(float(np.exp(log_tau)))
        return 0.5 * float(np.sum(np.log(v) + (d - mu) ** 2 / v))

    # τ from a thousandth of a pixel (no excess) to a pixel (a silhouette's worth).
    best = minimize_scalar(neg_log_likelihood, bounds=(np.log(1e-4), np.log(1.0)),
                           method="bounded")
    tau = float(np.exp(best.x))
    if neg_log_likelihood(np.log(1e-4)) <= best.fun:
        tau = 0.0
    return tau, weighted_offset(tau)[1]


def fit_sphere(
    image: NDArray, circle: Sequence[float], radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, iterations: int = 3,
) -> Sphere:
    """Sub-pixel silhouette and equation (1) for one sphere seen at `circle` in `image`.

    The profiles are first taken across the circle, then — once a centre is known — across the
    exact projected outline of the fitted sphere (an ellipse off the optical axis, bent by any
    lens distortion), which removes the circle's misfit from the edge search.

    Raises
    ------
    ValueError
        Too few silhouette points for a fit.
    """
    circ = tuple(float(x) for x in circle)
    pts, wts = radial_edges(image, circ)
    falloff = 0.1
    # Fewer than a tenth of the profiles is too thin a base for the first centre.
    enough = max(12, int(0.1 * max(48, int(8 * np.pi * circ[2]))))
    if len(pts) < enough:
        # A rim that no light ever reaches head-on (every light in front of the sphere, as in
        # DiLiGenT) darkens towards the edge all round: keep those profiles, whose half-level
        # point is still within a few tenths of a pixel of the outline.
        falloff = np.inf
        pts, wts = radial_edges(image, circ, max_rim_falloff=falloff)
    contrast = 0.3
    if len(pts) < enough:
        # A glossy sphere's highlights near its rim make a few profiles far brighter than the
        # rest: measure the others' contrast against a lower share of the brightest.
        contrast = 0.02
        pts, wts = radial_edges(image, circ, max_rim_falloff=falloff, min_contrast=contrast)
    if len(pts) < 12:
        raise ValueError("too few silhouette edge points")
    center, res = fit_center(pts, radius, K, distortion, weights=wts)
    for _ in range(iterations):
        pts, wts = outline_edges(image, center, radius, K, distortion, circ[2],
                                 max_rim_falloff=falloff, min_contrast=contrast)
        if len(pts) < 12 and (falloff, contrast) != (np.inf, 0.02):
            falloff, contrast = np.inf, 0.02  # as above, met only on the exact outline
            pts, wts = outline_edges(image, center, radius, K, distortion, circ[2],
                                     max_rim_falloff=falloff, min_contrast=contrast)
        if len(pts) < 12:
            raise ValueError("too few silhouette edge points")
        center, res = fit_center(pts, radius, K, distortion, initial=center, weights=wts)
    inliers = np.abs(res) < max(1.0, 3.0 * 1.4826 * np.median(np.abs(res)))
    rms = float(np.sqrt(np.mean(res[inliers] ** 2)))
    return Sphere(center, float(radius), outline_circle(center, radius, K, distortion), rms,
                  int(inliers.sum()),
                  excluded=occluded_pixels(image, center, radius, K, distortion))


def fit_hinted_sphere(
    image: NDArray, circle: Sequence[float], radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None,
) -> Sphere:
    """`fit_sphere` at a user's circle hint, which may be a few pixels off: fitted both from
    the hint and from the hint re-fitted to the outline (`ffls.lights.silhouette.
    refine_circle`, as a detected circle is), the fit that found the more edge points kept.

    A hint 1.2 and 1.5 px off a 35 px sphere's outline, 0.9 px wide, puts the far side's edge
    at the reach of the profiles, where their levels are fitted: "too few silhouette edge
    points" (the grid's mixed row, 24 photos, seed 1), though the outline is clean; another
    sphere of the same capture was fitted from its hint on 15 edge points and put 33 cm off.

    Raises
    ------
    ValueError
        Too few edge points about the hint and about the re-fitted circle.
    """
    fits = []
    for start in (circle, refine_circle(image, circle)):
        if start is None:
            continue
        try:
            fits.append(fit_sphere(image, start, radius, K, distortion))
        except ValueError:
            continue
    if not fits:
        raise ValueError("too few silhouette edge points about the hint and its refit")
    return max(fits, key=lambda sph: sph.edge_points)


def plane_defined(centers: ArrayLike) -> bool:
    """Whether sphere centres fix a plane (three or more, not in a line)."""
    c = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    if len(c) < 3:
        return False
    s = np.linalg.svd(c - c.mean(axis=0), compute_uv=False)
    return bool(s[1] > 1e-3 * s[0])
