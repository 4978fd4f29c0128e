"""A small highlight's light direction from a microfacet lobe fitted to its pixels.

A sharp highlight on a small sphere covers a few pixels.  Its centroid is quantised, and the
vertex of a quadric fitted to the logarithm of its 3 × 3 brightest pixels (`ffls.lights.glossy`)
assumes a round, symmetric peak.  Towards the rim neither holds: the lobe is squeezed across
the outline by cos θ_v, a pixel spans a wide range of normals, and the lobe's tails, brightened
by 1/cos θ_o, reach the rim on one side only.  Per sphere, on the generalisation grid's glossy
stage at the true centres, the quadric's worst errors were 2.7° and 3.7° at cos θ_v ≈ 0.36.

Here the light is fitted to the highlight's pixels directly (analysis by synthesis): each pixel
is modelled as the mean over a grid of sub-rays across its square (a box pixel) of the
radiance a rough mirror sends to the camera under a distant light L,

    I ∝ D(h) G₁(v) G₁(l) / cos θ_o,     h = (L + V) / |L + V|,

with the GGX (Trowbridge–Reitz) distribution D = α² / (π cos⁴θ_h (α² + tan²θ_h)²) and its
Smith masking G₁(θ) = 2 / (1 + √(1 + α² tan²θ)) (Walter, Marschner, Li & Torrance, *Microfacet
models for refraction through rough surfaces*, EGSR 2007, eqs. 33–34), the Fresnel factor taken
as constant over the few pixels.  A point light sends I = f_r E cos θ_i, and the microfacet
f_r = F D G / (4 cos θ_i cos θ_o), hence the 1/cos θ_o.  The unknowns are L (two angles about
the start), the roughness α, and a scale and an offset (the diffuse shading left under the
highlight), these two solved linearly for each trial (variable projection).

The light is taken as distant over the window: across one pixel of a 3 cm sphere of 25 px
image radius the normal turns by 2.3°, the direction to a lamp 1 m away by 0.07° (3 % of it),
so the fitted L is the light as seen from the highlight's own point, where `mirror_normal`
puts it.  `ffls.lights.glossy.highlight_candidates` fits only unclipped highlights of at most
`SMALL_BLOB` pixels; a clipped one is centred by its saturated core.  On three of the grid's
four 32-spp glossy captures this took the 90th percentile of the per-sphere errors from
0.53–0.62° to 0.29–0.42° (on the fourth it rose, 0.39 → 0.46°; `benchmarks/glossy_highlights.py`,
`docs/benchmarks.md` stop 15).

Everything here is a pure function of arrays (camera frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import normalize, pixels_to_rays, rays_to_pixels, tangent_basis
from ffls.lights.footprint import box_footprint

FloatArray = NDArray[np.float64]

# The window fitted: the pixels within this many of the highlight's brightest, both ways.
HALF_WINDOW = 3
# Sub-rays per pixel side (a box pixel; the lobe is about a pixel wide on a 25 px sphere).  On
# the glossy stage 4, 6 and 8 gave the same directions to 0.01°.
SUB_RAYS = 6
# The starting roughness, and the bounds of α.  Starts at 0.02 and 0.1 as well, the best of
# the three kept, changed no direction by 0.01° on the glossy stage, for three times the cost.
ALPHA_START = 0.05
ALPHA_RANGE = (0.003, 0.5)
# The fitted light may move at most this far from the start (radians): farther, the lobe the
# pixels show is not the model's (a reflection of the room next to it, an occlusion).
MAX_TURN = 0.1
# Fewest pixels (wholly on the sphere, unsaturated) the fit needs.
MIN_PIXELS = 12
# The fitted mirror point must lie within this many pixels of the brightest pixel: a lobe
# centred farther off is a local minimum of the fit (a start far from the highlight), not it.
MAX_PEAK_OFFSET_PX = 1.5


@dataclass(frozen=True)
class LobeFit:
    """A highlight's light direction from its lobe (camera frame).

    Attributes
    ----------
    direction : (3,) unit — towards the (distant) light.
    normal : (3,) unit — the sphere's normal where it mirrors the camera towards `direction`.
    alpha : float — the fitted GGX roughness.
    """

    direction: FloatArray
    normal: FloatArray
    alpha: float


def ggx_radiance(normals: NDArray, views: NDArray, light: NDArray, alpha: float) -> FloatArray:
    """D(h) G₁(v) G₁(l) / cos θ_o of a GGX mirror under a distant light (up to a constant).

    Parameters
    ----------
    normals, views : (..., 3) unit — surface normals and directions towards the camera.
    light : (3,) unit — towards the light.
    alpha : float — GGX roughness.
    """
    a2 = alpha * alpha
    cos_o = np.clip(np.einsum("...k,...k->...", normals, views), 1e-3, 1.0)
    cos_i = np.clip(normals @ light, 1e-3, 1.0)
    h = normalize(views + light)
    c2 = np.clip(np.einsum("...k,...k->...", normals, h), 1e-3, 1.0) ** 2
    tan2 = (1.0 - c2) / c2
    D = a2 / (np.pi * c2 * c2 * (a2 + tan2) ** 2)

    def g1(c: NDArray) -> NDArray:
        return 2.0 / (1.0 + np.sqrt(1.0 + a2 * (1.0 - c * c) / (c * c)))

    return D * g1(cos_o) * g1(cos_i) / cos_o


def mirror_normal(center: NDArray, radius: float, light: NDArray, start: NDArray,
                  iterations: int = 30) -> FloatArray:
    """(3,) the sphere normal N at which the camera ray is reflected towards `light`:
    N = (L + V(N)) / |L + V(N)|, V the direction from the surface point to the camera (a fixed
    point iteration from `start`; it contracts by about R / distance a step)."""
    C = np.asarray(center, dtype=np.float64)
    n = normalize(np.asarray(start, dtype=np.float64))
    for _ in range(iterations):
        n = normalize(light - normalize(C + radius * n))
    return n


def fit_lobe(
    values: NDArray,
    saturated: NDArray[np.bool_],
    peak_rc: tuple[int, int],
    origin: tuple[int, int],
    center: NDArray,
    radius: float,
    K: NDArray,
    distortion: NDArray | None,
    start: NDArray,
) -> LobeFit | None:
    """The light of one small highlight, fitted to the pixels about its brightest.

    Parameters
    ----------
    values : (H', W') float — luminance (the diffuse shading taken away or not) over a region
        of the image holding the window, NaN off the sphere; saturated : (H', W') bool.
    peak_rc : (row, col) — the brightest pixel, in `values`' own indices.
    origin : (row, col) — the image pixel of `values`' (0, 0).
    center : (3,), radius — the sphere, camera frame; K (3, 3), distortion — the camera.
    start : (3,) unit — a first light direction (the highlight's centroid reflected).

    Returns
    -------
    LobeFit, or None when too few pixels lie wholly on the sphere or the fit fails (non-finite,
    the light turned more than `MAX_TURN` from the start, the lobe's centre more than
    `MAX_PEAK_OFFSET_PX` from the brightest pixel).
    """
    from scipy.optimize import least_squares

    from ffls.lights.sphere_pixels import intersect_sphere

    H, W = values.shape
    r0, c0 = peak_rc
    rows, cols = np.mgrid[max(r0 - HALF_WINDOW, 0):min(r0 + HALF_WINDOW + 1, H),
                          max(c0 - HALF_WINDOW, 0):min(c0 + HALF_WINDOW + 1, W)]
    rows, cols = rows.ravel(), cols.ravel()
    y = np.asarray(values, dtype=np.float64)[rows, cols]
    ok = np.isfinite(y) & ~np.asarray(saturated, dtype=bool)[rows, cols]
    offsets = box_footprint(SUB_RAYS).offsets                     # (S, 2) du, dv
    uv = np.stack([cols[:, None] + (origin[1] + offsets[None, :, 0]),
                   rows[:, None] + (origin[0] + offsets[None, :, 1])], axis=-1).reshape(-1, 2)
    rays = pixels_to_rays(uv, K, distortion)
    t, hit = intersect_sphere(rays, center, radius)
    S = len(offsets)
    ok &= hit.reshape(-1, S).all(axis=1)  # a pixel the outline cuts mixes what is behind
    if ok.sum() < MIN_PIXELS:
        return None
    rays = rays.reshape(-1, S, 3)[ok]
    P = rays * t.reshape(-1, S)[ok][..., None]
    N = (P - np.asarray(center, dtype=np.float64)) / radius
    V = -rays
    y = y[ok]
    top = float(np.max(np.abs(y)))
    if not top > 0:
        return None
    L0 = normalize(np.asarray(start, dtype=np.float64))
    e1, e2 = tangent_basis(L0)

    def model(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        L = normalize(L0 + x[0] * e1 + x[1] * e2)
        return ggx_radiance(N, V, L, float(np.exp(x[2]))).mean(axis=1), L

    def residual(x: FloatArray) -> FloatArray:
        s, _ = model(x)
        A = np.stack([s, np.ones_like(s)], axis=1)
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        return (A @ coef - y) / top

    lo = np.array([-MAX_TURN, -MAX_TURN, np.log(ALPHA_RANGE[0])])
    hi = np.array([MAX_TURN, MAX_TURN, np.log(ALPHA_RANGE[1])])
    with np.errstate(all="ignore"):
        best = least_squares(residual, np.array([0.0, 0.0, np.log(ALPHA_START)]),
                             bounds=(lo, hi), method="trf", xtol=1e-10, ftol=1e-10,
                             max_nfev=200)
    if not (np.all(np.isfinite(best.x)) and np.isfinite(best.cost)) or np.max(
            np.abs(best.x[:2])) >= 0.999 * MAX_TURN:
        return None
    _, L = model(best.x)
    n = mirror_normal(center, radius, L, L0)
    uv_fit = rays_to_pixels((np.asarray(center, dtype=np.float64) + radius * n)[None], K,
                            distortion)[0]
    if np.hypot(uv_fit[0] - (c0 + origin[1]), uv_fit[1] - (r0 + origin[0])) > MAX_PEAK_OFFSET_PX:
        return None
    return LobeFit(L, n, float(np.exp(best.x[2])))
