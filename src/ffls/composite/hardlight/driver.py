"""All of the hard light for two fields: split, carve, transfer the table's shadow, relight the
object's own pixels (`hard_light_terms`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls.composite.hardlight.carve import (
    DEFAULT_LIT_RATIO,
    Hull,
    carve_hull,
    lit_coverage,
    lit_masks,
)
from ffls.composite.hardlight.highlights import (
    highlight_spots,
    lit_spots,
    morph_highlights,
    morph_tracked,
    specular_excess,
    track_spots,
)
from ffls.composite.hardlight.plane import Plane, table_mask
from ffls.composite.hardlight.selfshadow import (
    DEFAULT_CONTRAST,
    DEFAULT_NEIGHBOURS,
    relight_pixels,
    tangent_coordinates,
)
from ffls.composite.hardlight.split import (
    DEFAULT_RADIANCE_RATIO,
    HardLight,
    source_discs,
    source_samples,
    split_concentrated,
)
from ffls.composite.hardlight.transfer import (
    fill_from,
    ratio_photo,
    shade_masks,
    shadow_region,
    warp_ratios,
)
from ffls.relight.envmap import EnvMap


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
    highlight, shadow_edge : (H, W) bool or None — object pixels with a highlight in a photo
        around the source, and with photos around it that disagree on whether it is lit
        (``object_pixels="visibility"``; for attributing the error).
    """

    relit_object: NDArray[np.float32]
    relit_surface: NDArray[np.float32]
    light: HardLight
    hull: Hull
    photos: list[int]
    highlight: NDArray[np.bool_] | None = None
    shadow_edge: NDArray[np.bool_] | None = None


def hard_light_terms(env: EnvMap, object_field, object_index: NDArray[np.int64],
                     object_directions: ArrayLike, surface_field, surface_weights: NDArray,
                     object_irradiance: ArrayLike | None, matte: NDArray, plane: Plane,
                     circles: ArrayLike | None = None, domain: str = "upper",
                     voxel: float | None = None, lit_ratio: float = DEFAULT_LIT_RATIO,
                     radiance_ratio: float = DEFAULT_RADIANCE_RATIO,
                     samples: int = 32, smooth_px: float = 1.0, antialias: bool = True,
                     tolerance_deg: float = 0.0, votes: int = 1,
                     object_pixels: str = "visibility",
                     neighbours: int = DEFAULT_NEIGHBOURS,
                     highlight_shape: str = "gaussian", highlight_track: bool = True,
                     fireflies: str = "drop", edges: str = "subpixel",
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
    object_pixels : the object's own pixels under the source: ``"visibility"`` (each pixel's
        lit/shadowed boundary located among the `neighbours` photos nearest the source,
        `ffls.composite.hardlight.selfshadow`) or ``"blend"`` (the three photos around each
        sample direction blended linearly).
    highlight_shape : ``"gaussian"`` (a moved glint drawn from its energy and sub-pixel
        moments) or ``"spline"`` (its pixels shifted), `ffls.composite.hardlight.highlights`.
    highlight_track : move a spot that a photo of the triangle misses along its track through
        the `neighbours` photos (`track_spots`) instead of leaving it in place.
    fireflies : ``"drop"`` the spots on a surface their photo's light leaves dark
        (`lit_spots`), or ``"keep"`` them.
    edges : ``"subpixel"`` (a partly lit table pixel places the shadow's edge inside it when
        carving, `lit_coverage`) or ``"pixel"`` (between lit pixel centres only).

    Returns
    -------
    HardLightTerms, or None when the map has no hard light.
    """
    from ffls.relight.combine import relight_field
    from ffls.relight.weights import interpolation_weights, triangulate

    if edges not in ("subpixel", "pixel"):
        raise ValueError(f"edges must be 'subpixel' or 'pixel', got {edges!r}")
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
    cover = lit_coverage(rs, known, shade) if edges == "subpixel" else None
    hull = carve_hull(plane, matte, dirs, lit, voxel, tolerance_deg=tolerance_deg, votes=votes,
                      coverage=cover)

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
    classes = (None, None)
    if object_pixels == "visibility":
        obj_lin, *classes = _object_pixels(obj_lin, a[..., 0] > 0, light, samples, sd, se, dirs,
                                           around, shares, object_field, object_index, inv_e,
                                           neighbours, highlight_shape, highlight_track,
                                           fireflies)
    elif object_pixels != "blend":
        raise ValueError(f"object_pixels must be 'visibility' or 'blend', got {object_pixels!r}")
    obj = a * obj_lin + (1 - a) * (surf_lin + diff)
    return HardLightTerms(obj.astype(np.float32), surf_lin.astype(np.float32), light, hull,
                          used, *classes)


def _object_pixels(blend: NDArray, where: NDArray[np.bool_], light: HardLight, samples: int,
                   sd: NDArray, se: NDArray, dirs: NDArray, around: NDArray, shares: NDArray,
                   object_field, object_index: NDArray[np.int64], inv_e: NDArray,
                   neighbours: int, highlight_shape: str = "gaussian", tracked: bool = True,
                   fireflies: str = "drop"
                   ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_]]:
    """`blend` (H, W, 3) with the pixels `where` relit per source from its `neighbours`
    nearest photos: highlights moved (`morph_highlights`), the rest by visibility
    (`relight_pixels`); and the (H, W) masks of pixels with a highlight / a shadow edge."""
    from ffls.relight.combine import relight_field

    out = np.array(blend, dtype=np.float64)
    pix = np.flatnonzero(where.ravel())
    h, w = where.shape
    shiny = np.zeros(h * w, dtype=bool)
    edge = np.zeros(h * w, dtype=bool)
    if not pix.size:
        return out, shiny.reshape(h, w), edge.reshape(h, w)
    acc = np.zeros((pix.size, 3))
    for g, src in enumerate(source_discs(light)):
        sl = slice(g * samples, (g + 1) * samples)
        near = np.argsort(-(dirs @ src.centre))[:neighbours]
        ks = np.unique(np.concatenate([near, around[sl][shares[sl] > 0]]))
        wo = np.zeros((len(ks), object_field.n_images, 3))
        wo[np.arange(len(ks)), object_index[ks], :] = inv_e[ks, None]
        vals = relight_field(object_field, wo).reshape(len(ks), -1, 3)[:, pix]
        tri = np.minimum(np.searchsorted(ks, around[sl]), len(ks) - 1)
        b = np.where(ks[tri] == around[sl], shares[sl], 0.0)  # (a zero share may be elsewhere)
        spec = specular_excess(vals)
        relit, mixed = relight_pixels(vals - spec, dirs[ks], src.centre, sd[sl], se[sl], tri, b)
        edge[pix[mixed]] = True
        spots = {}
        for j in np.unique(tri[b > 0]):
            shiny[pix[spec[j].sum(-1) > 0]] = True
        for j in (range(len(ks)) if tracked else np.unique(tri[b > 0])):
            img = np.zeros((h * w, 3))
            img[pix] = spec[j]
            spots[int(j)] = highlight_spots(img.reshape(h, w, 3))
            if fireflies == "drop":
                dif = np.zeros(h * w)
                dif[pix] = (vals[j] - spec[j]).sum(-1)
                spots[int(j)] = lit_spots(spots[int(j)], dif.reshape(h, w), where,
                                          DEFAULT_CONTRAST * float(np.quantile(dif[pix], 0.9)))
        if tracked:
            xk = tangent_coordinates(dirs[ks], src.centre)
            xs = tangent_coordinates(sd[sl], src.centre)
            all_spots = [spots[j] for j in range(len(ks))]
            tracks = track_spots(all_spots, xk)
        for s, (js, bs) in enumerate(zip(tri, b, strict=True)):
            if tracked:
                moved = morph_tracked(all_spots, tracks, xk, js, bs, xs[s], (h, w),
                                      shape_model=highlight_shape)
            else:
                moved = morph_highlights([spots.get(int(j), []) for j in js], bs, (h, w),
                                         shape_model=highlight_shape)
            relit += se[sl][s] * moved.reshape(-1, 3)[pix]
        acc += relit
    out.reshape(-1, 3)[pix] = acc
    return out, shiny.reshape(h, w), edge.reshape(h, w) & ~shiny.reshape(h, w)
