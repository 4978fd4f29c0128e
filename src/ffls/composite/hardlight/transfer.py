"""The hard light's cast shadow on the table, moved between the captured directions.

For each sample direction ω of the source and each table pixel g, the ray g + tω is marched
through the carved hull (`warp_ratios`).  If it hits the hull at p, g is in the source's shadow,
and its ratio r = O / Ŝ is read in each of the three photos around ω at the shadow of the *same
point* p under their light (so the bounced light in the shadow comes along); if it misses, g is
lit and takes their lit level there.  The three are blended with ω's barycentric coordinates
(`ffls.relight.weights.interpolation_weights`) — the image morph of Chen & Williams 1993 with
the correspondence given by the hull instead of an optical flow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.composite.hardlight.carve import DEFAULT_LIT_RATIO, Hull, first_hits
from ffls.composite.hardlight.plane import (
    Plane,
    ground_sample_distance,
    sample_bilinear,
)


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
    grow = int(np.ceil(hull.voxel / max(ground_sample_distance(plane), 1e-12))) + margin_px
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
