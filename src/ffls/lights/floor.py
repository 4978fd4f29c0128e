"""The floor's normal from its own shading, when the spheres cannot give it.

Three spheres or more resting on one table give the stage's up axis as the normal of their
centres' plane (paper §5).  With one or two, the floor's normal is unknown, the stage frame
falls back on the camera's image-up, and the floor bounce cannot be modelled — one sphere on a
dark floor (albedo 0.04) then reads every light 0.1–0.6° too low.  But the floor around the
spheres is in every photo, lit by the same lights: photometric stereo of the floor's pixels
(Woodham 1980: I = ρ (n · l) for a Lambertian surface, n fixed, l known) gives its normal, the
lights taken from the spheres.  Cast shadows (the sphere's own lies at its foot) and the
sphere's light bounced onto the floor are fitted out robustly; the floor is the normal most
pixels agree on, and it is taken only when enough of them do.

Everything here is a pure function of arrays (camera frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import angle_between_deg, normalize

FloatArray = NDArray[np.float64]

# The ring of the image around each sphere read as floor, in sphere radii (image): close enough
# to be the table the sphere rests on, past the band its own bounce brightens most.
RING = (1.8, 3.5)
# At most this many floor pixels per sphere (a lattice over the ring).
RING_PIXELS = 1500
# A pixel's normal counts for the floor when it is within this angle of the consensus.
AGREE_DEG = 5.0
# The floor is taken when at least this share of the fitted pixels agree on it.
MIN_SUPPORT = 0.5
# ... and at least this many.
MIN_PIXELS = 50


@dataclass(frozen=True)
class FloorNormal:
    """The floor's normal as its pixels' shading gives it.

    Attributes
    ----------
    normal : (3,) float — unit, camera frame, pointing to the camera's side of the floor.
    support : float — share of the fitted pixels within `AGREE_DEG` of it.
    pixels : int — floor pixels that agree.
    spread_deg : float — median angle of the agreeing pixels' normals from it.
    """

    normal: FloatArray
    support: float
    pixels: int
    spread_deg: float


def ring_pixels(circles: Sequence[Sequence[float]], shape: tuple[int, int],
                ring: tuple[float, float] = RING, max_pixels: int = RING_PIXELS
                ) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) of the image ring around each sphere, outside every sphere's disc.

    Parameters
    ----------
    circles : (K, 3) — each sphere's image circle (u, v, r), pixels.
    shape : (H, W).
    ring : (inner, outer) — radii of the ring, in units of each sphere's image radius.
    max_pixels : int — at most this many per sphere (an even lattice).
    """
    H, W = shape
    circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
    rows, cols = [], []
    for u0, v0, r in circles:
        outer = ring[1] * r
        area = np.pi * (ring[1] ** 2 - ring[0] ** 2) * r * r
        step = max(1, int(np.ceil(np.sqrt(area / max(max_pixels, 1)))))
        v = np.arange(max(0, int(v0 - outer)), min(H, int(v0 + outer) + 1), step)
        u = np.arange(max(0, int(u0 - outer)), min(W, int(u0 + outer) + 1), step)
        vv, uu = np.meshgrid(v, u, indexing="ij")
        d2 = (uu - u0) ** 2 + (vv - v0) ** 2
        keep = (d2 >= (ring[0] * r) ** 2) & (d2 <= outer ** 2)
        for ou, ov, orad in circles:  # never another sphere
            keep &= (uu - ou) ** 2 + (vv - ov) ** 2 > (1.2 * orad) ** 2
        rows.append(vv[keep])
        cols.append(uu[keep])
    if not rows:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    return np.concatenate(rows).astype(np.intp), np.concatenate(cols).astype(np.intp)


def pixel_normals(values: NDArray, usable: NDArray[np.bool_], lights: NDArray,
                  rounds: int = 3, lit_share: float = 0.1, shadow_k: float = 3.0
                  ) -> tuple[FloatArray, FloatArray]:
    """Each pixel's Lambertian normal and albedo from J photos (photometric stereo).

    I_pj = b_p · l_j with b_p = ρ_p n_p, by least squares over the photos where the pixel is
    lit; then photos far below the fit (a cast shadow: the sphere's at its foot, the
    object's) are dropped and the fit repeated.  Photos darker than `lit_share` of the
    pixel's brightest are left out from the start (the light behind the surface, or a shadow).

    Parameters
    ----------
    values : (J, P) float — linear luminance of P pixels in J photos.
    usable : (J, P) bool — finite, unsaturated.
    lights : (J, 3) or (J, P, 3) float — unit directions towards each photo's light, camera
        frame (per pixel for a near light, `floor_lights`).

    Returns
    -------
    normals : (P, 3) float — unit (NaN where fewer than 4 photos fit); albedo : (P,) float
    — |b_p| (NaN likewise).
    """
    Y = np.where(usable, np.asarray(values, dtype=np.float64), 0.0)
    L = normalize(np.asarray(lights, dtype=np.float64))
    if L.ndim == 2:
        L = np.broadcast_to(L[:, None, :], Y.shape + (3,))
    peak = np.max(np.where(usable, Y, -np.inf), axis=0)
    use = usable & (Y > lit_share * np.maximum(peak, 0.0)[None]) & (peak > 0)[None]
    b = np.full((Y.shape[1], 3), np.nan)
    for _ in range(rounds):
        Wt = use.astype(np.float64)
        A = np.einsum("jp,jpk,jpl->pkl", Wt, L, L) + 1e-12 * np.eye(3)[None]
        rhs = np.einsum("jp,jp,jpk->pk", Wt, Y, L)
        ok = use.sum(axis=0) >= 4
        ok &= np.linalg.cond(A) < 1e6
        b = np.full((Y.shape[1], 3), np.nan)
        if ok.any():
            b[ok] = np.linalg.solve(A[ok], rhs[ok][..., None])[..., 0]
        pred = np.einsum("jpk,pk->jp", L, np.nan_to_num(b))                 # (J, P)
        r = Y - pred
        dof = np.maximum(use.sum(axis=0) - 3, 1)
        sigma = np.sqrt(np.sum(np.where(use, r * r, 0.0), axis=0) / dof)
        # A shadow darkens; a highlight or a bounce brightens a little: only the dark side.
        use &= ~(r < -shadow_k * np.maximum(sigma, 1e-12)[None])
        use &= pred > 0
    rho = np.linalg.norm(b, axis=1)
    return b / rho[:, None], rho


def floor_points(rays: NDArray, feet: NDArray, normal: NDArray) -> FloatArray:
    """(P, 3) where each pixel's ray meets the floor through its sphere's foot, camera frame.

    Parameters
    ----------
    rays : (P, 3) unit rays of the floor pixels; feet : (P, 3) — the contact point C − R n of
    the sphere whose ring each pixel is in; normal : (3,) — the floor's normal (a guess).
    A ray that misses the plane (parallel, or behind the camera) gets its foot.
    """
    n = normalize(np.asarray(normal, dtype=np.float64))
    rays = np.asarray(rays, dtype=np.float64)
    feet = np.asarray(feet, dtype=np.float64)
    den = rays @ n
    t = np.where(np.abs(den) > 1e-9, (feet @ n) / np.where(den == 0, 1.0, den), -1.0)
    return np.where((t > 0)[:, None], t[:, None] * rays, feet)


def floor_lights(points: NDArray, directions: NDArray, positions: Sequence[NDArray | None],
                 irradiances: NDArray, origin: NDArray, lambertian: bool
                 ) -> tuple[FloatArray, FloatArray]:
    """Each floor point's light in each photo: direction (J, P, 3) and irradiance (J, P).

    A distant light has one direction and irradiance everywhere.  A near one at X lights the
    floor point x from X − x with the irradiance the spheres measured at the scene centre O
    times |X − O|² / |X − x|² (inverse square) and, for a Lambertian emitter aimed at O, the
    cosine of x off its axis (`ffls.lights.model`'s emitter): at 2 m the floor 0.2 m from the
    centre is lit from 6° away.

    Parameters
    ----------
    points : (P, 3) floor points (`floor_points`); directions : (J, 3) unit, from O.
    positions : J of (3,) or None — each light's position, camera frame (None: distant).
    irradiances : (J,) — at O, normal incidence; origin : (3,) O; lambertian : bool.
    """
    x = np.asarray(points, dtype=np.float64)
    O = np.asarray(origin, dtype=np.float64)
    J, P = len(directions), len(x)
    L = np.empty((J, P, 3))
    E = np.empty((J, P))
    for j, (d, X, e) in enumerate(zip(directions, positions, irradiances, strict=True)):
        if X is None:
            L[j] = normalize(np.asarray(d, dtype=np.float64))[None]
            E[j] = e
            continue
        X = np.asarray(X, dtype=np.float64)
        v = X[None] - x
        dist = np.linalg.norm(v, axis=1)
        L[j] = v / dist[:, None]
        axis = normalize(X - O)
        falloff = (np.linalg.norm(X - O) / dist) ** 2
        if lambertian:
            falloff = falloff * np.maximum(L[j] @ axis, 0.0)
        E[j] = e * falloff
    return L, E


def consensus_normal(normals: NDArray, weights: NDArray, toward: NDArray,
                     agree_deg: float = AGREE_DEG) -> FloorNormal | None:
    """The normal most pixels agree on (the floor), or None.

    Starting from every pixel's normal in turn would be quadratic; instead the weighted mean
    is narrowed three times to the pixels within 20°, 10°, then `agree_deg` of it (the floor
    fills most of a ring around a sphere resting on it; the object and other things do not).

    Parameters
    ----------
    normals : (P, 3) unit or NaN; weights : (P,) ≥ 0 — e.g. each pixel's albedo.
    toward : (3,) — a point the floor faces (the camera: the origin minus a floor point).
    """
    n = np.asarray(normals, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    ok = np.all(np.isfinite(n), axis=1) & np.isfinite(w) & (w > 0)
    # The floor is seen from the camera's side.
    ok &= n @ np.asarray(toward, dtype=np.float64) > 0
    if ok.sum() < MIN_PIXELS:
        return None
    n, w = n[ok], w[ok]
    est = normalize(w @ n)
    for cone in (20.0, 10.0, agree_deg):
        near = n @ est > np.cos(np.radians(cone))
        if not near.any():
            return None
        est = normalize(w[near] @ n[near])
    agree = n @ est > np.cos(np.radians(agree_deg))
    support = float(agree.sum() / len(n))
    if support < MIN_SUPPORT or agree.sum() < MIN_PIXELS:
        return None
    spread = float(np.median(angle_between_deg(n[agree], est[None])))
    return FloorNormal(est, support, int(agree.sum()), spread)


def floor_albedo(values: NDArray, usable: NDArray[np.bool_], irradiance: NDArray,
                 cosines: NDArray, offset: bool = True, rounds: int = 3,
                 lit_share: float = 0.1, shadow_k: float = 3.0) -> tuple[float, int]:
    """The floor's albedo from its pixels, the floor's normal and the photos' lights known.

    A Lambertian floor pixel p in photo j has radiance I_pj = (ρ_p / π) E_pj (n · l_pj) + c_p
    (c_p: whatever light does not change with the photo's lamp — a room's, a black level),
    with the irradiance E and the direction l measured on the spheres in absolute units
    (`ffls.lights.model`: absolute when the spheres' own albedo is given).  ρ_p and c_p come by
    least squares over the photos that light the pixel, the photos far below the fit (a cast
    shadow: the sphere's at its foot, the object's, another sphere's) are dropped and the fit
    repeated, as in `pixel_normals`.  The floor's albedo is the median over pixels: the
    floor bounce's κ (`ffls.lights.bounce`), measured where the sphere's shading could only
    trade it against the light's tilt (floor albedo 0.3: the shading gave κ 0.333–0.349, these
    pixels 0.297).

    Parameters
    ----------
    values : (J, P) float — linear luminance of P floor pixels in J photos.
    usable : (J, P) bool — finite, unsaturated.
    irradiance : (J, P) float — each photo's irradiance at each pixel, normal incidence
        (`floor_lights`).
    cosines : (J, P) float — n · l of the floor's normal and each photo's light there.
    offset : bool — fit c_p (False: c = 0).  Free, it takes in part of any error that varies
        with the photo (a light's irradiance or tilt a per cent off): on an analytic floor of
        0.3 under the spheres' lights, 0.292 with it and 0.30 without; so it is fitted only
        where a light that stays from photo to photo was seen (`floor_kappa`).

    Returns
    -------
    albedo : float — median ρ over the pixels fitted (NaN when none); pixels : int — how many.
    """
    Y = np.where(usable, np.asarray(values, dtype=np.float64), 0.0)
    X = np.asarray(irradiance, dtype=np.float64) * np.maximum(np.asarray(cosines), 0.0) / np.pi
    peak = np.max(np.where(usable, Y, -np.inf), axis=0)
    use = usable & (X > 0) & (Y > lit_share * np.maximum(peak, 0.0)[None]) & (peak > 0)[None]
    rho = np.full(Y.shape[1], np.nan)
    for _ in range(rounds):
        W = use.astype(np.float64)
        n = W.sum(axis=0)
        sx, sy = (W * X).sum(axis=0), (W * Y).sum(axis=0)
        sxx, sxy = (W * X * X).sum(axis=0), (W * X * Y).sum(axis=0)
        det = n * sxx - sx * sx
        ok = (n >= 4) & (det > 1e-12 * np.maximum(n * sxx, 1e-300))
        if offset:
            rho = np.where(ok, (n * sxy - sx * sy) / np.where(ok, det, 1.0), np.nan)
            c = np.where(ok, (sy - rho * sx) / np.maximum(n, 1.0), 0.0)
        else:
            ok = (n >= 4) & (sxx > 0)
            rho = np.where(ok, sxy / np.where(ok, sxx, 1.0), np.nan)
            c = np.zeros_like(rho)
        r = Y - (np.nan_to_num(rho)[None] * X + c[None])
        # A robust scale (MAD): with a few photos a pixel's shadowed one inflates an RMS
        # enough to survive a 3σ test (one in eight: 2.2σ).
        sigma = 1.4826 * np.nanmedian(np.where(use, np.abs(r), np.nan), axis=0)
        sigma = np.where(np.isfinite(sigma), sigma, 0.0) + 1e-3 * np.maximum(peak, 0.0)
        # A shadow darkens; a bounce brightens a little: only the dark side is dropped.
        use &= ~(r < -shadow_k * np.maximum(sigma, 1e-12)[None])
    good = np.isfinite(rho) & (rho > 0)
    if not good.any():
        return float("nan"), 0
    return float(np.median(rho[good])), int(good.sum())
