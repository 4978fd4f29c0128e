"""Glossy spheres' centres and lights fitted to the photos' highlights and the spheres' shadows
(issue 10, item 3).

With the lights distant, every sphere of one photo must reflect the *same* light: the highlights
pin the spheres' positions relative to one another, but not a shift common to all (a translation
δ of every sphere is undone by turning every light by 2δ/R).  That common shift is pinned by the
spheres' shadows on the floor (`ffls.lights.shadows`): each shadow's outline is the sphere's
silhouette seen from the light.  The centres and the photos' lights are fitted together (robust
least squares) to both (`fit_glossy_centres`); under a near light (a hand-held lamp) each photo's
light distance is a third unknown, and `refine_glossy_centres` judges which model holds.

`ffls.lights.glossy_detect` finds the candidates and eq. (1)'s starting centres;
`ffls.lights.glossy_spheres` puts the steps together for a capture.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.conventions import normalize, pixels_to_rays, tangent_basis
from ffls.lights.glossy import reflect_camera_rays
from ffls.lights.lsq import grouped_jacobian
from ffls.lights.robust import MEDIAN_ABS
from ffls.lights.shadows import floor_plane, shadow_edges

FloatArray = NDArray[np.float64]

# The glossy centres' fit tries near lights when the distant fit's median highlight residual
# is above this many standard errors, and takes them when they bring it below this share of it.
NEAR_TRY_RMS = 1.0
NEAR_GAIN = 0.5
# Standard errors of the refinement's observations (pixels): a highlight's sub-pixel centre, a
# shadow's edge point.
HIGHLIGHT_SIGMA_PX = 0.15
SHADOW_SIGMA_PX = 0.2


def towards_light(L: FloatArray, s: FloatArray | float, X: FloatArray, m: FloatArray
                  ) -> FloatArray:
    """Unit directions from the points X (M, 3) towards a light at m + L/s (camera frame):
    ``normalize(L − s (X − m))``, L (M, 3) or (3,) unit, s ≥ 0 its inverse distance from m
    (s = 0: the distant light L, and smooth through it)."""
    s = np.asarray(s, dtype=np.float64)
    return normalize(L - (s[..., None] if s.ndim else s) * (X - m))


def _observed_highlights(stack: NDArray, centers: FloatArray, radius: float, K: NDArray,
                         distortion: NDArray | None, seen: dict | None = None) -> list[list]:
    """Per photo, per sphere, the chosen highlight (`ffls.lights.glossy`) or None.

    `seen`, optional: a sphere's highlight candidates by (photo, centre) for this `stack`,
    radius and camera, kept between calls.  Why: a capture's detection fits the same
    starting centres again and again (distant and near lights, each candidate left out in
    turn, `ffls.lights.glossy_spheres._odd_one_out`), and each highlight's lobe fit
    (`ffls.lights.highlight_lobe`) was half of its cost (200 of 420 s on 12 photos)."""
    from ffls.lights.glossy import choose_consistent, glossy_pixels, highlight_candidates

    shape = stack.shape[1:]
    seen = {} if seen is None else seen
    keys = [np.asarray(c, dtype=np.float64).tobytes() for c in centers]
    pix: dict[int, object] = {}
    out = []
    for j in range(len(stack)):
        cands = []
        for k, c in enumerate(centers):
            key = (j, keys[k])
            if key not in seen:
                if k not in pix:
                    pix[k] = glossy_pixels(c, radius, K, distortion, shape)
                sp = pix[k]
                if len(sp) < 10:
                    seen[key] = []
                else:
                    y = np.asarray(stack[j], dtype=np.float64)[sp.rows, sp.cols]
                    seen[key] = highlight_candidates(y, np.zeros(len(y), bool), sp, c, radius,
                                                     K, distortion)
            cands.append(seen[key])
        out.append(choose_consistent(cands))
    return out


def refine_glossy_centres(
    stack: NDArray, centers: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, rounds: int = 3, min_cos_view: float = 0.3,
    restarts: int = 1, measure_light: bool = True, seen: dict | None = None,
) -> tuple[FloatArray, dict]:
    """Glossy sphere centres fitted to the photos' highlights and the spheres' shadows
    (`fit_glossy_centres`), then fitted again `restarts` times about the centres found; with
    `measure_light`, the light's angular size from the widths of the shadows' edges at the
    centres and lights found (``source_spread_rad``, ``edge_blur_px``,
    ``long_shadow_penumbra_px``: `ffls.lights.penumbra`).  `seen`: the highlights already
    found on this `stack` (`_observed_highlights`; a dict the caller keeps between calls).

    Why again: the fit's weak prior holds each centre near where it starts, and a glossy
    silhouette can start 5–10 px off (24 photos of the generalisation grid's glossy stage: a
    chrome disc found 5 px wide of its radius); held there, the four centres ended +0.3 to
    +1.0 mm too deep and the lights 0.1–0.2° off.  Started from its own result, the prior no
    longer pulls away from what the highlights and shadows say (every depth within 0.3 mm).
    A restart that is refused leaves the first fit's centres.  ``moved_px`` counts from
    `centers`.
    """
    C0 = np.array(centers, dtype=np.float64)
    C, info = _fit_and_again(stack, C0, radius, K, distortion, rounds, min_cos_view, restarts,
                             near=False, seen=seen)
    h_far = info.get("highlight_rms")
    if "distant light per photo" in info.get("refused", "") or (
            "refused" not in info and h_far is not None and h_far > NEAR_TRY_RMS):
        # The highlights disagree with one distant light per photo: near lights (a hand-held
        # lamp) are fitted with their distances; refused too, the distant fit's record stands.
        C_near, info_near = _fit_and_again(stack, C0, radius, K, distortion, rounds,
                                           min_cos_view, restarts, near=True, seen=seen)
        h_near = info_near.get("highlight_rms")
        if "refused" not in info_near and ("refused" in info or h_near < NEAR_GAIN * h_far):
            C, info = C_near, info_near
        else:
            info["near_refused"] = info_near.get("refused", f"no better ({h_near:.2f})")
    if "moved_px" in info:
        focal = 0.5 * (float(np.asarray(K)[0, 0]) + float(np.asarray(K)[1, 1]))
        info["moved_px"] = [_moved_px(c, c0, focal) for c, c0 in zip(C, C0, strict=True)]
    lights = info.pop("_lights", None)
    if measure_light and lights is not None and "refused" not in info:
        K = np.asarray(K, dtype=np.float64)
        dist = None if distortion is None else np.asarray(distortion, dtype=np.float64)
        info.update(_source_spread(stack, lights, C, radius, K, dist))
    return C, info


def _fit_and_again(stack: NDArray, C0: FloatArray, radius: float, K: ArrayLike,
                   distortion: ArrayLike | None, rounds: int, min_cos_view: float,
                   restarts: int, near: bool, seen: dict | None = None
                   ) -> tuple[FloatArray, dict]:
    """`fit_glossy_centres` from C0, then `restarts` times from its own result (a refused
    restart leaves the last accepted fit)."""
    C, info = fit_glossy_centres(stack, C0, radius, K, distortion, rounds, min_cos_view, near,
                                 seen)
    for _ in range(restarts):
        if "refused" in info:
            break
        again, info_again = fit_glossy_centres(stack, C, radius, K, distortion, rounds,
                                               min_cos_view, near, seen)
        if "refused" in info_again:
            break
        C, info = again, info_again
    return C, info


def floor_sigma(rays: FloatArray, n: FloatArray, d: float, focal: float, sigma_px: float
                ) -> FloatArray:
    """(M,) the standard error on the floor n·X = d (capture units) of shadow edge points seen
    along camera `rays` (M, 3) with `sigma_px` in the image: a pixel's footprint there, z/f
    across, stretched by the grazing view (at most 5×)."""
    cos_g = np.abs(rays @ n)
    return sigma_px * np.abs(d / (rays @ n)) / focal / np.maximum(cos_g, 0.2)


def _moved_px(c: FloatArray, c0: FloatArray, focal: float) -> float:
    """How far a centre moved from c0 across the line of sight, in pixels."""
    return float(focal * np.linalg.norm(np.cross(c - c0, c0 / np.linalg.norm(c0)))
                 / np.linalg.norm(c0))


def fit_glossy_centres(
    stack: NDArray, centers: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None = None, rounds: int = 3, min_cos_view: float = 0.3,
    near: bool = False, seen: dict | None = None,
) -> tuple[FloatArray, dict]:
    """Glossy sphere centres fitted to the photos' highlights and the spheres' shadows.

    Unknowns: every centre Cₖ and every photo's (distant) light Lⱼ.  Residuals, each in units
    of its standard error, soft-L1 loss:

    - a highlight: the camera ray through its sub-pixel centre, reflected off sphere k
      (law of reflection, `ffls.lights.glossy`), against Lⱼ; error 2σ/(r cos θ_v);
    - a shadow edge point: its camera ray meets the floor (the centres' plane lowered by R,
      `floor_plane`) at X, and ‖(X − Cₖ) × Lⱼ‖ − R = 0 (eq. (1), seen from the light); error
      σ px on the floor;
    - a weak prior: eq. (1)'s silhouette centre, 2 px across the line of sight, R along it.

    The shadow edges are re-read about the fitted geometry each round.

    With `near`, each photo's light is a point at m + Lⱼ/sⱼ (m the starting centres' mean),
    its inverse distance 0 ≤ sⱼ ≤ 1/(2 ρ) a third unknown (ρ the largest distance of a
    starting centre from m): a highlight's reflection is then compared with the direction
    from its point Q towards the light, normalize(Lⱼ − sⱼ (Q − m)) (`towards_light`, smooth
    through sⱼ = 0, the distant light), and a shadow edge point X lies on a line from the
    light tangent to the sphere, ‖(X − Cₖ) × u‖ = R with u = normalize(Lⱼ − sⱼ (X − m))
    (its edges read about the cone's outline, `shadow_outline`).  Under a hand-held light
    1.4–2.5 m away, the highlights of four glossy spheres 0.4 m apart disagree with any one
    direction by 10–16°: the distant fit refuses, and eq. (1)'s centres, 1–8 cm off, gave
    lights 10° off.

    Parameters
    ----------
    stack : (N, H, W) float — linear luminance; centers : (K, 3) camera frame, eq. (1)'s.
    radius : capture units; K, distortion : the camera.

    Returns
    -------
    centers : (K, 3) float — refined (the input when the fit is refused).
    info : dict — ``photos``, ``highlights``, ``shadow_points``, ``highlight_rms``
        (normalised), ``shadow_rms_px``, ``moved_px``, and ``refused`` (why, when refused).
    """
    from scipy.optimize import least_squares

    from ffls.lights.glossy import highlight_sigma

    K = np.asarray(K, dtype=np.float64)
    dist = None if distortion is None else np.asarray(distortion, dtype=np.float64)
    C0 = np.array(centers, dtype=np.float64)
    k_n = len(C0)
    info: dict = {}
    if k_n < 3:
        return C0, {"refused": "fewer than three spheres fix no floor plane"}
    focal = 0.5 * (K[0, 0] + K[1, 1])
    hls = _observed_highlights(stack, C0, radius, K, dist, seen)
    # Photos where at least two spheres show a highlight well inside their disc.
    obs = []  # (photo, sphere, ray, sigma_rad)
    for j, picks in enumerate(hls):
        row = []
        for k, h in enumerate(picks):
            if h is None:
                continue
            cv = float(h.normal @ h.view)
            if cv < min_cos_view:
                continue
            r_px = focal * radius / np.linalg.norm(C0[k])
            ray = pixels_to_rays(np.asarray(h.center_px)[None], K, dist)[0]
            row.append((j, k, ray, highlight_sigma(HIGHLIGHT_SIGMA_PX, r_px, cv)))
        if len({k for _, k, _, _ in row}) >= 2:
            obs.extend(row)
    photos = sorted({j for j, _, _, _ in obs})
    if len(photos) < 3:
        return C0, {"refused": f"highlights on two or more spheres in only {len(photos)} photos"}
    pj = {j: i for i, j in enumerate(photos)}
    # Initial lights: the mean reflected direction of each photo's highlights.
    L0 = []
    for j in photos:
        ds = [reflect_camera_rays(ray[None], C0[k], radius)[0][0]
              for jj, k, ray, _ in obs if jj == j]
        L0.append(normalize(np.mean(ds, axis=0)))
    L0 = np.array(L0)
    bases = [tangent_basis(v) for v in L0]
    m0 = C0.mean(axis=0)
    s_max = 0.5 / max(float(np.max(np.linalg.norm(C0 - m0, axis=1))), 1e-9)
    n_s = len(photos) if near else 0
    h_j = np.array([pj[j] for j, _, _, _ in obs])
    h_k = np.array([k for _, k, _, _ in obs])
    h_ray = np.array([r for _, _, r, _ in obs])
    h_sig = np.array([s for _, _, _, s in obs])
    z0 = np.linalg.norm(C0, axis=1)
    sight = C0 / z0[:, None]
    prior_lat = 2.0 * z0 / focal  # 2 px across the line of sight
    prior_dep = np.full(k_n, radius)

    n_ab = 2 * len(photos)

    def unpack(x):
        C = x[:3 * k_n].reshape(k_n, 3)
        ab = x[3 * k_n:3 * k_n + n_ab].reshape(-1, 2)
        L = normalize(L0 + ab[:, :1] * np.array([b[0] for b in bases])
                      + ab[:, 1:] * np.array([b[1] for b in bases]))
        inv = x[3 * k_n + n_ab:] if near else np.zeros(len(photos))
        return C, L, inv

    def residuals(x, sh_rays, sh_j, sh_k, sh_sig):
        C, L, inv = unpack(x)
        res = []
        for k in range(k_n):
            sel = h_k == k
            if sel.any():
                d, _, Q = reflect_camera_rays(h_ray[sel], C[k], radius)
                target = towards_light(L[h_j[sel]], inv[h_j[sel]], Q, m0) if near \
                    else L[h_j[sel]]
                diff = d - target
                e1 = np.array([bases[i][0] for i in h_j[sel]])
                e2 = np.array([bases[i][1] for i in h_j[sel]])
                res.append(np.einsum("ij,ij->i", diff, e1) / h_sig[sel])
                res.append(np.einsum("ij,ij->i", diff, e2) / h_sig[sel])
        if len(sh_rays):
            n, dd = floor_plane(C, radius)
            t = dd / (sh_rays @ n)
            X = sh_rays * t[:, None]
            u = towards_light(L[sh_j], inv[sh_j], X, m0) if near else L[sh_j]
            dist_line = np.linalg.norm(np.cross(X - C[sh_k], u), axis=1)
            res.append((dist_line - radius) / sh_sig)
        off = C - C0
        along = np.einsum("ij,ij->i", off, sight)
        across = off - along[:, None] * sight
        res.append(np.linalg.norm(across, axis=1) / prior_lat)
        res.append(along / prior_dep)
        return np.concatenate(res)

    x = np.concatenate([C0.ravel(), np.zeros(n_ab), np.full(n_s, 0.25 * s_max)])
    col_photo = np.concatenate([np.full(3 * k_n, -1), np.repeat(np.arange(len(photos)), 2),
                                np.arange(n_s)]).astype(np.intp)
    # The robust loss makes a far-off minimum cheap: each round moves a centre by at most two
    # radii (a light by 0.5 rad) from where the round starts.  (Eq. (1)'s glossy depths can be
    # 2.3 R off: a box of 2 R about them kept a black sphere 17 mm deep, and the others with it.)
    step = np.concatenate([np.full(3 * k_n, 2.0 * radius), np.full(n_ab, 0.5)])
    sh_rays = np.zeros((0, 3))
    sh_j = sh_k = np.zeros(0, dtype=int)
    sh_sig = np.zeros(0)
    # The first rounds read the shadows' edges over a longer reach: eq. (1)'s glossy centres
    # put a predicted shadow pixels off its edge (stage seen from 20°: centres 2 px and 14 cm
    # off ended 1–2 cm off with a 3.5 px reach from the start).
    reaches = [10.0, 6.0] + [3.5] * max(1, rounds)
    for reach in reaches:
        C, L, inv = unpack(x)
        n, dd = floor_plane(C, radius)
        rays, js, ks, sig = [], [], [], []
        for j in photos:
            for k in range(k_n):
                light, position = L[pj[j]], None
                if near and inv[pj[j]] > 0:
                    position = m0 + L[pj[j]] / inv[pj[j]]
                    light = normalize(position - C[k])
                pts = shadow_edges(stack[j], C, k, radius, light, n, dd, K, dist, reach,
                                   position=position)
                if len(pts) < 8:
                    continue
                r = pixels_to_rays(pts, K, dist)
                rays.append(r)
                js.append(np.full(len(r), pj[j]))
                ks.append(np.full(len(r), k))
                sig.append(floor_sigma(r, n, dd, focal, SHADOW_SIGMA_PX))
        if rays:
            sh_rays, sh_j, sh_k = np.concatenate(rays), np.concatenate(js), np.concatenate(ks)
            sh_sig = np.concatenate(sig)
        lo, hi = x[:len(step)] - step, x[:len(step)] + step
        if near:  # the inverse distances: anywhere from a distant light to 2 ρ from m
            lo, hi = np.r_[lo, np.zeros(n_s)], np.r_[hi, np.full(n_s, s_max)]
        # Photo j's light moves photo j's residuals only (`grouped_jacobian`).
        row_photo = np.concatenate([np.r_[h_j[h_k == k], h_j[h_k == k]] for k in range(k_n)]
                                   + [sh_j, np.full(2 * k_n, -1)]).astype(np.intp)

        def jacobian(x, *args, lo=lo, hi=hi, row_photo=row_photo):
            return grouped_jacobian(lambda z: residuals(z, *args), x, lo, hi, col_photo,
                                    row_photo)

        sol = least_squares(residuals, x, jac=jacobian, args=(sh_rays, sh_j, sh_k, sh_sig),
                            loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=200,
                            bounds=(lo, hi))
        if not np.all(np.isfinite(sol.x)):
            return C0, {"refused": "the highlight and shadow fit diverged (non-finite centre)"}
        x = sol.x
    C, L, inv = unpack(x)
    r_all = residuals(x, sh_rays, sh_j, sh_k, sh_sig)
    n_h = 2 * len(obs)
    h_rms = float(np.sqrt(np.median(r_all[:n_h] ** 2)))
    # The residuals come sphere by sphere (both components of each of its highlights).
    per_sphere, at = [], 0
    for k in range(k_n):
        m = 2 * int((h_k == k).sum())
        per_sphere.append(float(np.sqrt(np.median(r_all[at:at + m] ** 2))) if m else None)
        at += m
    s_res = r_all[n_h:n_h + len(sh_rays)]
    info.update(photos=len(photos), highlights=len(obs), shadow_points=int(len(sh_rays)),
                highlight_rms=h_rms, highlight_rms_per_sphere=per_sphere,
                shadow_rms_px=float(np.sqrt(np.median(s_res ** 2)) * SHADOW_SIGMA_PX)
                if len(s_res) else None,
                moved_px=[_moved_px(c, c0, focal) for c, c0 in zip(C, C0, strict=True)])
    if near:
        # Each photo's light distance from the centres' mean (None: fitted as distant).
        info["model"] = "near"
        info["light_distances"] = [None if q <= 1e-9 else float(np.linalg.norm(
            L[i] / q + m0 - C.mean(axis=0))) for i, q in enumerate(inv)]
    # Its lights, for the light's size (`refine_glossy_centres`; not a record: popped there).
    info["_lights"] = _FittedLights(photos, pj, L, inv, m0, near)
    if len(sh_rays) < 20 * k_n:
        info["refused"] = f"too few shadow edge points ({len(sh_rays)}) to pin the centres"
        return C0, info
    if h_rms > 4.0:
        # The highlights do not agree on one light per photo (near lights, for the distant fit?).
        info["refused"] = (f"the highlights do not agree on one {'near' if near else 'distant'}"
                           f" light per photo (median residual {h_rms:.1f} standard errors)")
        return C0, info
    return C, info


@dataclass
class _FittedLights:
    """The photos' lights `fit_glossy_centres` found: ``photos`` (stack indices), ``index``
    (photo → row of ``directions``), ``directions`` (P, 3) unit, camera frame,
    ``inverse_distances`` (P,) from ``mean`` (the starting centres' mean; 0: distant), and
    whether they were fitted as ``near`` ones."""

    photos: Sequence[int]
    index: dict
    directions: FloatArray
    inverse_distances: FloatArray
    mean: FloatArray
    near: bool

    def towards(self, j: int, centers: FloatArray) -> tuple[FloatArray, FloatArray | None]:
        """Photo j's light seen from each centre, (K, 3) unit, and its position or None."""
        i = self.index[j]
        if self.near and self.inverse_distances[i] > 0:
            position = self.mean + self.directions[i] / self.inverse_distances[i]
            return np.array([normalize(position - c) for c in centers]), position
        return np.repeat(self.directions[i][None], len(centers), axis=0), None


def _source_spread(stack: NDArray, lights: _FittedLights, C: FloatArray, radius: float,
                   K: NDArray, dist: NDArray | None) -> dict:
    """The light's angular spread (``source_spread_rad``), the image's own edge blur
    (``edge_blur_px``) and the penumbra of the long shadows (``long_shadow_penumbra_px``: at
    the 90th percentile of the edges' sensitivity), from the widths of the shadows' edges at
    the fitted centres and `lights` (`ffls.lights.penumbra`)."""
    from ffls.lights.penumbra import photo_edge_widths, source_spread

    n, dd = floor_plane(C, radius)
    widths, sens = [], []
    for j in lights.photos:
        towards, position = lights.towards(j, C)
        w, g = photo_edge_widths(stack[j], C, radius, towards, n, dd, K, dist, position)
        widths.append(w)
        sens.append(g)
    sens_all = np.concatenate(sens)
    spread, blur = source_spread(np.concatenate(widths), sens_all)
    long = spread * float(np.percentile(sens_all, 90)) if len(sens_all) else 0.0
    return {"source_spread_rad": spread, "edge_blur_px": blur, "long_shadow_penumbra_px": long}


def jsonable(info: dict) -> dict:
    """`refine_glossy_centres`' info with non-finite floats as None (for the JSON caches)."""
    out = {}
    for key, v in info.items():
        if isinstance(v, float) and not np.isfinite(v):
            v = None
        elif isinstance(v, list):
            v = [None if isinstance(q, float) and not np.isfinite(q) else q for q in v]
        out[key] = v
    return out


# The photo-by-photo light (`fit_photo_light`) reads its shadows' edges over these reaches (px),
# round by round: the highlights' light may put a grazing light's long shadow a few pixels off.
PHOTO_REACHES_PX = (6.0, 3.5, 3.5)
# A photo's shadows count when they give at least this many edge points.
MIN_PHOTO_SHADOW_POINTS = 20


@dataclass
class PhotoLight:
    """One photo's light fitted to its glossy highlights and its spheres' shadows.

    Attributes
    ----------
    direction : (3,) float — unit, camera frame: the distant light, or from the centres' mean
        towards `position`.
    position : (3,) float or None — a near light's position, camera frame, capture units.
    highlight_rms : float — median highlight residual, in standard errors.
    shadow_points : int — shadow edge points fitted.
    shadow_rms_px : float or None — their median residual, pixels on the floor.
    refused : str or None — why the fit is not to be used (the highlights' light stands).
    """

    direction: FloatArray
    position: FloatArray | None
    highlight_rms: float
    shadow_points: int
    shadow_rms_px: float | None
    refused: str | None = None


def _highlights_meet(highlights: Sequence[tuple[int, FloatArray, float]], centers: NDArray,
                     radius: float) -> FloatArray | None:
    """Where the highlights' reflected rays meet (camera frame; weighted by 1/σ²,
    `ffls.lights.joint.triangulate`), or None (fewer than two, near-parallel, or behind).

    Why: a near light's fit started from the highlights' mean direction at a guessed distance
    (a quarter of the farthest allowed) found a wrong minimum for a lamp 12° above the floor
    on the tests' analytic stage (1.5° off, 18 % too far, its shadows mostly unmatched) once
    the rim's highlights weighed as their error says (`ffls.lights.glossy.highlight_sigma`)."""
    from ffls.lights.joint import triangulate

    if len(highlights) < 2:
        return None
    origins, dirs = [], []
    for k, ray, _ in highlights:
        d, _, Q = reflect_camera_rays(np.asarray(ray, dtype=np.float64)[None], centers[k], radius)
        origins.append(Q[0])
        dirs.append(d[0])
    w = np.array([1.0 / max(float(sig), 1e-9) ** 2 for _, _, sig in highlights])
    X = triangulate(np.array(origins), np.array(dirs), w)
    return None if X is None or not np.all(np.isfinite(X)) else X


def fit_photo_light(
    read_luminance: Callable[[Sequence[Sequence[float]]], NDArray],
    centers: ArrayLike, radius: float, K: ArrayLike, distortion: ArrayLike | None,
    highlights: Sequence[tuple[int, FloatArray, float]], direction: ArrayLike,
    position: ArrayLike | None = None, near: bool = False,
    shadow_sigma_px: float | None = None, source_spread: float = 0.0,
) -> PhotoLight:
    """One photo's light from its glossy highlights *and* its spheres' shadows on the floor,
    the centres held (`fit_glossy_centres` with one photo and no centre unknown).

    A highlight near a sphere's rim fixes the light poorly (its stated error grows as
    1/(N·V), `ffls.lights.glossy.highlight_sigma`), and a light low over the floor puts every
    highlight there — while its shadows, long on the floor, fix it best.  On 24 photos of the
    generalisation grid's hand-held glossy stage the highlights' light of a lamp 14° above the
    floor was 0.99° off; the centres' fit, which uses both, had it 0.17° off.

    Parameters
    ----------
    read_luminance : callable — given windows (r0, r1, c0, c1), the photo's linear luminance
        (H, W) with at least those windows read (`ffls.imaging.windows.RadianceWindows`).
    centers : (K, 3) float — the spheres' centres, camera frame (three or more: the floor is
        the plane R below them, `ffls.lights.shadows.floor_plane`).
    radius : capture units; K, distortion : the camera.
    highlights : (sphere index, camera ray (3,) through the highlight's sub-pixel centre,
        standard error of its reflected direction in radians), one per glossy sphere used.
    direction : (3,) — the highlights' light (camera frame, unit); position : (3,) or None —
        their triangulated near light.  `near` (or a `position`): the fit has the light's
        inverse distance as a third unknown (0: distant, as in `fit_glossy_centres`).
    shadow_sigma_px : float, optional — a shadow edge point's standard error in pixels
        (default `SHADOW_SIGMA_PX`; the capture's measured one weighs the shadows against the
        highlights as they deserve, `ffls.lights.driver.capture_light_model`).
    source_spread : float — the light's angular spread (radians, `ffls.lights.penumbra`): the
        shadow edge points whose penumbra is wider than a step are left out (`sharp_edges`).

    Returns
    -------
    PhotoLight — ``refused`` set when the shadows are too few or the highlights do not agree
    with the fitted light (then the caller keeps the highlights' light).
    """
    from scipy.optimize import least_squares

    from ffls.lights.penumbra import outline_sensitivity, sharp_edges
    from ffls.lights.shadows import shadow_window

    K = np.asarray(K, dtype=np.float64)
    dist = None if distortion is None else np.asarray(distortion, dtype=np.float64)
    C = np.asarray(centers, dtype=np.float64)
    focal = 0.5 * (K[0, 0] + K[1, 1])
    m = C.mean(axis=0)
    near = near or position is not None
    s_max = 0.5 / max(float(np.max(np.linalg.norm(C - m, axis=1))), 1e-9)
    if position is None and near:
        position = _highlights_meet(highlights, C, radius)
    if position is not None:
        L0 = normalize(np.asarray(position, dtype=np.float64) - m)
        s0 = min(1.0 / float(np.linalg.norm(np.asarray(position) - m)), s_max)
    else:
        L0, s0 = normalize(np.asarray(direction, dtype=np.float64)), (0.25 * s_max if near
                                                                      else 0.0)
    e1, e2 = tangent_basis(L0)
    sigma_px = SHADOW_SIGMA_PX if shadow_sigma_px is None else float(shadow_sigma_px)
    h_k = np.array([k for k, _, _ in highlights], dtype=int)
    h_ray = np.array([r for _, r, _ in highlights], dtype=np.float64).reshape(-1, 3)
    h_sig = np.array([s for _, _, s in highlights], dtype=np.float64)
    n, dd = floor_plane(C, radius)

    def light(x):
        return normalize(L0 + x[0] * e1 + x[1] * e2), (x[2] if near else 0.0)

    def residuals(x, sh_rays, sh_k, sh_sig):
        L, s = light(x)
        res = []
        for k in np.unique(h_k):
            sel = h_k == k
            d, _, Q = reflect_camera_rays(h_ray[sel], C[k], radius)
            diff = d - towards_light(L, s, Q, m)
            res += [diff @ e1 / h_sig[sel], diff @ e2 / h_sig[sel]]
        if len(sh_rays):
            X = sh_rays * (dd / (sh_rays @ n))[:, None]
            u = towards_light(L, s, X, m)
            res.append((np.linalg.norm(np.cross(X - C[sh_k], u), axis=1) - radius) / sh_sig)
        return np.concatenate(res)

    x = np.array([0.0, 0.0, s0] if near else [0.0, 0.0])
    lo = np.array([-0.5, -0.5, 0.0] if near else [-0.5, -0.5])
    hi = np.array([0.5, 0.5, s_max] if near else [0.5, 0.5])
    sh_rays, sh_k, sh_sig = np.zeros((0, 3)), np.zeros(0, dtype=int), np.zeros(0)
    scale = 1.0
    for reach in PHOTO_REACHES_PX:
        L, s = light(x)
        P = m + L / s if s > 1e-12 else None
        lights = [L if P is None else normalize(P - c) for c in C]
        boxes = [shadow_window(c, radius, lk, n, dd, K, dist, margin_px=reach + 4.0,
                               position=P) for c, lk in zip(C, lights, strict=True)]
        image = read_luminance([b for b in boxes if b is not None])
        rays, ks, sig = [], [], []
        for k in range(len(C)):
            pts = shadow_edges(image, C, k, radius, lights[k], n, dd, K, dist, reach,
                               position=P)
            if source_spread > 0 and len(pts):
                outline = outline_sensitivity(C[k], radius, lights[k], n, dd, K, dist,
                                              position=P)
                if outline is not None:
                    pts = pts[sharp_edges(pts, outline, source_spread)]
            if len(pts) < 8:
                continue
            r = pixels_to_rays(pts, K, dist)
            rays.append(r)
            ks.append(np.full(len(r), k))
            sig.append(floor_sigma(r, n, dd, focal, sigma_px))
        if rays:
            sh_rays, sh_k, sh_sig = np.concatenate(rays), np.concatenate(ks), np.concatenate(sig)
        else:
            sh_rays, sh_k, sh_sig = np.zeros((0, 3)), np.zeros(0, dtype=int), np.zeros(0)
        if len(sh_rays) < MIN_PHOTO_SHADOW_POINTS:
            break
        for _ in range(2):
            # The photo's own shadow scatter, when above the capture's, sets its shadows'
            # error (soft or dim edges: feasible weighted least squares, as
            # `ffls.lights.robust.sphere_weights` does for a matte sphere in a photo).
            sol = least_squares(residuals, x, args=(sh_rays, sh_k, sh_sig * scale),
                                loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=100,
                                bounds=(lo, np.maximum(hi, lo + 1e-12)))
            if not np.all(np.isfinite(sol.x)):
                break
            x = np.clip(sol.x, lo, hi)
            s_res = residuals(x, sh_rays, sh_k, sh_sig)[2 * len(h_k):]
            was, scale = scale, max(1.0, float(np.sqrt(np.median(s_res ** 2))) / MEDIAN_ABS)
            if scale <= 1.01 * was:
                break
    L, s = light(x)
    r_all = residuals(x, sh_rays, sh_k, sh_sig)
    n_h = 2 * len(h_k)
    h_rms = float(np.sqrt(np.median(r_all[:n_h] ** 2))) if n_h else float("nan")
    s_res = r_all[n_h:]
    P = m + L / s if s > 1e-12 else None
    out = PhotoLight(direction=L, position=P, highlight_rms=h_rms,
                     shadow_points=int(len(sh_rays)),
                     shadow_rms_px=float(np.sqrt(np.median(s_res ** 2)) * sigma_px)
                     if len(s_res) else None)
    if len(sh_rays) < MIN_PHOTO_SHADOW_POINTS:
        out.refused = f"too few shadow edge points ({len(sh_rays)})"
    elif not np.all(np.isfinite(L)) or not np.isfinite(h_rms):
        out.refused = "the highlight and shadow fit diverged"
    elif h_rms > 4.0:
        out.refused = (f"the highlights disagree with the shadows' light (median residual "
                       f"{h_rms:.1f} standard errors)")
    return out


# A glossy centre fitted to known lights (`fit_glossy_centre_to_lights`) is refused when its
# highlights are seen in fewer photos, or leave a larger median residual (standard errors).
MIN_LIT_PHOTOS = 4
MAX_KNOWN_LIGHT_RMS = 4.0


def fit_glossy_centre_to_lights(
    stack: NDArray, center: ArrayLike, radius: float, K: ArrayLike,
    distortion: ArrayLike | None, directions: ArrayLike,
    positions: Sequence[ArrayLike | None] | None = None, rounds: int = 3,
    min_cos_view: float = 0.3,
) -> tuple[FloatArray, dict]:
    """One glossy sphere's centre fitted to its highlights under lights other spheres measured
    (the matte spheres of a mixed set, ``[spheres] kinds``).

    With the lights unknown, highlights fix glossy centres only relative to one another and the
    spheres' shadows fix the rest (`fit_glossy_centres`, three glossy spheres or more).  With
    each photo's light known, one sphere's highlights fix its centre alone: a centre off by δ
    turns every reflected ray by about 2δ/R, each photo its own way.  Eq. (1) on a glossy
    silhouette puts the centre 2–4 cm too deep (the generalisation grid's mixed row: its two
    glossy spheres then disagreed with the matte ones by 2–26°, and tilted the stage 2°).

    Each round reads the highlight nearest the known light on the sphere where it now stands
    (`ffls.lights.glossy.highlight_candidates`), then fits the centre (robust least squares, the
    residual of a highlight its reflection against the light in units of its standard error,
    a weak prior of 2 px across the line of sight and R along it about where the round
    starts: about eq. (1)'s centre throughout, the prior held the depth, which the highlights
    fix weakly, millimetres towards that start).

    Parameters
    ----------
    stack : N images (H, W) — linear luminance, or anything ``image[rows, cols]`` reads it
        from (`ffls.lights.calibration`); center : (3,) camera frame, eq. (1)'s.
    radius : capture units; K, distortion : the camera.
    directions : (N, 3) — each photo's light, unit, camera frame (NaN: unknown, not used).
    positions : N of (3,) or None — a near light's position (then the direction from each
        highlight's point towards it is the light's), camera frame.

    Returns
    -------
    center : (3,) float — fitted (`center` itself when refused).
    info : dict — ``photos``, ``highlight_rms``, ``moved_px``, ``refused`` (why, when refused).
    """
    from scipy.optimize import least_squares

    from ffls.lights.glossy import glossy_pixels, highlight_candidates

    K = np.asarray(K, dtype=np.float64)
    dist = None if distortion is None else np.asarray(distortion, dtype=np.float64)
    C0 = np.asarray(center, dtype=np.float64)
    D = np.asarray(directions, dtype=np.float64)
    P = [None if p is None else np.asarray(p, dtype=np.float64)
         for p in (positions or [None] * len(D))]
    focal = 0.5 * (K[0, 0] + K[1, 1])
    z0 = float(np.linalg.norm(C0))
    sight = C0 / z0

    def light_at(j: int, Q: FloatArray) -> FloatArray:
        return D[j] if P[j] is None else normalize(P[j] - Q)

    C = C0.copy()
    info: dict = {}
    for _ in range(rounds):
        sp = glossy_pixels(C, radius, K, dist, tuple(stack[0].shape[:2]))
        rays, js, sig = [], [], []
        for j in range(len(stack)):
            if not np.all(np.isfinite(D[j])) or len(sp) < 10:
                continue
            y = np.asarray(stack[j][sp.rows, sp.cols], dtype=np.float64)
            cands = [h for h in highlight_candidates(y, np.zeros(len(y), bool), sp, C, radius,
                                                     K, dist)
                     if float(h.normal @ h.view) >= min_cos_view]
            if not cands:
                continue
            h = min(cands, key=lambda h: float(np.arccos(np.clip(
                h.direction @ light_at(j, h.point), -1.0, 1.0))))
            rays.append(pixels_to_rays(np.asarray(h.center_px)[None], K, dist)[0])
            js.append(j)
            sig.append(h.sigma_rad)
        if len(rays) < MIN_LIT_PHOTOS:
            return C0, {"photos": len(rays),
                        "refused": f"a highlight under a known light in only {len(rays)} photos"}
        R_ = np.array(rays)
        J_ = np.array(js)
        S_ = np.array(sig)

        start = C.copy()

        def residuals(c, R_=R_, J_=J_, S_=S_, start=start):
            d, _, Q = reflect_camera_rays(R_, c, radius)
            target = np.array([light_at(j, q) for j, q in zip(J_, Q, strict=True)])
            diff = d - target
            e1 = normalize(np.cross(target, sight))
            e2 = np.cross(target, e1)
            off = c - start
            along = float(off @ sight)
            across = np.linalg.norm(off - along * sight)
            return np.r_[np.einsum("ij,ij->i", diff, e1) / S_,
                         np.einsum("ij,ij->i", diff, e2) / S_,
                         across / (2.0 * z0 / focal), along / radius]

        sol = least_squares(residuals, C, loss="soft_l1", f_scale=3.0, x_scale="jac",
                            max_nfev=200, bounds=(C - 2.0 * radius, C + 2.0 * radius))
        if not np.all(np.isfinite(sol.x)):
            return C0, {"refused": "the fit to the known lights diverged (non-finite centre)"}
        C = sol.x
        r_h = residuals(C)[:2 * len(R_)]
        info = {"photos": len(R_), "highlight_rms": float(np.sqrt(np.median(r_h ** 2)))}
    info["moved_px"] = _moved_px(C, C0, focal)
    if info["highlight_rms"] > MAX_KNOWN_LIGHT_RMS:
        info["refused"] = (f"its highlights disagree with the known lights (median residual "
                           f"{info['highlight_rms']:.1f} standard errors)")
        return C0, info
    return C, info
