"""One light for all spheres of a photo (paper section 5, figure 5, extended).

All the spheres of a photo share one light: its direction d from the scene centre O and its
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
interreflections).

A photo whose light rests on two spheres alone, in a capture of near lights, is checked against
the distance of the capture's other lights (`LightsParams.capture_inverse_distance`,
`distance_plausible`): two rays always nearly meet, so two spheres cannot vouch for the point
they meet at; the nearer they stand across the light, the more its distance is the capture's
(`pair_inverse_distance`).

`ffls.lights.model.estimate_light` chooses the spheres and calls these; all are pure functions
of arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import angle_between_deg, normalize, tangent_basis
from ffls.lights.bounce import BounceShapes
from ffls.lights.lsq import levenberg_marquardt
from ffls.lights.params import LightsParams
from ffls.lights.sphere_pixels import SpherePixels

FloatArray = NDArray[np.float64]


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


def rays_meet_significantly(origins: NDArray, directions: NDArray, weights: NDArray,
                            X: ArrayLike, significance: float) -> bool:
    """Whether the rays (oₖ, dₖ) meet at the point X better than one direction explains them,
    beyond chance: an F-test of the near light (3 unknowns) against the distant one (2).

    χ² of either model is Σ wₖ θₖ², θₖ the angle of ray k from the model's direction at oₖ
    (towards X; their weighted mean), each ray two angular observations; with n rays,
    F = (χ²_distant − χ²_near) / (χ²_near / (2n − 3)) on (1, 2n − 3) degrees of freedom.  The
    near light is significant when F's tail probability is below that of `significance`
    standard errors of a normal variable (two-sided: 6.3 × 10⁻⁵ for 4).

    Why: the test by the rays' parallax against their standard errors needs those errors
    right in absolute terms, and a glossy highlight's (`ffls.lights.glossy.highlight_sigma`) is
    an order of magnitude larger than its measured error; under a hand-held light 1.4–2.5 m
    away, four glossy spheres' rays 10–16° apart met within 0.1° and were still taken as a
    distant light, 1.3–3.0° off.  The F ratio depends on the weights' ratios only.  Needs
    three rays or more (two always nearly meet: one degree of freedom).

    Parameters
    ----------
    origins : (n, 3) float; directions : (n, 3) unit float; weights : (n,) float — 1/σ²;
    X : (3,) float — the rays' least-squares meeting point (`triangulate`), same frame.
    """
    from scipy import stats

    o = np.asarray(origins, dtype=np.float64)
    D = normalize(np.asarray(directions, dtype=np.float64))
    w = np.asarray(weights, dtype=np.float64)
    n = len(o)
    if n < 3:
        return False
    near = np.radians(angle_between_deg(D, normalize(np.asarray(X, np.float64)[None] - o)))
    far = np.radians(angle_between_deg(D, mean_direction(D, w)[None]))
    chi_near, chi_far = float(np.sum(w * near**2)), float(np.sum(w * far**2))
    dof = 2 * n - 3
    if not (np.isfinite(chi_near) and np.isfinite(chi_far)) or chi_far <= chi_near:
        return False
    if chi_near <= 0.0:
        return True
    p = float(stats.f.sf((chi_far - chi_near) / (chi_near / dof), 1, dof))
    return p < float(2.0 * stats.norm.sf(significance))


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
    e1, e2 = tangent_basis(d0)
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
