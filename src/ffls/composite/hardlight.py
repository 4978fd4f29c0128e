"""A hard light's cast shadow placed between the captured directions (shadow carving).

A capture of N directional lights relights a map by giving every texel to the photos near its
direction (`ffls.relight.weights`).  A small bright source — a sun 2° across — between the
captured directions then casts the shadow of the nearest photo (box filter: shorter and turned,
since the lights are ~10° apart at N = 200) or a blend of three shadows (linear filter): the
relit shadow is in the wrong place, and differential rendering copies it onto the background.

Here such a source is handled apart from the rest of the map (``ffls composite --hard-light
carve``):

1. **Split** (`split_concentrated`): texels much brighter than the map's median whose connected
   group covers less solid angle than one capture cell (2π / N) are the hard light; the rest of
   the map is relit as before.  Each group becomes a uniform disc with its energy, centroid and
   second moment (`source_discs`), sampled by `ffls.relight.smooth.disc_samples`.
2. **Shadow ratios**: outside the object's matte every pixel shows the table, the plane
   z = −R of the stage frame (R the spheres' radius: they stand on it), and the ratio of the
   object photo to the surface under the same light, r_i = O_i / Ŝ_i, is ≈ 1 where light i
   reaches the table and ≈ the bounced fraction in the object's shadow.  Pixels where the
   surface capture itself is dark (a calibration sphere's shadow) or hidden (the spheres, the
   object) measure nothing.
3. **Carving** (`carve_hull`): the object is the set of points whose camera projection lies in
   its matte (the visual hull, Laurentini 1994) and whose shadow on the plane under every
   light i, ``g = p − (p_z − z₀) · ω_i / ω_i,z``, is not a lit table pixel — shadow carving
   (Savarese, Andreetto, Rushmeier, Bernardini & Perona 2007, "3D reconstruction by shadow
   carving: theory and practical evaluation", IJCV 71): a point that lets light through to the
   table cannot be part of the object.  Table points the camera does not see carve nothing.
4. **The hard light's ratio** (`warp_ratios`): for each sample direction ω of the source and
   each table pixel g, the ray g + tω is marched through the hull.  If it hits the hull at p,
   g is in the source's shadow, and its ratio is read in each of the three photos around ω at
   the shadow of the *same point* p under their light (so the bounced light in the shadow
   comes along); if it misses, g is lit and takes their lit level there.  The three are
   blended with ω's barycentric coordinates (`ffls.relight.weights.interpolation_weights`) —
   the image morph of Chen & Williams 1993 with the correspondence given by the hull instead
   of an optical flow.  Samples cycle through sub-pixel points, so edges are antialiased.
5. **The terms** (`hard_light_terms`): on the table the object − surface difference under the
   source is ``Ŝ_clean · (r − 1)``, with Ŝ_clean the table under the source without the
   spheres' shadows (a per-pixel median over the photos, normalised per photo: a sphere
   shades a pixel in few of them); on the object itself the three photos are interpolated
   linearly (its self-shadows are not placed: the hull is too coarse on the object's own
   surfaces to say which of them a point shadows).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls import conventions as cv
from ffls.relight.envmap import EnvMap

DEFAULT_RADIANCE_RATIO = 20.0
DEFAULT_LIT_RATIO = 0.6
VOXEL_PER_PIXEL = 1.5


# --------------------------------------------------------------------------------------------
# 1. The split
# --------------------------------------------------------------------------------------------


@dataclass
class HardLight:
    """The concentrated part of a light map.

    Attributes
    ----------
    directions : (T, 3) float64 — its texels' unit directions, stage frame.
    energy : (T, 3) float64 — their radiance × solid angle (RGB).
    solid_angles : (T,) float64 — steradians.
    group : (T,) int — which source (connected group of texels) each texel belongs to.
    rest : EnvMap — the map with those texels set to zero.
    fraction : float — the hard light's share of the map's (upper hemisphere) energy.
    """

    directions: NDArray[np.float64]
    energy: NDArray[np.float64]
    solid_angles: NDArray[np.float64]
    group: NDArray[np.int64]
    rest: EnvMap
    fraction: float


def split_concentrated(env: EnvMap, max_solid_angle: float,
                       radiance_ratio: float = DEFAULT_RADIANCE_RATIO,
                       domain: str = "upper") -> HardLight:
    """Split `env` into its small bright sources and the rest.

    A texel belongs to a hard light when its radiance (RGB sum) exceeds `radiance_ratio` × the
    median over the domain and its 8-connected group of such texels subtends less than
    `max_solid_angle` (e.g. one capture cell, 2π / N, so that only sources the capture cannot
    resolve are taken out; a ceiling panel larger than a cell stays in the map).

    Parameters
    ----------
    env : the light map (any layout; groups are found in its pixel grid).
    max_solid_angle : steradians.
    """
    from scipy import ndimage

    frac = env.domain_mask(domain)
    lum = env.pixels.sum(axis=-1) * (frac > 0)
    inside = lum[frac > 0]
    med = float(np.median(inside)) if inside.size else 0.0
    bright = lum > radiance_ratio * max(med, 1e-12)
    labels, n = ndimage.label(bright, structure=np.ones((3, 3)))
    omega = env.solid_angles * frac
    keep = np.zeros_like(bright)
    if n:
        area = ndimage.sum(omega, labels, index=np.arange(1, n + 1))
        small = np.flatnonzero(area < max_solid_angle) + 1
        keep = np.isin(labels, small)
    energy = env.pixels.astype(np.float64) * omega[..., None]
    total = float(energy.sum())
    rest_px = env.pixels.copy()
    rest_px[keep] = 0.0
    rest = dataclasses.replace(env, pixels=rest_px)
    e = energy[keep]
    _, group = np.unique(labels[keep], return_inverse=True)
    return HardLight(env.directions[keep].copy(), e, omega[keep].copy(), group.ravel(), rest,
                     float(e.sum() / total) if total > 0 else 0.0)


# --------------------------------------------------------------------------------------------
# 2. The table plane
# --------------------------------------------------------------------------------------------


@dataclass
class Plane:
    """The table seen by the camera.

    Attributes
    ----------
    z : float — the table's height in the stage frame (capture units).
    points : (H, W, 3) float64 — the table point seen at each pixel, stage frame (NaN where the
        pixel's ray does not reach the table in front of the camera).
    K : (3, 3) camera matrix; stage : the stage frame; distortion : (5,) or None.
    """

    z: float
    points: NDArray[np.float64]
    K: NDArray[np.float64]
    stage: cv.StageFrame
    distortion: NDArray[np.float64] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.points.shape[0]), int(self.points.shape[1])

    def points_at(self, pixels: NDArray[np.int64], offset: tuple[float, float] = (0.0, 0.0)
                  ) -> NDArray[np.float64]:
        """(M, 3) table points seen at flat pixel indices `pixels`, shifted by a sub-pixel
        `offset` (du, dv) in pixels (NaN where the ray misses the table)."""
        if offset == (0.0, 0.0):
            return self.points.reshape(-1, 3)[pixels]
        h, w = self.shape
        v, u = np.divmod(np.asarray(pixels, dtype=np.int64), w)
        uv = np.stack([u + offset[0], v + offset[1]], axis=1).astype(np.float64)
        d = self.stage.directions_to_stage(cv.pixels_to_rays(uv, self.K, self.distortion))
        c = self.stage.camera_center_stage
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.z - c[2]) / d[:, 2]
        pts = c[None] + t[:, None] * d
        pts[~(t > 0)] = np.nan
        return pts

    def to_pixels(self, points_stage: ArrayLike) -> NDArray[np.float64]:
        """(..., 3) stage points → (..., 2) image coordinates (u, v) in pixels."""
        p = np.asarray(points_stage, dtype=np.float64)
        cam = self.stage.points_to_camera(p.reshape(-1, 3))
        uv = cv.rays_to_pixels(cam, self.K, self.distortion)
        uv[cam[:, 2] <= 0] = np.nan
        return uv.reshape(p.shape[:-1] + (2,))


def table_plane(K: ArrayLike, stage: cv.StageFrame, size: tuple[int, int], z: float,
                distortion: ArrayLike | None = None) -> Plane:
    """The table plane z = `z` (stage frame) intersected with every pixel's ray.

    Parameters
    ----------
    size : (width, height) in pixels.
    """
    w, h = int(size[0]), int(size[1])
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = cv.pixels_to_rays(np.stack([uu.ravel(), vv.ravel()], axis=1), K, distortion)
    d = stage.directions_to_stage(rays)
    c = stage.camera_center_stage
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - c[2]) / d[:, 2]
    pts = c[None] + t[:, None] * d
    pts[~(t > 0)] = np.nan
    return Plane(float(z), pts.reshape(h, w, 3), np.asarray(K, float), stage,
                 None if distortion is None else np.asarray(distortion, float))


def sample_nearest(image: NDArray, uv: NDArray, fill: float) -> NDArray:
    """`image` (H, W, ...) at the nearest pixel of (..., 2) coordinates; `fill` off the image."""
    h, w = image.shape[:2]
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v)
    iu = np.where(ok, np.rint(np.where(ok, u, 0)), -1).astype(np.int64)
    iv = np.where(ok, np.rint(np.where(ok, v, 0)), -1).astype(np.int64)
    ok &= (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    out = np.full(u.shape + image.shape[2:], fill, dtype=np.result_type(image, np.float32))
    out[ok] = image[iv[ok], iu[ok]]
    return out


def sample_floor(mask: NDArray[np.bool_], uv: NDArray) -> NDArray[np.bool_]:
    """Whether all four pixels around each (..., 2) point are set in `mask` (H, W): the point
    lies inside the set's pixel centres, not merely nearest to one (False off the image)."""
    h, w = mask.shape
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    iu = np.floor(np.where(ok, u, 0)).astype(np.int64)
    iv = np.floor(np.where(ok, v, 0)).astype(np.int64)
    return ok & mask[iv, iu] & mask[iv, iu + 1] & mask[iv + 1, iu] & mask[iv + 1, iu + 1]


def sample_bilinear(image: NDArray, uv: NDArray, fill: float) -> NDArray:
    """`image` (H, W) or (H, W, C) bilinearly at (..., 2) pixel coordinates; `fill` off it."""
    h, w = image.shape[:2]
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u0 = np.clip(np.floor(np.where(ok, u, 0)), 0, max(w - 2, 0)).astype(np.int64)
    v0 = np.clip(np.floor(np.where(ok, v, 0)), 0, max(h - 2, 0)).astype(np.int64)
    fu = np.where(ok, u, 0) - u0
    fv = np.where(ok, v, 0) - v0
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    if image.ndim == 3:
        fu, fv = fu[..., None], fv[..., None]
    out = ((1 - fu) * (1 - fv) * image[v0, u0] + fu * (1 - fv) * image[v0, u1]
           + (1 - fu) * fv * image[v1, u0] + fu * fv * image[v1, u1])
    okb = ok[..., None] if image.ndim == 3 else ok
    return np.where(okb, out, fill)


# --------------------------------------------------------------------------------------------
# 3. Shadow carving
# --------------------------------------------------------------------------------------------


@dataclass
class Hull:
    """A voxel hull above the table.

    Attributes
    ----------
    occupied : (NX, NY, NZ) bool.
    origin : (3,) float — stage coordinates of voxel (0, 0, 0)'s centre.
    voxel : float — edge length (capture units).
    """

    occupied: NDArray[np.bool_]
    origin: NDArray[np.float64]
    voxel: float

    def centres(self, index: NDArray[np.int64]) -> NDArray[np.float64]:
        """(M, 3) stage coordinates of voxels (M, 3) integer indices."""
        return self.origin[None] + index * self.voxel

    @property
    def top(self) -> float:
        """Height (stage z) above which no voxel is occupied."""
        nz = np.flatnonzero(self.occupied.any(axis=(0, 1)))
        return float(self.origin[2] + (nz[-1] + 0.5) * self.voxel) if nz.size else \
            float(self.origin[2])

    def lookup(self, points: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(..., 3) stage points → whether the voxel containing each is occupied."""
        idx = np.rint((points - self.origin) / self.voxel).astype(np.int64)
        shape = np.array(self.occupied.shape)
        ok = np.all((idx >= 0) & (idx < shape), axis=-1)
        out = np.zeros(points.shape[:-1], dtype=bool)
        i = idx[ok]
        out[ok] = self.occupied[i[:, 0], i[:, 1], i[:, 2]]
        return out


def lit_masks(ratios: NDArray, known: NDArray[np.bool_], lit_ratio: float = DEFAULT_LIT_RATIO,
              erode_px: int = 0) -> NDArray[np.bool_]:
    """(N, H, W) bool — table pixels that light i reaches.

    A pixel is lit when its ratio O_i / Ŝ_i exceeds `lit_ratio` and so do all pixels within
    `erode_px` (for noisy photos: one noisy pixel inside a shadow would carve a line of the
    object away; the erosion makes the hull that much too fat instead — measured on the
    benchmark's 32-spp renders, no erosion is better).

    Parameters
    ----------
    ratios : (N, H, W) — r_i on the table.
    known : (N, H, W) or (H, W) bool — where r_i says something about the table.
    """
    from scipy import ndimage

    lit = (ratios > lit_ratio) & known
    if erode_px > 0:
        st = np.ones((1, 2 * erode_px + 1, 2 * erode_px + 1), dtype=bool)
        lit = ndimage.binary_erosion(lit, structure=st, border_value=1)
    return lit


def carve_hull(plane: Plane, matte: NDArray, directions: ArrayLike, lit: NDArray[np.bool_],
               voxel: float | None = None, max_height: float | None = None,
               min_elevation_deg: float = 3.0, tolerance_deg: float = 0.0,
               votes: int = 1) -> Hull:
    """The object as the points in the camera's matte cone that shade no lit table pixel.

    Parameters
    ----------
    plane : the table (`table_plane`).
    matte : (H, W) — the object's matte; its cone is the pixels with α > 0.5.
    directions : (N, 3) — unit light directions of the photos, stage frame.
    lit : (N, H, W) bool — `lit_masks`; a point is carved when its shadow falls between four
        lit pixel centres (`sample_floor`), so the hull errs on the fat side, by < 1 pixel.
    voxel : edge of the voxels (capture units; default `VOXEL_PER_PIXEL` × the table's
        pixel spacing, so the hull resolves what the photos do).
    max_height : highest point considered above the table (default: ¾ of the camera's height
        above it).
    tolerance_deg : the lights' direction error: a light carves a point only where its
        shadow would stay on lit table pixels if the light were that much off (`_survivors`).
    votes : lights that must agree before a point is carved (1: any; more resists a few
        lights with gross direction errors).

    Returns
    -------
    Hull
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if voxel is None:
        voxel = VOXEL_PER_PIXEL * _ground_sample_distance(plane)
    use = d[:, 2] > np.sin(np.radians(min_elevation_deg))
    d, lit = d[use], lit[use]
    cam = plane.stage.camera_center_stage
    if max_height is None:
        max_height = 0.75 * (cam[2] - plane.z)
    inside = np.asarray(matte) > 0.5
    # The matte cone's extent: its pixels' rays between the table and max_height.
    pts = plane.points[inside]
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        raise ValueError("the matte covers no pixel whose ray reaches the table")
    s = (max_height / (cam[2] - plane.z))
    top = pts + s * (cam[None] - pts)  # the same rays at height z + max_height
    ends = np.vstack([pts, top])
    lo = ends.min(axis=0)
    hi = ends.max(axis=0)
    lo[2], hi[2] = plane.z, plane.z + max_height

    depth = None
    if tolerance_deg > 0:
        from scipy import ndimage

        depth = np.stack([ndimage.distance_transform_edt(m) for m in lit]).astype(np.float32)
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(np.int64), 1)
    origin = lo + voxel / 2
    occ = np.zeros(tuple(shape), dtype=bool)
    # Slab by slab in x: the camera cone first (cheap, removes most), then every light.
    nyz = int(shape[1] * shape[2])
    yz = np.indices(shape[1:]).reshape(2, -1).T
    for x0 in range(0, int(shape[0]), max(1, (1 << 19) // max(nyz, 1))):
        xs = np.arange(x0, min(int(shape[0]), x0 + max(1, (1 << 19) // max(nyz, 1))))
        grid = np.concatenate([np.repeat(xs, nyz)[:, None], np.tile(yz, (len(xs), 1))], axis=1)
        alive = _survivors(plane, grid, origin, voxel, inside, d, lit, depth,
                           np.radians(tolerance_deg), votes)
        occ[alive[:, 0], alive[:, 1], alive[:, 2]] = True
    return Hull(occ, origin, float(voxel))


def _survivors(plane: Plane, grid: NDArray[np.int64], origin: NDArray, step: float,
               cone: NDArray[np.bool_], directions: NDArray, lit: NDArray[np.bool_],
               depth: NDArray | None = None, tolerance_rad: float = 0.0, votes: int = 1,
               chunk: int = 1 << 18) -> NDArray[np.int64]:
    """The voxels (M, 3) of `grid` inside the camera `cone` whose shadow lands on a `lit`
    pixel under fewer than `votes` lights.

    With `tolerance_rad` > 0 a light carves only where its shadow point lies deeper inside
    the lit region (`depth`, pixels to the nearest unlit one) than a direction error of that
    size moves it: ``h · δ / sin² e`` on the table for a point h above it and a light e up.
    """
    keep = []
    gsd = max(_ground_sample_distance(plane), 1e-12)
    for s0 in range(0, len(grid), chunk):
        gi = grid[s0:s0 + chunk]
        p = origin + gi * step
        alive = np.flatnonzero(sample_nearest(cone, plane.to_pixels(p), 0.0).astype(bool)
                               & (p[:, 2] >= plane.z))
        count = np.zeros(len(alive), dtype=np.int64)
        for i in range(len(directions)):
            if not alive.size:
                break
            q = p[alive]
            h = q[:, 2] - plane.z
            g = q - (h / directions[i, 2])[:, None] * directions[i][None]
            uv = plane.to_pixels(g)
            hit = sample_floor(lit[i], uv)
            if tolerance_rad > 0 and depth is not None:
                need = h * tolerance_rad / directions[i, 2] ** 2 / gsd
                hit &= sample_nearest(depth[i], uv, 0.0) > need
            count += hit
            out = count >= votes
            alive, count = alive[~out], count[~out]
        keep.append(gi[alive])
    return np.concatenate(keep) if keep else np.zeros((0, 3), dtype=np.int64)


def _ground_sample_distance(plane: Plane) -> float:
    """Median distance (capture units) between horizontally adjacent pixels' table points."""
    p = plane.points
    step = np.linalg.norm(p[:, 1:] - p[:, :-1], axis=-1)
    step = step[np.isfinite(step)]
    return float(np.median(step)) if step.size else 0.0


# --------------------------------------------------------------------------------------------
# 4. The hard light's ratio
# --------------------------------------------------------------------------------------------


def first_hits(hull: Hull, starts: NDArray[np.float64], direction: NDArray[np.float64],
               chunk: int = 1 << 15) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """March rays ``start + t·direction`` (t > 0) through the hull.

    Returns
    -------
    hit : (M,) bool — whether each ray meets an occupied voxel below the hull's top.
    point : (M, 3) float — the first occupied sample (NaN when no hit).
    """
    d = np.asarray(direction, dtype=np.float64)
    starts = np.asarray(starts, dtype=np.float64)
    height = hull.top - starts[:, 2]
    tmax = np.max(height) / max(d[2], 1e-6)
    step = 0.5 * hull.voxel
    ts = np.arange(step, tmax + step, step)
    hit = np.zeros(len(starts), dtype=bool)
    point = np.full((len(starts), 3), np.nan)
    for s0 in range(0, len(starts), chunk):
        sl = slice(s0, s0 + chunk)
        st = starts[sl]
        todo = np.arange(len(st))
        found = np.full(len(st), -1, dtype=np.int64)
        for j, t in enumerate(ts):
            if not todo.size:
                break
            q = st[todo] + t * d
            occ = hull.lookup(q)
            found[todo[occ]] = j
            todo = todo[~occ & (q[:, 2] <= hull.top)]
        got = found >= 0
        hit[sl] = got
        pt = np.full((len(st), 3), np.nan)
        pt[got] = st[got] + ts[found[got]][:, None] * d
        point[sl] = pt
    return hit, point


def fill_from(values: NDArray, have: NDArray[np.bool_], sigmas=(3.0, 8.0, 24.0, 64.0),
              default: float = 1.0) -> NDArray[np.float32]:
    """(H, W, C) `values` where `have`, elsewhere their Gaussian-weighted mean nearby
    (normalised convolution, Knutsson & Westin 1993), widening through `sigmas`; `default`
    where nothing is near at all."""
    from scipy import ndimage

    v = np.asarray(values, dtype=np.float64)
    m = np.asarray(have, dtype=np.float64)
    out = np.where(have[..., None], v, np.nan)
    for sg in sigmas:
        todo = np.isnan(out[..., 0])
        if not todo.any():
            break
        den = ndimage.gaussian_filter(m, sg)
        for c in range(v.shape[-1]):
            num = ndimage.gaussian_filter(v[..., c] * m, sg)
            ok = todo & (den > 1e-3)
            out[..., c][ok] = num[ok] / den[ok]
    out[np.isnan(out)] = default
    return out.astype(np.float32)


def shade_masks(ratios: NDArray, known: NDArray[np.bool_], lit_ratio: float = DEFAULT_LIT_RATIO,
                erode_px: int = 1) -> NDArray[np.bool_]:
    """(N, H, W) bool — table pixels certainly inside a shadow of light i: ratio below
    `lit_ratio` here and within `erode_px` (the shadow's level without its rim)."""
    from scipy import ndimage

    dark = (ratios < lit_ratio) & known
    if erode_px > 0:
        st = np.ones((1, 2 * erode_px + 1, 2 * erode_px + 1), dtype=bool)
        dark = ndimage.binary_erosion(dark, structure=st, border_value=1)
    return dark


@dataclass
class RatioPhoto:
    """One photo's table ratio r_k = O_k / Ŝ_k with what `warp_ratios` reads of it.

    Attributes
    ----------
    direction : (3,) unit light direction, stage frame.
    ratio : (H, W, 3) float32 — r_k where measured (1 elsewhere).
    lit, shade : (H, W) bool — where light k certainly reaches / misses the table.
    bright, dark : (H, W, 3) float32 — r_k smoothed within the lit (shadowed) pixels and
        filled from around elsewhere (`fill_from`): the level to read where a pixel is lit
        (shadowed) but not measured, and — smoothed — where it is.
    """

    direction: NDArray[np.float64]
    ratio: NDArray[np.float32]
    lit: NDArray[np.bool_]
    shade: NDArray[np.bool_]
    bright: NDArray[np.float32]
    dark: NDArray[np.float32]


def ratio_photo(direction: ArrayLike, ratio: NDArray, lit: NDArray[np.bool_],
                shade: NDArray[np.bool_], smooth_px: float = 1.0) -> RatioPhoto:
    """A `RatioPhoto`; `smooth_px` is the Gaussian σ of the smoothing within each class (the
    ratio is smooth inside a shadow and outside it, so this removes the photos' noise without
    moving the shadow's edge, which the hull places)."""
    sig = (smooth_px, 3.0, 8.0, 24.0, 64.0) if smooth_px > 0 else (3.0, 8.0, 24.0, 64.0)
    bright = fill_from(ratio, lit, sig, default=1.0)
    dark = fill_from(ratio, shade, sig, default=0.0)
    if smooth_px > 0:  # fill_from keeps measured values: smooth them in their class
        from scipy import ndimage

        for img, m in ((bright, lit), (dark, shade)):
            den = ndimage.gaussian_filter(m.astype(np.float64), smooth_px)
            for c in range(3):
                num = ndimage.gaussian_filter(np.where(m, ratio[..., c], 0.0), smooth_px)
                ok = m & (den > 1e-3)
                img[..., c][ok] = (num[ok] / den[ok]).astype(np.float32)
    return RatioPhoto(np.asarray(direction, float), np.asarray(ratio, np.float32), lit, shade,
                      bright, dark)


def shadow_region(plane: Plane, hull: Hull, direction: ArrayLike,
                  margin_px: int = 3) -> NDArray[np.bool_]:
    """(H, W) bool — pixels whose table point the hull may shade from `direction`: its voxels
    projected along the direction onto the table, grown by their footprint and `margin_px`."""
    from scipy import ndimage

    h, w = plane.shape
    out = np.zeros((h, w), dtype=bool)
    idx = np.argwhere(hull.occupied)
    if not len(idx):
        return out
    d = np.asarray(direction, dtype=np.float64)
    q = hull.centres(idx)
    g = q - ((q[:, 2] - plane.z) / max(d[2], 1e-6))[:, None] * d[None]
    uv = np.rint(plane.to_pixels(g))
    ok = np.all(np.isfinite(uv), axis=1)
    uv = uv[ok].astype(np.int64)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    out[uv[ok, 1], uv[ok, 0]] = True
    grow = int(np.ceil(hull.voxel / max(_ground_sample_distance(plane), 1e-12))) + margin_px
    return ndimage.binary_dilation(out, iterations=grow)


def warp_ratios(plane: Plane, hull: Hull, photos: list[RatioPhoto], shares: ArrayLike,
                direction: ArrayLike, region: NDArray[np.bool_],
                offset: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.float32]:
    """(H, W, 3) ratio r(ω) of the object to the surface under one direction ω (module
    docstring, step 4); 1 outside `region`.

    Parameters
    ----------
    photos : the three photos around ω (`ratio_photo`); shares : (3,) their barycentric
        coordinates.
    region : (H, W) bool — table pixels to compute.
    offset : sub-pixel point (du, dv) of each pixel whose table point is tested (pixels are
        areas: the samples of a source cycle through a few offsets, which antialiases the
        shadow's edge).
    """
    h, w = plane.shape
    out = np.ones((h, w, 3), dtype=np.float32)
    pix = np.flatnonzero(region.ravel())
    if not pix.size:
        return out
    g = plane.points_at(pix, offset)
    fin = np.all(np.isfinite(g), axis=1)
    g = np.where(fin[:, None], g, plane.points.reshape(-1, 3)[pix])
    hit, p = first_hits(hull, g, np.asarray(direction, float))
    acc = np.zeros((len(pix), 3))
    b = np.asarray(shares, dtype=np.float64)
    for ph, bk in zip(photos, b, strict=True):
        if bk <= 0:
            continue
        val = np.empty((len(pix), 3))
        # In the source's shadow: light k's ratio at the shadow of the same hull point (its
        # smoothed shadow level; filled from around where that point is not seen).
        if hit.any():
            q = p[hit]
            dk = ph.direction
            gk = q - ((q[:, 2] - plane.z) / dk[2])[:, None] * dk[None]
            meas = sample_bilinear(ph.dark, plane.to_pixels(gk), np.nan)
            fill = float(np.median(ph.dark[ph.shade])) if ph.shade.any() else 0.0
            val[hit] = np.where(np.isfinite(meas), meas, fill)
        # Lit by the source: light k's lit level here.
        nh = ~hit
        val[nh] = ph.bright.reshape(-1, 3)[pix[nh]]
        acc += bk * val
    out.reshape(-1, 3)[pix] = acc / max(float(b[b > 0].sum()), 1e-12)
    return out


@dataclass
class Source:
    """One hard light as a disc: centre (3,), angular radius (degrees), energy (3,) = ∫ L dΩ."""

    centre: NDArray[np.float64]
    radius_deg: float
    energy: NDArray[np.float64]


def source_discs(light: HardLight) -> list[Source]:
    """Each group of texels as a uniform disc with the same energy, centroid and spread.

    The map's texels are coarser than a sun, so the disc is estimated from them: its centre
    is the energy-weighted mean direction, and its radius ρ from the energy-weighted second
    moment of the texel centres about it, σ², less what grouping into texels adds to it
    (Sheppard's correction, Δ²/12 per axis for texels of solid angle Δ²): a uniform disc
    has a second moment ρ²/2.
    """
    out = []
    for g in np.unique(light.group):
        sel = light.group == g
        d, e, om = light.directions[sel], light.energy[sel], light.solid_angles[sel]
        wt = e.sum(axis=1)
        c = cv.normalize(wt @ d)
        theta2 = np.radians(cv.angle_between_deg(d, c[None])) ** 2
        tot = max(float(wt.sum()), 1e-300)
        second = max(float(wt @ theta2) / tot - float(wt @ (om / 6.0)) / tot, 0.0)
        out.append(Source(c, float(np.degrees(np.sqrt(2.0 * second))), e.sum(axis=0)))
    return out


def source_samples(light: HardLight, count: int = 32
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Directions (S, 3) filling each source's disc (`source_discs`) and their energies (S, 3)."""
    from ffls.relight.smooth import disc_samples

    dirs, energy = [], []
    for src in source_discs(light):
        d, om = disc_samples(src.centre, max(src.radius_deg, 1e-3), count)
        dirs.append(d)
        energy.append(np.repeat(src.energy[None] / count, count, axis=0))
    return np.concatenate(dirs), np.concatenate(energy)


# --------------------------------------------------------------------------------------------
# 5. All of it for two fields
# --------------------------------------------------------------------------------------------


@dataclass
class HardLightTerms:
    """The hard light's share of both relit images (add them to the rest of the map's).

    Attributes
    ----------
    relit_object, relit_surface : (H, W, 3) float32 — the object and the surface under the
        hard light alone; outside the matte ``relit_object − relit_surface`` is the warped
        shadow term ``Ŝ_clean · (r − 1)``.
    light : HardLight — the split (its `rest` is the map to relight as before).
    hull : Hull — the carved object.
    photos : list of int — the object photos (positions in the accepted lights) used.
    """

    relit_object: NDArray[np.float32]
    relit_surface: NDArray[np.float32]
    light: HardLight
    hull: Hull
    photos: list[int]


def table_mask(plane: Plane, matte: NDArray, circles: ArrayLike | None,
               grow_px: int = 2) -> NDArray[np.bool_]:
    """(H, W) bool — pixels that show the table: their ray reaches it, outside the object's
    matte (α > 0.02, grown by `grow_px`) and the calibration spheres' circles."""
    from scipy import ndimage

    from ffls.composite.differential import outside_circles

    h, w = plane.shape
    out = np.all(np.isfinite(plane.points), axis=-1)
    obj = np.asarray(matte) > 0.02
    if grow_px > 0:  # (iterations=0 would dilate until nothing changes)
        obj = ndimage.binary_dilation(obj, iterations=grow_px)
    out &= ~obj
    if circles is not None and len(circles):
        out &= outside_circles(circles, (w, h)) > 0.5
    return out


def hard_light_terms(env: EnvMap, object_field, object_index: NDArray[np.int64],
                     object_directions: ArrayLike, surface_field, surface_weights: NDArray,
                     object_irradiance: ArrayLike | None, matte: NDArray, plane: Plane,
                     circles: ArrayLike | None = None, domain: str = "upper",
                     voxel: float | None = None, lit_ratio: float = DEFAULT_LIT_RATIO,
                     radiance_ratio: float = DEFAULT_RADIANCE_RATIO,
                     samples: int = 32, smooth_px: float = 1.0, antialias: bool = True,
                     tolerance_deg: float = 0.0, votes: int = 1,
                     chunk: int = 16) -> HardLightTerms | None:
    """Split off `env`'s hard light and relight it by shadow carving (module docstring).

    Parameters
    ----------
    object_field : ReflectanceField; object_index : (N,) field positions of the accepted
        object photos, with their light directions (N, 3) and irradiance (N,) or None.
    surface_field : the surface capture's field; surface_weights : (N, N_S_field) — the
        surface image under object light i is ``Σ_j surface_weights[i, j] · S_j``
        (`ffls.composite.matte.surface_prediction_weights`, in object photo i's exposure).
    matte : (H, W) — the object's α.
    plane : the table (`table_plane`); circles : (K, 3) spheres' image circles or None.

    Returns
    -------
    HardLightTerms, or None when the map has no hard light.
    """
    from ffls.relight.combine import relight_field
    from ffls.relight.weights import interpolation_weights, triangulate

    dirs = np.asarray(object_directions, dtype=np.float64).reshape(-1, 3)
    n = len(dirs)
    light = split_concentrated(env, 2 * np.pi / max(n, 1), radiance_ratio, domain)
    if not len(light.directions):
        return None
    inv_e = (np.ones(n) if object_irradiance is None
             else 1.0 / np.asarray(object_irradiance, dtype=np.float64).reshape(-1))
    base = table_mask(plane, matte, circles)
    h, w = plane.shape
    o_sum = np.empty((n, h, w), dtype=np.float32)
    s_sum = np.empty((n, h, w), dtype=np.float32)
    level = np.empty(n)
    spread = set(np.unique(np.round(np.linspace(0, n - 1, min(n, 64))).astype(int)).tolist())
    norm = []
    for s0 in range(0, n, chunk):
        sel = np.arange(s0, min(n, s0 + chunk))
        wo = np.zeros((len(sel), object_field.n_images, 3))
        wo[np.arange(len(sel)), object_index[sel], :] = inv_e[sel, None]
        o = relight_field(object_field, wo)
        s = relight_field(surface_field, np.repeat(
            (surface_weights[sel] * inv_e[sel, None])[:, :, None], 3, axis=2))
        for j, i in enumerate(sel):
            o_sum[i], s_sum[i] = o[j].sum(-1), s[j].sum(-1)
            level[i] = float(np.median(s_sum[i][base])) if base.any() else 1.0
            if i in spread and level[i] > 0:
                norm.append(s[j] / level[i])
    # The table's own image under a unit level, free of the spheres' shadows (a median over
    # photos: a sphere shades a pixel in few of them) and of the spheres (filled from around).
    albedo = fill_from(np.median(np.stack(norm), axis=0),
                       table_mask(plane, np.zeros((h, w)), circles, 0))
    known = base[None] & (s_sum > 0.5 * albedo.sum(-1)[None] * level[:, None, None])
    rs = np.where(known, o_sum / np.maximum(s_sum, 1e-12), 1.0)
    lit = lit_masks(rs, known, lit_ratio, erode_px=0)
    shade = shade_masks(rs, known, lit_ratio)
    hull = carve_hull(plane, matte, dirs, lit, voxel, tolerance_deg=tolerance_deg, votes=votes)

    # Every source as a disc of `samples` directions, each with its own triangle.
    sd, se = source_samples(light, samples)
    around, shares = interpolation_weights(triangulate(dirs), sd)
    used = sorted({int(k) for k, b in zip(around.ravel(), shares.ravel(), strict=True) if b > 0})
    wo = np.zeros((len(used), object_field.n_images, 3))
    wo[np.arange(len(used)), object_index[used], :] = inv_e[used, None]
    photos_o = relight_field(object_field, wo)
    photos_s = relight_field(surface_field, np.repeat(
        (surface_weights[used] * inv_e[used, None])[:, :, None], 3, axis=2))
    pos = {k: j for j, k in enumerate(used)}
    ratio_photos = [ratio_photo(dirs[k], np.where(known[k][..., None], photos_o[j] / np.maximum(
        photos_s[j], 1e-12), 1.0).astype(np.float32), lit[k], shade[k], smooth_px)
        for j, k in enumerate(used)]
    table = np.all(np.isfinite(plane.points), axis=-1) & (np.asarray(matte) < 0.999)
    obj_lin = np.zeros((h, w, 3))
    surf_lin = np.zeros((h, w, 3))
    diff = np.zeros((h, w, 3))
    # A 4 × 4 stratified pattern of sub-pixel points, visited in a scrambled order.
    grid = [((i + 0.5) / 4 - 0.5, (j + 0.5) / 4 - 0.5) for i in range(4) for j in range(4)]
    grid = [grid[(5 * m) % 16] for m in range(16)]
    for m, (d, e, ks, b) in enumerate(zip(sd, se, around, shares, strict=True)):
        j = [pos[int(k)] if bk > 0 else 0 for k, bk in zip(ks, b, strict=True)]
        r = warp_ratios(plane, hull, [ratio_photos[i] for i in j], b, d,
                        table & shadow_region(plane, hull, d),
                        grid[m % 16] if antialias else (0.0, 0.0))
        obj_lin += e * np.einsum("k,khwc->hwc", b, photos_o[j])
        surf_lin += e * np.einsum("k,khwc->hwc", b, photos_s[j])
        diff += e * (albedo * float(b @ level[ks])) * (r - 1.0)
    a = np.asarray(matte, dtype=np.float64)[..., None]
    obj = a * obj_lin + (1 - a) * (surf_lin + diff)
    return HardLightTerms(obj.astype(np.float32), surf_lin.astype(np.float32), light, hull,
                          used)
