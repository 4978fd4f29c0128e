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
keeps a one-pixel peak where linear interpolation would halve it — or, by default in the
driver, the spot is drawn anew at its place as a Gaussian of its energy, colour and sub-pixel
moments integrated over the pixels (`spot_moments`, `_render`): a glint narrower than a pixel
has the footprint of a point at its own sub-pixel phase, which no interpolation of its pixels
moves.  A spot that one or two photos of the triangle miss (a rim glint leaving the surface)
is moved along its track through all K photos (`track_spots`, `morph_tracked`), and a spot on
a surface that photo's light leaves dark is a render's firefly, not a glint (`lit_spots`).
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


def spot_moments(spot: Spot) -> NDArray[np.float64]:
    """(2, 2) covariance (pixels², u then v) of the continuous highlight behind `spot`.

    The energy-weighted second moment of its pixels about the centroid, less what
    box-filtering into pixels adds (Sheppard's correction, 1/12 px² per axis; Sheppard 1898),
    is right for a spot wider than about half a pixel.  A narrower one's pixel moments depend
    on where in its pixel it falls (a point at a pixel's centre has none, one on an edge a
    quarter pixel²), so each axis's variance is floored at the value, among a few, whose
    Gaussian integrated over the pixels (`_render`) at the spot's centroid best reproduces
    its pixels.
    """
    v0, v1, u0, u1 = spot.box
    w = spot.image.sum(axis=-1)
    vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float64)
    du, dv = uu - spot.centre[0], vv - spot.centre[1]
    m = max(float(w.sum()), 1e-300)
    cov = np.array([[(w * du * du).sum(), (w * du * dv).sum()],
                    [(w * du * dv).sum(), (w * dv * dv).sum()]]) / m
    cov -= np.eye(2) / 12.0
    val, vec = np.linalg.eigh(0.5 * (cov + cov.T))
    if val.min() >= 0.25:
        return (vec * val) @ vec.T
    best, err = None, np.inf
    for floor in (0.004, 0.01, 0.02, 0.04, 0.07, 0.11, 0.16, 0.25):
        c = (vec * np.maximum(val, floor)) @ vec.T
        img = np.zeros((v1 - v0 + 8, u1 - u0 + 8, 3))
        _render(img, spot, spot.centre - np.array([u0 - 4, v0 - 4]), cov=c)
        e = float(np.sum((img[4:-4, 4:-4].sum(-1) - w) ** 2) + np.sum(img.sum(-1)) -
                  np.sum(img[4:-4, 4:-4].sum(-1)))
        if e < err:
            best, err = c, e
    return best


def _render(out: NDArray, spot: Spot, centre: NDArray, sub: int = 6,
            cov: NDArray | None = None) -> None:
    """Add `spot` as a Gaussian of its energy, colour and `spot_moments` at `centre` (u, v)
    into `out` (H, W, 3), each pixel the integral of the Gaussian over its area (`sub` × `sub`
    point rule): a glint narrower than a pixel is a point whose pixel footprint depends on
    where in the pixel it falls, which no interpolation of its pixels can shift."""
    h, w = out.shape[:2]
    cov = (spot_moments(spot) if cov is None else cov) + np.eye(2) / (12.0 * sub * sub)
    inv = np.linalg.inv(cov)
    r = int(np.ceil(3.5 * np.sqrt(np.max(np.linalg.eigvalsh(cov))))) + 1
    cu, cv_ = int(np.rint(centre[0])), int(np.rint(centre[1]))
    ua, ub = max(cu - r, 0), min(cu + r + 1, w)
    va, vb = max(cv_ - r, 0), min(cv_ + r + 1, h)
    if ua >= ub or va >= vb:
        return
    off = (np.arange(sub) + 0.5) / sub - 0.5
    vv, uu = np.mgrid[va:vb, ua:ub].astype(np.float64)
    du = uu[..., None, None] + off[None, None, None, :] - centre[0]
    dv = vv[..., None, None] + off[None, None, :, None] - centre[1]
    q = inv[0, 0] * du * du + 2 * inv[0, 1] * du * dv + inv[1, 1] * dv * dv
    dens = np.exp(-0.5 * q).mean(axis=(-1, -2)) / (2 * np.pi * np.sqrt(np.linalg.det(cov)))
    colour = spot.image.reshape(-1, 3).sum(axis=0) / max(spot.mass, 1e-300)
    out[va:vb, ua:ub] += spot.mass * dens[..., None] * colour[None, None]


def morph_highlights(spots: list[list[Spot]], shares: NDArray, shape: tuple[int, int],
                     match_px: float = DEFAULT_MATCH_PX,
                     mass_ratio: float = DEFAULT_MASS_RATIO,
                     shape_model: str = "spline") -> NDArray[np.float64]:
    """(H, W, 3) highlights under one direction from the three photos of its triangle.

    Parameters
    ----------
    spots : three lists — each triangle photo's `highlight_spots`.
    shares : (3,) — the direction's barycentric coordinates on the three.
    shape : (H, W).
    match_px : how far (pixels) a spot may move between two of the photos; mass_ratio : how
        much its energy may change (both guard against pairing two different highlights).
    shape_model : how a matched spot is drawn at its new place: ``"spline"`` (its pixels
        shifted by cubic B-spline interpolation) or ``"gaussian"`` (a Gaussian of its energy
        and sub-pixel moments integrated over the pixels, `_render`).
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
            if ok and shape_model == "gaussian":
                _render(out, _scaled(sp, b[i]), sp.centre + shift)
            else:
                _paste(out, _scaled(sp, b[i]), shift)
    return out


def _scaled(spot: Spot, factor: float) -> Spot:
    return Spot(spot.centre, spot.mass * factor, spot.box, spot.image * factor)


def _affine_fit(x: NDArray, uv: NDArray, wt: NDArray, ridge: float) -> NDArray[np.float64]:
    """(3, 2) weighted least-squares affine map ``uv ≈ [1, x] · β`` (x (T, 2), uv (T, 2), weights
    (T,)), its linear part pulled towards 0 by `ridge` (with one or two points: a translation)."""
    phi = np.concatenate([np.ones((len(x), 1)), x], axis=1)
    a = (phi * wt[:, None]).T @ phi + np.diag([1e-9, ridge, ridge])
    return np.linalg.solve(a, (phi * wt[:, None]).T @ uv)


def track_spots(spots: list[list[Spot]], x: NDArray, match_px: float = DEFAULT_MATCH_PX,
                mass_ratio: float = DEFAULT_MASS_RATIO) -> dict[tuple[int, int], NDArray]:
    """Follow each spot of K photos through the others: ``{(photo, spot): (T, 3) rows (photo,
    u, v)}`` of the spots taken to be the same highlight.

    A highlight's image position is a smooth (locally affine) function of the light direction
    (the mirror direction of a smooth surface moves continuously with the light), so the
    photos are visited in order of their distance from the spot's own (tangent coordinates
    `x`, (K, 2)), each time predicting the position from an affine fit to the spots found so
    far (a translation until three are found) and taking the nearest spot of similar energy
    within `match_px` × the distance in photo spacings (at least `match_px`).
    """
    k = len(spots)
    dd = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.diag(np.full(k, np.inf))
    spacing = max(float(np.median(dd.min(axis=1))), 1e-9)
    out = {}
    for j in range(k):
        order = [int(i) for i in np.argsort(dd[j]) if i != j]
        for n, sp in enumerate(spots[j]):
            rows = [(j, sp.centre[0], sp.centre[1])]
            for i in order:
                if not spots[i]:
                    continue
                t = np.array(rows)
                beta = _affine_fit(x[t[:, 0].astype(int)], t[:, 1:], np.ones(len(t)),
                                   1e-4 if len(t) >= 3 else 1e6)
                pred = np.concatenate([[1.0], x[i]]) @ beta
                radius = match_px * max(1.0, dd[j, i] / spacing) if len(t) < 3 else match_px
                best, dist = None, radius
                for o in spots[i]:
                    d = float(np.linalg.norm(o.centre - pred))
                    if d < dist and max(o.mass / sp.mass, sp.mass / o.mass) < mass_ratio:
                        best, dist = o, d
                if best is not None:
                    rows.append((i, best.centre[0], best.centre[1]))
            out[(j, n)] = np.array(rows)
    return out


def morph_tracked(spots: list[list[Spot]], tracks: dict[tuple[int, int], NDArray], x: NDArray,
                  around: NDArray[np.int64], shares: NDArray, sample_x: NDArray,
                  shape: tuple[int, int], match_px: float = DEFAULT_MATCH_PX,
                  mass_ratio: float = DEFAULT_MASS_RATIO, shape_model: str = "spline"
                  ) -> NDArray[np.float64]:
    """(H, W, 3) highlights under one direction (tangent coordinates `sample_x`, (2,)) from
    the three photos `around` (positions among the K) with barycentric `shares`.

    A spot matched in all three photos of the triangle moves to the blend of their centroids
    as in `morph_highlights`; a spot seen in only one or two of them (a rim glint leaving the
    surface, a faint one below the threshold in a photo) moves to where its track through all
    K photos (`track_spots`) puts it — an affine fit to the track's positions, weighted by a
    Gaussian of one photo spacing about the direction — instead of staying where its photo
    has it.  ``isolated="drop"`` leaves out spots seen in no other photo of the K: a real
    glint moves smoothly with the light and shows in the photos near its own, a render's
    firefly does not.
    """
    b = np.asarray(shares, dtype=np.float64)
    live = [i for i in range(len(b)) if b[i] > 0]
    tot = float(b[live].sum()) if live else 1.0
    out = np.zeros(shape + (3,))
    k = len(spots)
    dd = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.diag(np.full(k, np.inf))
    spacing = max(float(np.median(dd.min(axis=1))), 1e-9)
    tri = [int(around[i]) for i in range(len(b))]
    for i in live:
        for n, sp in enumerate(spots[tri[i]]):
            centres = [b[i] * sp.centre]
            ok = True
            for j in live:
                if j == i:
                    continue
                m = _match(sp, spots[tri[j]], match_px, mass_ratio)
                if m is None or min(spots[tri[i]], key=lambda q: float(
                        np.linalg.norm(q.centre - m.centre))) is not sp:
                    ok = False
                    break
                centres.append(b[j] * m.centre)
            track = tracks.get((tri[i], n))
            if ok:
                target = np.sum(centres, axis=0) / tot
            elif track is not None and len(track) >= 2:
                wt = np.exp(-0.5 * np.sum((x[track[:, 0].astype(int)] - sample_x) ** 2, axis=1)
                            / spacing ** 2)
                beta = _affine_fit(x[track[:, 0].astype(int)], track[:, 1:], wt,
                                   1e-4 if len(track) >= 3 else 1e6)
                target = np.concatenate([[1.0], sample_x]) @ beta
            else:
                target = sp.centre
            moved = ok or (track is not None and len(track) >= 2)
            if moved and shape_model == "gaussian":
                _render(out, _scaled(sp, b[i]), target)
            else:
                _paste(out, _scaled(sp, b[i]), target - sp.centre)
    return out


def lit_spots(spots: list[Spot], diffuse: NDArray, where: NDArray[np.bool_], level: float,
              ring_px: int = 2) -> list[Spot]:
    """The spots of one photo that lie on a surface its light reaches.

    A light that makes a glint on a surface also lights the surface around it (a glossy lobe
    sits on a diffuse base, and the glint is a few pixels across), so a spot whose ring of
    pixels (`ring_px` around its box, within `where`) is darker in the photo's diffuse part
    `diffuse` (H, W) than `level` — a shadowed surface's — is not a glint of that light but a
    render's firefly (a rare light path sampled once, which a finer render averages away), and
    is left out.
    """
    h, w = diffuse.shape
    out = []
    for sp in spots:
        v0, v1, u0, u1 = sp.box
        a0, a1 = max(v0 - ring_px, 0), min(v1 + ring_px, h)
        b0, b1 = max(u0 - ring_px, 0), min(u1 + ring_px, w)
        ring = where[a0:a1, b0:b1].copy()
        ring[v0 - a0:v1 - a0, u0 - b0:u1 - b0] &= sp.image.sum(axis=-1) <= 0
        vals = diffuse[a0:a1, b0:b1][ring]
        if not vals.size or float(np.median(vals)) >= level:
            out.append(sp)
    return out

