"""The light from the highlight on a glossy (black, chrome or glazed) sphere.

A mirror-like sphere shows the light where its normal N bisects the directions to the camera V
and to the light L (the law of reflection), so the light is the camera ray reflected there:

    L = 2 (N · V) N − V,        N = (P − C) / R,  P the surface point under the highlight,

with V = −P/|P| the unit direction from P to the camera's centre (perspective: every pixel has
its own ray, `ffls.conventions.pixels_to_rays`).  The same construction is how RTI captures are
calibrated with their black spheres (Malzbender et al., *Polynomial texture maps*, SIGGRAPH 2001;
Mudge et al., *Image-based empirical information acquisition*, VAST 2006).

The highlight's centre is found to a fraction of a pixel:

- the candidates are the compact bright blobs on the sphere (connected pixels above half-way
  between the sphere's median and its peak, after the diffuse shading a robust Lambertian fit
  explains is taken away);
- a saturated blob is clipped, so its brightness says nothing: its centre is the centroid of its
  saturated pixels; an unsaturated blob is weighted by its brightness above the threshold;
- the centroid is taken on the sphere, not in the image — the mean of the blob's normals, each
  pixel weighted by the sphere area it covers (1/(N·V)) — so foreshortening towards the rim
  does not pull it outwards;
- a scratch or a reflection of the room is a second, weaker blob: the brightest compact blob is
  taken, and with several glossy spheres the combination of candidates whose directions agree
  best (`choose_consistent`).

Two or more glossy spheres see a near light from different points P: their reflected rays meet at
the light (`ffls.lights.joint.triangulate`).  The angular standard error of a direction is
2 σ_px / (r_px N·V), σ_px the highlight centre's error in pixels: a normal error δ/r turns the
reflected ray by twice as much, and towards the rim a pixel spans more normals (`highlight_sigma`).
A glossy sphere carries no irradiance (its highlight's brightness depends on its unknown specular
reflectance and is often clipped).

A highlight of a few pixels (a sharp lobe on a small sphere) is centred by the vertex of a quadric
fitted to its logarithm (`_quadric_peak_normal`): the centroid of the pixels above half its peak
is quantised (one pixel: ±0.5 px); on the generalisation grid's glossy stage, at the true centres,
the per-sphere median error fell from 0.71° to 0.16°.  Then the lobe itself, a GGX microfacet
highlight integrated over each pixel's square, is fitted to the 7 × 7 pixels about the peak
(`ffls.lights.highlight_lobe`): towards the rim the quadric's round peak is not the squeezed,
one-sided lobe's.  On the same stage at 32 spp (four captures, 240 highlights at the true
centres) the per-sphere errors' 90th percentile fell from 0.53–0.62° to 0.29–0.42° on three and
rose from 0.39° to 0.46° on the fourth; the worst fell from 1.7–3.8° to 0.5–1.3° on three and
stayed 4.8° on the fourth (`benchmarks/glossy_highlights.py`, `docs/benchmarks.md`, stop 15).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ffls.conventions import normalize, rays_to_pixels
from ffls.lights.footprint import Footprint
from ffls.lights.highlight_lobe import fit_lobe
from ffls.lights.sphere_pixels import SpherePixels, sphere_pixels

FloatArray = NDArray[np.float64]

_CENTER = Footprint(offsets=np.zeros((1, 2)), weights=np.ones(1), name="center")


@dataclass
class Highlight:
    """One candidate highlight on a sphere (camera frame).

    Attributes
    ----------
    normal : (3,) unit — the sphere's normal at the highlight's centre.
    point : (3,) — the surface point there; view : (3,) unit — from it towards the camera.
    direction : (3,) unit — towards the light (the camera ray reflected at `point`).
    center_px : (2,) — the highlight's centre in the image (u, v).
    peak : float — its brightest value (above the diffuse shading); saturated : bool.
    pixels : int — the blob's size; sigma_rad : float — angular standard error of `direction`.
    """

    normal: FloatArray
    point: FloatArray
    view: FloatArray
    direction: FloatArray
    center_px: FloatArray
    peak: float
    saturated: bool
    pixels: int
    sigma_rad: float


def reflect(view: NDArray, normal: NDArray) -> FloatArray:
    """The mirror direction 2 (N·V) N − V (unit vectors, (..., 3))."""
    V = np.asarray(view, dtype=np.float64)
    N = normalize(normal)
    return normalize(2.0 * np.sum(N * V, axis=-1, keepdims=True) * N - V)


def reflect_camera_rays(rays: FloatArray, center: FloatArray, radius: float
                  ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Camera rays (M, 3) reflected off a sphere (camera frame): (unit directions (M, 3), the
    cos of the view angle N·V (M,), the points (M, 3) where the rays meet the sphere).

    The law of reflection as in `reflect`, the camera at the origin.  A ray that misses is taken
    at the sphere's point nearest to it, so that residuals built on it stay smooth while the
    centre moves (`ffls.lights.glossy_fit`)."""
    b = rays @ center
    disc = b * b - (center @ center - radius * radius)
    t = b - np.sqrt(np.maximum(disc, 0.0))
    Q = rays * t[:, None]
    N = normalize(Q - center)
    cos_v = -np.einsum("ij,ij->i", N, rays)
    d = rays - 2.0 * (-cos_v)[:, None] * N
    return normalize(d), cos_v, Q


def glossy_pixels(center: NDArray, radius: float, K: NDArray, distortion: NDArray | None,
                  shape: tuple[int, int], min_cos_view: float = 0.05) -> SpherePixels:
    """Every pixel of a glossy sphere, one ray each, nearly to the rim (no highlight mask:
    the matte spheres' masks leave out the bright spots that are the highlights here).  Never
    thinned, however large the sphere: the highlight's sub-pixel centre needs its every pixel
    (thinned to 1000, the DiLiGenT ball's glossy median went from 0.8° to 3.0°)."""
    return sphere_pixels(center, radius, K, distortion, shape, _CENTER, min_cos_view,
                         max_pixels=10**8, one_ray_from_px=np.inf)


def highlight_candidates(
    values: NDArray,
    saturated: NDArray[np.bool_],
    sp: SpherePixels,
    center: NDArray,
    radius: float,
    K: NDArray,
    distortion: NDArray | None = None,
    diffuse: NDArray | None = None,
    center_px_sigma: float = 0.25,
    max_candidates: int = 3,
    max_share: float = 0.15,
    lobe: bool = True,
) -> list[Highlight]:
    """The compact bright blobs on one sphere, brightest first.

    Parameters
    ----------
    values : (M,) float — linear luminance at ``sp.rows, sp.cols``; saturated : (M,) bool.
    sp : SpherePixels — one ray per pixel (`glossy_pixels`).
    center : (3,), radius — the sphere, camera frame; K, distortion — the camera.
    diffuse : (M,) float, optional — the diffuse shading to take away first (a robust
        Lambertian fit of the same pixels), so that its gradient does not shift the peak.
    center_px_sigma : float — the centre's standard error in pixels (for `sigma_rad`).
    max_share : float — a blob covering more than this share of the sphere is no highlight.
    lobe : bool — centre a small unsaturated highlight by the microfacet lobe fitted to its
        pixels (`ffls.lights.highlight_lobe.fit_lobe`; False: the quadric's vertex alone).

    Returns
    -------
    list of Highlight (may be empty).
    """
    from scipy import ndimage

    y = np.asarray(values, dtype=np.float64)
    sat = np.asarray(saturated, dtype=bool)
    finite = np.isfinite(y)
    if finite.sum() < 10:
        return []
    s = y - (0.0 if diffuse is None else np.asarray(diffuse, dtype=np.float64))
    s = np.where(finite, s, -np.inf)
    base = float(np.median(s[finite]))
    peak = float(np.max(s[finite]))
    if not peak > base:
        return []
    threshold = base + 0.5 * (peak - base)
    rows, cols = sp.rows, sp.cols
    r0, c0 = int(rows.min()), int(cols.min())
    grid = np.zeros((int(rows.max()) - r0 + 1, int(cols.max()) - c0 + 1), dtype=bool)
    index = np.full(grid.shape, -1, dtype=np.intp)
    index[rows - r0, cols - c0] = np.arange(len(rows))
    bright = (s > threshold) | sat
    grid[rows[bright] - r0, cols[bright] - c0] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3), bool))
    N = normalize(np.einsum("msk,s->mk", sp.normals, sp.weights))
    P = np.einsum("msk,s->mk", sp.points, sp.weights)
    V = -normalize(P)
    cos_v = np.maximum(np.einsum("mk,mk->m", N, V), 0.05)
    r_px = float(K[0, 0]) * radius / max(float(np.linalg.norm(center)), 1e-300)
    values_grid = sat_grid = None  # the lobe fit's view of the sphere (made when first needed)
    out = []
    for lab in range(1, n + 1):
        member = index[labels == lab]
        member = member[member >= 0]
        if len(member) == 0 or len(member) > max_share * len(rows):
            continue
        is_sat = bool(sat[member].any())
        if is_sat:
            # Clipped: only the extent of the clipped core is known; its centroid is the centre.
            use = member[sat[member]]
            w = np.ones(len(use))
            top = np.inf
        else:
            use = member
            w = np.maximum(s[use] - threshold, 0.0)
            top = float(np.max(s[use]))
            if not w.sum() > 0:
                continue
        w = w / cos_v[use]  # the sphere area each pixel covers
        n_mean = normalize(np.sum(N[use] * w[:, None], axis=0))
        if not is_sat:
            # A lobe reflects cos θᵢ of the light's irradiance, which falls away from the
            # light: its peak sits off the mirror point by about tan θᵢ / 2n (0.6° for a Phong
            # exponent of 40 at 40°).  Divided by cos θᵢ, the lobe is symmetric about the
            # mirror normal; one more centroid with the light found so far.
            L0 = reflect(-normalize(center + radius * n_mean), n_mean)
            cos_i = np.maximum(N[use] @ L0, 0.05)
            ws = np.maximum(s[use] / cos_i - threshold / max(float(n_mean @ L0), 0.05), 0.0)
            if ws.sum() > 0:
                n_mean = normalize(np.sum(N[use] * (ws / cos_v[use])[:, None], axis=0))
        if not is_sat and len(member) <= SMALL_BLOB:
            # A lobe a few pixels wide (a sharp highlight on a small sphere): its centroid is
            # quantised to the pixels above half its peak (a single pixel: ±0.5 px, 2° on a
            # 25 px sphere).  Its logarithm is nearly a paraboloid about the peak (a Phong or
            # GGX lobe is Gaussian-like near the mirror point): the vertex of a quadric fitted
            # to log s over the peak's 3 × 3 neighbourhood is its sub-pixel centre.
            top_i = int(use[np.argmax(s[use])])
            n_peak = _quadric_peak_normal(s, index, rows[top_i] - r0, cols[top_i] - c0,
                                          (r0, c0), center, radius, K, distortion)
            if n_peak is not None:
                n_mean = n_peak
            if lobe:
                # Better still, the lobe itself fitted to the pixels about the peak
                # (`ffls.lights.highlight_lobe`): towards the rim, where the lobe is squeezed
                # and one-sided, the quadric's vertex is off by up to 3.7° of light.
                if values_grid is None:
                    values_grid = np.where(index >= 0, s[np.maximum(index, 0)], np.nan)
                    sat_grid = np.where(index >= 0, sat[np.maximum(index, 0)], False)
                start = reflect(-normalize(center + radius * n_mean), n_mean)
                fit = fit_lobe(values_grid, sat_grid, (rows[top_i] - r0, cols[top_i] - c0),
                               (r0, c0), center, radius, K, distortion, start)
                if fit is not None:
                    n_mean = fit.normal
        point = np.asarray(center, dtype=np.float64) + radius * n_mean
        view = -normalize(point)
        direction = reflect(view, n_mean)
        cv = max(float(n_mean @ view), 0.05)
        sigma = highlight_sigma(center_px_sigma, r_px, cv)
        uv = rays_to_pixels(point[None], K, distortion)[0]
        out.append(Highlight(n_mean, point, view, direction, uv, top, is_sat, len(member),
                             sigma))
    # Brightest first (clipped blobs above all, the larger clipped core first): a scratch or a
    # reflection of the room is dimmer than the lamp.
    out.sort(key=lambda h: (not h.saturated, -h.pixels if h.saturated else -h.peak))
    return out[:max_candidates]


def highlight_sigma(center_px_sigma: float, r_px: float, cos_view: float) -> float:
    """Angular standard error (radians) of a highlight's direction on a sphere of image radius
    `r_px`, the highlight seen at cos θ_v = `cos_view`: 2 σ_px / (r_px cos θ_v).

    A normal error δ/r turns the reflected ray by twice as much: 2 σ_px / r across the view;
    towards the rim a pixel spans 1/cos θ_v as much of the sphere's normals.

    Why not faster: with the highlight centred by its quadric's vertex, the error per sphere
    grew as about 1/cos³ θ_v towards the rim, which this said until stop 20.  The lobe
    fit (`ffls.lights.highlight_lobe`, stop 15) took the rim's excess away: over the 839
    highlights of the grid's 24-photo glossy stages under near lights (hand-held, area; seeds
    0–4; the centres as fitted), the error fits r^-1.3 cos^-0.8 θ_v, and the ray error's
    RMS over its 1/(r cos θ_v) is flat across cos θ_v within ±15 % where 1/(r cos³ θ_v) moves
    it six-fold: a highlight at cos θ_v = 0.45 was weighed 20 times too little against one
    facing the camera.
    """
    cv = max(float(cos_view), 0.05)
    return 2.0 * center_px_sigma / max(r_px * cv, 1e-300)


# Unsaturated highlights of at most this many pixels above half their peak take their centre
# from a quadric fitted to the logarithm of the lobe (`_quadric_peak_normal`).
SMALL_BLOB = 12


def _quadric_peak_normal(s: FloatArray, index: NDArray[np.intp], gr: int, gc: int,
                         origin: tuple[int, int], center: NDArray, radius: float, K: NDArray,
                         distortion: NDArray | None) -> FloatArray | None:
    """The sphere normal (3,) under the sub-pixel peak of a small highlight, or None.

    log s ≈ a + b·x + c·y + d·x² + e·xy + f·y² is fitted by least squares to the 3 × 3 pixels
    about the brightest (cell `gr`, `gc` of the grid `index`, which maps grid cells to entries
    of `s`, −1 where none; grid cell (0, 0) is pixel (row, col) = `origin`); its vertex, when
    it is a maximum within a pixel of the brightest, is cast as a camera ray
    (`pixels_to_rays`, perspective) onto the sphere.  The two-dimensional form of the sub-pixel
    peak of a sampled Gaussian (the three-point log-parabola fit; Fisher & Naidu, 1996).
    (Fitted on the sphere — the pixels placed by their normals, where the lobe is round — it
    did worse near the rim, where the 3 × 3 pixels mix sphere and floor: 2.3° against 1.2°.)
    """
    from ffls.conventions import pixels_to_rays
    from ffls.lights.sphere_pixels import intersect_sphere

    h, w = index.shape
    if not (1 <= gr < h - 1 and 1 <= gc < w - 1):
        return None
    block = index[gr - 1:gr + 2, gc - 1:gc + 2].ravel()
    if np.any(block < 0):
        return None
    vals = s[block]
    if not (np.all(np.isfinite(vals)) and np.all(vals > 0)):
        return None
    yy, xx = np.mgrid[-1:2, -1:2]
    x, y = xx.ravel().astype(np.float64), yy.ravel().astype(np.float64)
    A = np.stack([np.ones(9), x, y, x * x, x * y, y * y], axis=1)
    coef, *_ = np.linalg.lstsq(A, np.log(vals), rcond=None)
    _, b, c, d, e, f = coef
    H = np.array([[2 * d, e], [e, 2 * f]])
    if not (H[0, 0] < 0 and np.linalg.det(H) > 0):
        return None
    dx, dy = np.linalg.solve(H, [-b, -c])
    if not (abs(dx) <= 1.0 and abs(dy) <= 1.0):
        return None
    uv = np.array([[gc + origin[1] + dx, gr + origin[0] + dy]])
    ray = pixels_to_rays(uv, K, distortion)
    t, hit = intersect_sphere(ray, center, radius)
    if not bool(hit[0]):
        return None
    return normalize(ray[0] * float(t[0]) - np.asarray(center, dtype=np.float64))


def choose_consistent(candidates: Sequence[Sequence[Highlight]],
                      centers: NDArray | None = None) -> list[Highlight | None]:
    """One highlight per sphere: the brightest, unless another candidate agrees better.

    With two or more glossy spheres every combination of their (at most three) candidates is
    scored by the spread of the directions (the sum of squared angles to their mean, in units
    of each direction's standard error) plus a penalty of one such unit per candidate that is
    not its sphere's brightest: a room reflection on one sphere then loses to the lamp's
    highlight that the others confirm.

    Parameters
    ----------
    candidates : per sphere, its `highlight_candidates` (brightest first).
    centers : unused (the spheres' centres; directions are compared as distant lights).

    Returns
    -------
    list — per sphere the chosen Highlight, or None when it had no candidate.
    """
    have = [i for i, c in enumerate(candidates) if len(c)]
    picks: list[Highlight | None] = [c[0] if len(c) else None for c in candidates]
    if len(have) < 2:
        return picks
    best, best_cost = None, np.inf
    for combo in itertools.product(*[range(len(candidates[i])) for i in have]):
        hs = [candidates[i][j] for i, j in zip(have, combo, strict=True)]
        D = np.array([h.direction for h in hs])
        w = np.array([1.0 / h.sigma_rad**2 for h in hs])
        m = normalize(np.sum(D * w[:, None], axis=0))
        ang = np.arccos(np.clip(D @ m, -1.0, 1.0))
        cost = float(np.sum(w * ang**2)) + float(np.count_nonzero(combo)) * 1.0
        if cost < best_cost:
            best, best_cost = hs, cost
    for i, h in zip(have, best or [], strict=True):
        picks[i] = h
    return picks


def glossy_highlights(lum: NDArray, saturated: NDArray[np.bool_], spheres, fits: Sequence,
                      kinds: Sequence[str], params) -> dict[int, tuple[Highlight | None, int]]:
    """The chosen highlight of every glossy sphere in one photo.

    Parameters
    ----------
    lum : (H, W) float — the photo's linear luminance; saturated : (H, W) bool.
    spheres : SpheresResult; fits : every sphere's Lambertian fit (`ffls.lights.model.SphereFit`;
        a glossy sphere's gives the diffuse shading to take away).
    kinds : per sphere ``"matte"`` or ``"glossy"``; params : LightsParams.

    Returns
    -------
    dict — per glossy sphere index, (its Highlight or None, the number of its pixels).
    """
    glossy = [k for k, kind in enumerate(kinds) if kind == "glossy"]
    cands: list[list[Highlight]] = []
    sizes = []
    for k in glossy:
        sph = spheres.spheres[k]
        sp = glossy_pixels(sph.center, sph.radius, spheres.K, spheres.distortion, spheres.shape)
        sizes.append(len(sp))
        if len(sp) < 10:
            cands.append([])
            continue
        y = np.asarray(lum, dtype=np.float64)[sp.rows, sp.cols]
        sat = np.asarray(saturated, dtype=bool)[sp.rows, sp.cols]
        diffuse = None
        f = fits[k]
        if f.ok and f.direction is not None:
            N = np.einsum("msk,s->mk", sp.normals, sp.weights)
            diffuse = np.maximum(N @ (f.direction * f.scale), 0.0) + f.ambient
        cands.append(highlight_candidates(y, sat, sp, sph.center, sph.radius, spheres.K,
                                          spheres.distortion, diffuse,
                                          params.glossy_center_px))
    picks = choose_consistent(cands)
    return {k: (h, n) for k, h, n in zip(glossy, picks, sizes, strict=True)}


def sphere_kinds(spheres, params) -> list[str]:
    """Each sphere's kind (``"matte"`` or ``"glossy"``), in the order of ``spheres.spheres``:
    ``params.kinds`` matched to the spheres by the nearest hinted circle, else ``params.kind``."""
    if not params.kinds:
        return [params.kind] * len(spheres.spheres)
    hints = np.array([[h[0], h[1]] for h in params.kinds], dtype=np.float64)
    out = []
    for sph in spheres.spheres:
        u, v = float(sph.circle_px[0]), float(sph.circle_px[1])
        out.append(str(params.kinds[int(np.argmin(np.hypot(hints[:, 0] - u,
                                                              hints[:, 1] - v)))][2]))
    return out
