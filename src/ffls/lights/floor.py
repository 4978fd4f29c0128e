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
    lights : (J, 3) float — unit directions towards each photo's light, camera frame.

    Returns
    -------
    normals : (P, 3) float — unit (NaN where fewer than 4 photos fit); albedo : (P,) float
    — |b_p| (NaN likewise).
    """
    Y = np.where(usable, np.asarray(values, dtype=np.float64), 0.0)
    L = normalize(np.asarray(lights, dtype=np.float64))
    peak = np.max(np.where(usable, Y, -np.inf), axis=0)
    use = usable & (Y > lit_share * np.maximum(peak, 0.0)[None]) & (peak > 0)[None]
    b = np.full((Y.shape[1], 3), np.nan)
    for _ in range(rounds):
        Wt = use.astype(np.float64)
        A = np.einsum("jp,jk,jl->pkl", Wt, L, L) + 1e-12 * np.eye(3)[None]
        rhs = np.einsum("jp,jp,jk->pk", Wt, Y, L)
        ok = use.sum(axis=0) >= 4
        ok &= np.linalg.cond(A) < 1e6
        b = np.full((Y.shape[1], 3), np.nan)
        if ok.any():
            b[ok] = np.linalg.solve(A[ok], rhs[ok][..., None])[..., 0]
        pred = L @ np.nan_to_num(b).T                                       # (J, P)
        r = Y - pred
        dof = np.maximum(use.sum(axis=0) - 3, 1)
        sigma = np.sqrt(np.sum(np.where(use, r * r, 0.0), axis=0) / dof)
        # A shadow darkens; a highlight or a bounce brightens a little: only the dark side.
        use &= ~(r < -shadow_k * np.maximum(sigma, 1e-12)[None])
        use &= pred > 0
    rho = np.linalg.norm(b, axis=1)
    return b / rho[:, None], rho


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
