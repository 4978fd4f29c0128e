"""A hard light's cast shadow placed between the captured directions (shadow carving).

A capture of N directional lights relights a map by giving every texel to the photos near its
direction (`ffls.relight.weights`).  A small bright source — a sun 2° across — between the
captured directions then casts the shadow of the nearest photo (box filter: shorter and turned,
since the lights are ~10° apart at N = 200) or a blend of three shadows (linear filter): the
relit shadow is in the wrong place, and differential rendering copies it onto the background.

Here such a source is handled apart from the rest of the map (``ffls composite --hard-light
carve``):

1. **Split** (`split`, `split_concentrated`): texels much brighter than the map's median whose
   connected group covers less solid angle than one capture cell (2π / N) are the hard light;
   the rest of the map is relit as before.  Each group becomes a uniform disc with its energy,
   centroid and second moment (`source_discs`), sampled by `ffls.relight.smooth.disc_samples`.
2. **Shadow ratios** (`plane`): outside the object's matte every pixel shows the table, the
   plane z = −R of the stage frame (R the spheres' radius: they stand on it), and the ratio of
   the object photo to the surface under the same light, r_i = O_i / Ŝ_i, is ≈ 1 where light i
   reaches the table and ≈ the bounced fraction in the object's shadow.  Pixels where the
   surface capture itself is dark (a calibration sphere's shadow) or hidden (the spheres, the
   object) measure nothing.
3. **Carving** (`carve`, `carve_hull`): the object is the set of points whose camera projection
   lies in its matte (the visual hull, Laurentini 1994) and whose shadow on the plane under
   every light i, ``g = p − (p_z − z₀) · ω_i / ω_i,z``, is not a lit table pixel — shadow
   carving (Savarese, Andreetto, Rushmeier, Bernardini & Perona 2007, "3D reconstruction by
   shadow carving: theory and practical evaluation", IJCV 71): a point that lets light through
   to the table cannot be part of the object.  Table points the camera does not see carve
   nothing.  Where a pixel is partly lit the shadow's edge is placed inside it, at the ½
   iso-line of the pixels' lit coverage (`lit_coverage`).
4. **The hard light's ratio** (`transfer`, `warp_ratios`): for each sample direction ω of the
   source and each table pixel g, the ray g + tω is marched through the hull.  If it hits the
   hull at p, g is in the source's shadow, and its ratio is read in each of the three photos
   around ω at the shadow of the *same point* p under their light (so the bounced light in the
   shadow comes along); if it misses, g is lit and takes their lit level there.  The three are
   blended with ω's barycentric coordinates (`ffls.relight.weights.interpolation_weights`) — the
   image morph of Chen & Williams 1993 with the correspondence given by the hull instead of an
   optical flow.  Samples cycle through sub-pixel points, so edges are antialiased.
5. **The object's own pixels**, from the 12 photos nearest the source (the hull is too coarse on
   the object's own surfaces to say which of them a point shadows): each photo's highlights are
   split off and *moved* to where the source puts them, each spot to the barycentric blend of
   its matched spots' centroids (`highlights`, `morph_highlights`), or where its track through
   the 12 photos puts it when a photo of the triangle misses it (`track_spots`,
   `morph_tracked`), drawn as a Gaussian of its energy and sub-pixel moments integrated over
   the pixels (`spot_moments`); spots on a surface the photo's light leaves dark are a
   render's fireflies and are dropped (`lit_spots`); the rest is
   ``V · L + (1 − V) · D``, the visibility V of the source's directions interpolated from the
   photos' lit / shadowed labels as the posterior over straight boundaries in the tangent plane
   of directions (`selfshadow`, `relight_pixels`), instead of the blend of three photos, which
   draws each self-shadow two or three times.
6. **The terms** (`driver`, `hard_light_terms`): on the table the object − surface difference
   under the source is ``Ŝ_clean · (r − 1)``, with Ŝ_clean the table under the source without
   the spheres' shadows (a per-pixel median over the photos, normalised per photo: a sphere
   shades a pixel in few of them); on the object the step-5 relighting.
"""

from ffls.composite.hardlight.carve import (
    DEFAULT_LIT_RATIO,
    VOXEL_PER_PIXEL,
    Hull,
    carve_hull,
    first_hits,
    lit_coverage,
    lit_masks,
)
from ffls.composite.hardlight.driver import HardLightTerms, hard_light_terms
from ffls.composite.hardlight.highlights import (
    Spot,
    highlight_spots,
    lit_spots,
    morph_highlights,
    morph_tracked,
    specular_excess,
    spot_moments,
    track_spots,
)
from ffls.composite.hardlight.plane import (
    Plane,
    ground_sample_distance,
    sample_bilinear,
    sample_floor,
    sample_nearest,
    table_mask,
    table_plane,
)
from ffls.composite.hardlight.selfshadow import (
    lit_labels,
    posterior_visibility,
    relight_pixels,
    tangent_coordinates,
)
from ffls.composite.hardlight.split import (
    DEFAULT_RADIANCE_RATIO,
    HardLight,
    Source,
    source_discs,
    source_samples,
    split_concentrated,
)
from ffls.composite.hardlight.transfer import (
    RatioPhoto,
    fill_from,
    ratio_photo,
    shade_masks,
    shadow_region,
    warp_ratios,
)

__all__ = [
    "DEFAULT_LIT_RATIO",
    "DEFAULT_RADIANCE_RATIO",
    "VOXEL_PER_PIXEL",
    "HardLight",
    "HardLightTerms",
    "Hull",
    "Plane",
    "RatioPhoto",
    "Source",
    "Spot",
    "carve_hull",
    "fill_from",
    "first_hits",
    "ground_sample_distance",
    "hard_light_terms",
    "highlight_spots",
    "lit_coverage",
    "lit_labels",
    "lit_masks",
    "lit_spots",
    "morph_highlights",
    "morph_tracked",
    "posterior_visibility",
    "ratio_photo",
    "relight_pixels",
    "sample_bilinear",
    "sample_floor",
    "sample_nearest",
    "shade_masks",
    "shadow_region",
    "source_discs",
    "source_samples",
    "specular_excess",
    "split_concentrated",
    "spot_moments",
    "table_mask",
    "table_plane",
    "tangent_coordinates",
    "track_spots",
    "warp_ratios",
]
