"""The object's highlights under the hard light: moved between the photos, not cross-faded.

A glossy surface reflects a small source as a spot a few pixels across that moves over the
surface as the light moves.  At N = 200 the photos' lights are ~10° apart, more than a glossy
lobe is wide, so blending the three photos around the sun (`ffls.relight.weights`) draws three
faint spots where the sun draws one bright one; on the benchmark's sunset these few pixels
carry more than half the squared error of the composite's changed pixels.

Here each photo's highlights are split off its pixels (`specular_excess`: the excess over the
median of the K photos around the source, where it is several times that median — a cast
shadow only lowers a pixel, a highlight is what rises far above its neighbours), cut into
spots (`highlight_spots`), and each spot is matched with the nearest spot of similar energy in
the other photos of the sample direction's triangle.  A spot seen in all three moves to the
barycentric blend of their centroids — the position an affine map from light direction to
image position, fitted exactly to the three, gives the sample direction — and is blended there
(`morph_highlights`): the image morph of Beier & Neely 1992 / Chen & Williams 1993 with the
correspondence given by the spots' centroids (feature-based morphing).  A spot without a match
stays where it is, blended as before.  Sub-pixel moves use cubic B-spline interpolation
(Unser 1999, "Splines: a perfect fit for signal and image processing", IEEE SPM 16), which
keeps a one-pixel peak where linear interpolation would halve it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

DEFAULT_PEAK_RATIO = 2.5
DEFAULT_LEVEL = 2.0
DEFAULT_MATCH_PX = 4.0
DEFAULT_MASS_RATIO = 4.0


def specular_excess(values: NDArray, peak_ratio: float = DEFAULT_PEAK_RATIO,
                    level: float = DEFAULT_LEVEL) -> NDArray[np.float64]:
    """(K, M, 3) — the part of K photos' values at M pixels that is a highlight.

    A photo's pixel is in a highlight where its RGB sum exceeds `peak_ratio` × the pixel's
    median over the K photos *and* exceeds that median by `level` × the 90th percentile of
    the medians over the M pixels (a bright diffuse surface's level: noise in a dark pixel is
    not a highlight).  The highlight is the excess over the median, per channel, ≥ 0.

    Parameters
    ----------
    values : (K, M, 3) — the photos' values (one exposure) at the M pixels.
    """
    v = np.asarray(values, dtype=np.float64)
    med = np.median(v, axis=0)  # (M, 3)
    my = med.sum(axis=-1)
    y = v.sum(axis=-1)
    floor = level * float(np.quantile(my, 0.9)) if my.size else 0.0
    peak = (y > peak_ratio * my[None]) & (y - my[None] > floor)
    return np.where(peak[..., None], np.maximum(v - med[None], 0.0), 0.0)


@dataclass
class Spot:
    """One highlight spot of one photo.

    Attributes
    ----------
    centre : (2,) float — its energy-weighted centroid (u, v), pixels.
    mass : float — its energy (sum of RGB sums).
    box : (v0, v1, u0, u1) — its bounding box (rows v0:v1, columns u0:u1).
    image : (v1 − v0, u1 − u0, 3) float — its pixels within the box (0 outside the spot).
    """

    centre: NDArray[np.float64]
    mass: float
    box: tuple[int, int, int, int]
    image: NDArray[np.float64]


def highlight_spots(image: NDArray) -> list[Spot]:
    """The 8-connected spots of a highlight image (H, W, 3) (`specular_excess` scattered)."""
    from scipy import ndimage

    img = np.asarray(image, dtype=np.float64)
    s = img.sum(axis=-1)
    labels, n = ndimage.label(s > 0, structure=np.ones((3, 3)))
    out = []
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        m = labels[sl] == i
        w = s[sl] * m
        mass = float(w.sum())
        if mass <= 0:
            continue
        vv, uu = np.mgrid[sl[0], sl[1]]
        centre = np.array([(uu * w).sum(), (vv * w).sum()]) / mass
        out.append(Spot(centre, mass, (sl[0].start, sl[0].stop, sl[1].start, sl[1].stop),
                        img[sl] * m[..., None]))
    return out


def _match(spot: Spot, others: list[Spot], match_px: float, mass_ratio: float) -> Spot | None:
    """The spot of `others` nearest to `spot` within `match_px` whose energy is within a factor
    `mass_ratio` of it, when `spot` is also the nearest of its own photo's to that one (mutual);
    None otherwise.  (The mutual test is left to `morph_highlights`.)"""
    best, dist = None, match_px
    for o in others:
        d = float(np.linalg.norm(o.centre - spot.centre))
        if d < dist and max(o.mass / spot.mass, spot.mass / o.mass) < mass_ratio:
            best, dist = o, d
    return best


def _paste(out: NDArray, spot: Spot, shift: NDArray, order: int = 3) -> None:
    """Add `spot` moved by `shift` (du, dv) pixels into `out` (H, W, 3), in place."""
    from scipy import ndimage

    h, w = out.shape[:2]
    v0, v1, u0, u1 = spot.box
    pad = int(np.ceil(np.max(np.abs(shift)))) + 2
    crop = np.zeros((v1 - v0 + 2 * pad, u1 - u0 + 2 * pad, 3))
    crop[pad:pad + v1 - v0, pad:pad + u1 - u0] = spot.image
    if np.any(np.abs(shift) > 1e-9):
        crop = ndimage.shift(crop, (float(shift[1]), float(shift[0]), 0.0), order=order,
                             mode="constant", cval=0.0, prefilter=order > 1)
    # Clip to the image.
    a0, b0 = v0 - pad, u0 - pad
    va, vb = max(a0, 0), min(a0 + crop.shape[0], h)
    ua, ub = max(b0, 0), min(b0 + crop.shape[1], w)
    if va < vb and ua < ub:
        out[va:vb, ua:ub] += crop[va - a0:vb - a0, ua - b0:ub - b0]


def morph_highlights(spots: list[list[Spot]], shares: NDArray, shape: tuple[int, int],
                     match_px: float = DEFAULT_MATCH_PX,
                     mass_ratio: float = DEFAULT_MASS_RATIO) -> NDArray[np.float64]:
    """(H, W, 3) highlights under one direction from the three photos of its triangle.

    Parameters
    ----------
    spots : three lists — each triangle photo's `highlight_spots`.
    shares : (3,) — the direction's barycentric coordinates on the three.
    shape : (H, W).
    match_px : how far (pixels) a spot may move between two of the photos; mass_ratio : how
        much its energy may change (both guard against pairing two different highlights).
    """
    b = np.asarray(shares, dtype=np.float64)
    live = [i for i in range(len(b)) if b[i] > 0]
    tot = float(b[live].sum()) if live else 1.0
    out = np.zeros(shape + (3,))
    for i in live:
        for sp in spots[i]:
            centres = [b[i] * sp.centre]
            ok = True
            for j in live:
                if j == i:
                    continue
                m = _match(sp, spots[j], match_px, mass_ratio)
                # Mutual: `sp` must be the nearest of photo i's spots to its match.
                if m is None or min(spots[i], key=lambda q: float(
                        np.linalg.norm(q.centre - m.centre))) is not sp:
                    ok = False
                    break
                centres.append(b[j] * m.centre)
            shift = (np.sum(centres, axis=0) / tot - sp.centre) if ok else np.zeros(2)
            _paste(out, _scaled(sp, b[i]), shift)
    return out


def _scaled(spot: Spot, factor: float) -> Spot:
    return Spot(spot.centre, spot.mass * factor, spot.box, spot.image * factor)
