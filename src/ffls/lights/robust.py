"""Robust fitting for real spheres (issue 10): Tukey's biweight by iteratively reweighted least
squares, the directions' standard errors, and the poor-fit threshold measured on the capture.

A real sphere is not the renderer's Lambertian one — a little gloss, dust, albedo variations,
ambient light, JPEG noise; its highlight, a scratch or a shadow edge must drop out of the fit
(`robust_fit`), and what counts as a poor fit must come from the capture's own residuals
(`residual_thresholds`), not from a share set on renders; a sphere that fits clearly worse than
the others in a photo weighs less in their joint fit (`sphere_weights`).  Used by
`ffls.lights.model`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ffls.lights.lsq import levenberg_marquardt
from ffls.lights.params import LightsParams
from ffls.lights.spheres import SpheresResult

FloatArray = NDArray[np.float64]

# The median of |x| for a standard normal x: a median residual over this is in standard
# deviations (`ffls.lights.driver.capture_light_model`).
MEDIAN_ABS = 0.6745


def direction_se(J: FloatArray, r: FloatArray, w: FloatArray, g: FloatArray) -> float:
    """Angular standard error (radians) of g/|g| from the weighted fit's covariance
    σ² (JᵀWJ)⁻¹, σ² = Σ w r² / (n − p), projected across g."""
    keep = w > 0
    n, p = int(keep.sum()), J.shape[1]
    if n <= p:
        return float("nan")
    Jw = J[keep] * np.sqrt(w[keep])[:, None]
    sigma2 = float(np.sum(w[keep] * r[keep] ** 2)) / (n - p)
    try:
        cov = np.linalg.inv(Jw.T @ Jw)[:3, :3] * sigma2
    except np.linalg.LinAlgError:
        return float("nan")
    d = g / np.linalg.norm(g)
    P = np.eye(3) - np.outer(d, d)
    var = float(np.trace(P @ cov @ P)) / 2.0
    return float(np.sqrt(max(var, 0.0)) / np.linalg.norm(g))


def tukey_weights(r: NDArray, c: NDArray | float) -> FloatArray:
    """Tukey's biweight w = (1 − (r/c)²)² for |r| < c, else 0 (Beaton & Tukey 1974)."""
    u = np.asarray(r, dtype=np.float64) / c
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


def robust_fit(residual, jacobian, x0: FloatArray, params: LightsParams, lit_cos=None,
                half_cos=None) -> tuple[FloatArray | None, FloatArray]:
    """Iteratively reweighted least squares with Tukey's biweight (Holland & Welsch 1977).

    Each round solves the weighted problem by Levenberg–Marquardt, then re-weights every pixel
    from its residual: the scale is σ = max(1.4826 MAD, ``noise_floor`` |g|) — the residuals'
    own robust spread, but never below a fraction of the sphere's scale (an exact render would
    otherwise call its smallest model misfit an outlier) — and pixels beyond
    ``robust_c`` σ get weight 0: a highlight, a scratch, a shadow edge.  The first round is
    plain least squares.  Returns (x, weights), or (None, …) when a round gives a non-finite
    solution (the fit diverged).
    """
    x = np.asarray(x0, dtype=np.float64)
    r = residual(x)
    w = np.ones(len(r))
    rounds = params.robust_rounds if params.robust else 0
    for it in range(rounds + 1):
        keep = np.nonzero(w > 0)[0]
        sw = np.sqrt(w[keep])
        if len(keep) < len(x) + 1:
            return None, w
        x, _, _ = levenberg_marquardt(
            lambda z, k=keep, q=sw: residual(z)[k] * q,
            lambda z, k=keep, q=sw: (residual(z)[k] * q, jacobian(z)[k] * q[:, None]),
            x, max_evaluations=200)
        if not np.all(np.isfinite(x)):
            return None, w
        if it == rounds:
            break
        r = residual(x)
        if not np.all(np.isfinite(r)):
            return None, w
        scale = float(np.linalg.norm(x[:3]))
        sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))),
                    params.noise_floor * scale, 1e-300)
        w_new = tukey_weights(r, params.robust_c * sigma)
        if half_cos is not None and params.highlight_cone_deg:
            # The specular lobe of a real sphere is broad: beyond its peak (which the biweight
            # removes) its tails still pull the light towards the camera.  Leave out the
            # normals within a cone about the half vector.
            w_new = np.where(half_cos(x) < np.cos(np.radians(params.highlight_cone_deg)),
                             w_new, 0.0)
        if lit_cos is not None and params.min_lit_cos is not None:
            # Only the lit side: past the terminator a real sphere is lit by the room and by
            # itself (its own interreflections, a soft terminator) more than by any ambient term.
            w_new = np.where(lit_cos(x) > params.min_lit_cos, w_new, 0.0)
        if np.array_equal(w_new > 0, w > 0) and it > 0 and np.allclose(w_new, w, atol=1e-3):
            w = w_new
            break
        w = w_new
    return x, w


def residual_thresholds(relative_rms: NDArray, params: LightsParams
                        ) -> list[float | None]:
    """Per-sphere rejection thresholds from the capture's own residual distribution.

    A real sphere is not the renderer's Lambertian one — a little gloss, dust, albedo
    variations, ambient light, JPEG noise — so its fit leaves an RMS residual of a few per
    cent of its scale in every photo, which a fixed share set on renders would call poor.  A
    shadow or an occluder, by contrast, makes one sphere's residual stand out against that
    same sphere's residual in the capture's other photos.  The threshold of sphere k is

        tₖ = max(max_relative_rms, medianⱼ rⱼₖ + adaptive_k · 1.4826 MADⱼ rⱼₖ),

    the MAD floored at a tenth of the median (photos that all agree would otherwise leave no
    room for noise), over the photos j where the sphere could be fitted (median + k·MAD is
    the usual robust outlier rule; Rousseeuw & Croux 1993).

    Parameters
    ----------
    relative_rms : (J, K) float — relative RMS of each sphere's own fit in J photos (NaN: no
        fit).

    Returns
    -------
    list of K float or None (None: too few photos, the fixed share applies).
    """
    R = np.atleast_2d(np.asarray(relative_rms, dtype=np.float64))
    out: list[float | None] = []
    for k in range(R.shape[1]):
        r = R[:, k][np.isfinite(R[:, k])]
        if len(r) < 3:
            out.append(None)
            continue
        med = float(np.median(r))
        mad = max(1.4826 * float(np.median(np.abs(r - med))), 0.1 * med)
        out.append(max(float(params.max_relative_rms), med + params.adaptive_k * mad))
    return out


def rms_limits(spheres: SpheresResult, params: LightsParams) -> tuple[FloatArray, list[bool]]:
    """(K,) the relative RMS above which each sphere's fit counts as poor, and whether each
    was measured on the capture.

    The capture's own residual distribution when the calibration measured it
    (``spheres.calibration["rms_threshold"]``, see `residual_thresholds`), else the fixed
    ``params.max_relative_rms``.
    """
    K = len(spheres.spheres)
    limits = np.full(K, float(params.max_relative_rms))
    known = [False] * K
    measured = (spheres.calibration or {}).get("rms_threshold")
    if measured is not None and len(measured) == K:
        for k, v in enumerate(measured):
            if v is not None and np.isfinite(v):
                limits[k] = float(v)
                known[k] = True
    return limits, known


def sphere_weights(relative_rms: NDArray, ratio: float | None) -> FloatArray:
    """Per-sphere weights of a photo's joint fit from each sphere's own residual.

    Every sphere's pixels count alike while its own fit's relative RMS rₖ stays within
    `ratio` times the photo's median m over the spheres used; beyond, the sphere weighs by the
    inverse variance of its excess, wₖ = (ratio · m / rₖ)².  Why: an object's shadow across
    part of a sphere's lit crescent, too soft or too wide for the biweight to cut and too
    small to make the fit poor (a grazing light: 16 % of one sphere shadowed, its RMS three
    times the others'), turns that sphere's light by a degree, and a sphere with many lit
    pixels then pulls the photo's light along (feasible weighted least squares, with the
    residual variance estimated per sphere; Carroll & Ruppert 1988, ch. 3).  Within the
    ratio, the spheres' RMS differ by their pixel counts and noise alone (clean spheres of
    one photo: up to about twice each other), and weighting by it would trade the median
    error for the worst.

    Parameters
    ----------
    relative_rms : (K,) float — rₖ, each sphere's own fit's RMS / its scale (NaN: unknown).
    ratio : float or None — None: every weight 1.

    Returns
    -------
    (K,) float in (0, 1].
    """
    r = np.asarray(relative_rms, dtype=np.float64)
    w = np.ones(len(r))
    finite = np.isfinite(r) & (r > 0)
    if ratio is None or finite.sum() < 2:
        return w
    limit = float(ratio) * float(np.median(r[finite]))
    over = finite & (r > limit)
    w[over] = (limit / r[over]) ** 2
    return w
