"""ffls.composite.hardlight.selfshadow and .highlights: the object's own pixels under a sun.

Known truth without a renderer: (1) per pixel, a visibility field on the sphere of
directions with a great-circle shadow boundary passing near the sun, times a smooth lit
shading, plus a bounced level in the shadow — the value under the sun's disc is integrated
exactly over its samples; (2) a glossy highlight, a Gaussian spot whose image position is an
affine function of the light direction, on a flat diffuse background.
"""

from __future__ import annotations

import numpy as np

from ffls import conventions as cv
from ffls.composite.hardlight import highlights as hh
from ffls.composite.hardlight import selfshadow as ss
from ffls.relight.smooth import disc_samples
from ffls.relight.weights import interpolation_weights, triangulate
from relight_scene import fibonacci_hemisphere

SUN = cv.normalize(np.array([0.55, -0.62, 0.40]))
N_PHOTOS = 200


def _photos_and_sun(k: int = 12):
    dirs = fibonacci_hemisphere(N_PHOTOS, 0.05)
    near = np.sort(np.argsort(-(dirs @ SUN))[:k])
    sd, _ = disc_samples(SUN, 1.0, 32)
    around, shares = interpolation_weights(triangulate(dirs), sd)
    assert np.isin(around[shares > 0], near).all()  # the samples' triangles are among the K
    tri = np.searchsorted(near, around)
    tri = np.minimum(tri, k - 1)
    b = np.where(near[tri] == around, shares, 0.0)
    return dirs[near], sd, tri, b


def _visibility_field(m: int, seed: int = 3):
    """M pixels, each with a great-circle boundary {ω : q·ω = 0} passing within ~6° of the
    sun (lit where q·ω > 0), a Lambertian lit shading and a bounced level in the shadow."""
    rng = np.random.default_rng(seed)
    e1 = cv.normalize(np.cross(SUN, [0.0, 0.0, 1.0]))
    e2 = np.cross(SUN, e1)
    th = rng.uniform(0, 2 * np.pi, m)
    off = np.radians(rng.uniform(-6.0, 6.0, m))
    # q ⟂ the boundary's great circle; the circle is `off` radians from the sun.
    t = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    q = np.cos(off)[:, None] * t - np.sin(off)[:, None] * SUN[None]
    normal = cv.normalize(SUN[None] + rng.normal(scale=0.3, size=(m, 3)))
    albedo = rng.uniform(0.3, 0.9, size=(m, 3))
    bounce = rng.uniform(0.05, 0.2, size=(m, 1))

    def value(d):  # (S, 3) directions → (S, M, 3) radiance per unit irradiance
        vis = (d @ q.T > 0).astype(float)[..., None]
        lam = np.clip(d @ normal.T, 0, None)[..., None] * albedo[None] / np.pi
        return vis * lam + (1 - vis) * bounce[None] * lam.mean(axis=0, keepdims=True)

    def vis(d):
        return (d @ q.T > 0).astype(float)

    return value, vis


def test_posterior_visibility_beats_the_blend_between_photos():
    """The visibility at the sun's disc from the 12 photos' labels against the truth: the
    expected visibility's error must be below the blend's (its triangle's lit share), which
    draws the shadow's edge as a ramp across a whole capture cell (measured: RMSE 0.256
    against the blend's 0.326; a boundary within 6° of the sun, the photos 9.7° apart, is
    often beyond what any interpolation can place)."""
    dirs, sd, tri, b = _photos_and_sun()
    _, vis = _visibility_field(400)
    labels = vis(dirs).T  # (M, K)
    x = ss.tangent_coordinates(dirs, SUN)
    xs = ss.tangent_coordinates(sd, SUN)
    dd = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.diag(np.full(len(x), np.inf))
    w = np.exp(-0.5 * np.sum(x ** 2, 1) / (ss.DEFAULT_WIDTH * np.median(dd.min(1))) ** 2)
    want = vis(sd).T.mean(axis=1)  # (M,) the disc's lit fraction
    got = ss.posterior_visibility(labels, x, w, xs).mean(axis=1)
    blend = np.einsum("sk,msk->m", b, labels[:, tri]) / len(sd)
    err = float(np.sqrt(np.mean((got - want) ** 2)))
    err_blend = float(np.sqrt(np.mean((blend - want) ** 2)))
    assert err < 0.85 * err_blend, (err, err_blend)
    assert err < 0.28 < err_blend, (err, err_blend)


def test_relit_pixels_under_a_sun_against_the_exact_integral():
    """Shaded pixels with a cast-shadow boundary near the sun (measured: relative error 0.307
    against the blend's 0.393)."""
    dirs, sd, tri, b = _photos_and_sun()
    value, _ = _visibility_field(400)
    energy = np.full((len(sd), 3), 1.0 / len(sd))
    photos = value(dirs)  # (K, M, 3)
    want = np.einsum("sc,smc->mc", energy, value(sd))
    got, mixed = ss.relight_pixels(photos, dirs, SUN, sd, energy, tri, b)
    blend = np.einsum("sc,sk,skmc->mc", energy, b, photos[tri])
    rel = float(np.linalg.norm(got - want) / np.linalg.norm(want))
    rel_blend = float(np.linalg.norm(blend - want) / np.linalg.norm(want))
    assert mixed.mean() > 0.5  # the boundaries pass among the photos
    assert rel < 0.85 * rel_blend, (rel, rel_blend)
    assert rel < 0.34 < rel_blend, (rel, rel_blend)


def test_pixels_whose_photos_agree_keep_the_blend():
    dirs, sd, tri, b = _photos_and_sun()
    rng = np.random.default_rng(5)
    photos = rng.uniform(0.2, 0.3, size=(len(dirs), 50, 3))  # lit everywhere: no shadow
    energy = np.full((len(sd), 3), 1.0 / len(sd))
    got, mixed = ss.relight_pixels(photos, dirs, SUN, sd, energy, tri, b)
    blend = np.einsum("sc,sk,skmc->mc", energy, b, photos[tri])
    assert not mixed.any()
    np.testing.assert_allclose(got, blend, rtol=1e-12)


def _spot_photos(dirs, centre_of, shape=(40, 40), sigma=0.8, peak=5.0, ground=0.2):
    """(K, H·W, 3) photos: a Gaussian highlight at `centre_of(ω)` (u, v) on a flat ground."""
    h, w = shape
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    out = []
    for d in dirs:
        c = centre_of(d)
        g = peak * np.exp(-0.5 * ((uu - c[0]) ** 2 + (vv - c[1]) ** 2) / sigma ** 2)
        out.append(np.repeat((ground + g).reshape(-1, 1), 3, axis=1) / 3)
    return np.stack(out)


def test_highlight_moves_to_the_suns_place_instead_of_three_faint_copies():
    dirs, sd, tri, b = _photos_and_sun()
    x0 = ss.tangent_coordinates(dirs, SUN)
    # The spot moves 16 px per radian of light direction (≈ 2.7 px between neighbouring
    # photos, within `DEFAULT_MATCH_PX`).
    a = np.array([[16.0, 4.0], [-3.0, 15.0]])

    def centre_of(d):
        return np.array([20.0, 20.0]) + a @ ss.tangent_coordinates(d[None], SUN)[0]

    shape = (40, 40)
    photos = _spot_photos(dirs, centre_of, shape)
    spec = hh.specular_excess(photos)
    spots = [hh.highlight_spots(s.reshape(shape + (3,))) for s in spec]
    assert all(len(s) == 1 for s in spots)
    # One sample direction: the sun's centre, in its triangle.
    s0 = int(np.argmin(np.linalg.norm(ss.tangent_coordinates(sd, SUN), axis=1)))
    js, bs = tri[s0], b[s0]
    got = hh.morph_highlights([spots[j] for j in js], bs, shape).sum(-1)
    blend = np.einsum("k,khw->hw", bs, spec[js].sum(-1).reshape(3, *shape))
    truth = _spot_photos(sd[s0:s0 + 1], centre_of, shape)[0].sum(-1).reshape(shape) - 0.2
    want_c = centre_of(sd[s0])
    vv, uu = np.mgrid[0:40, 0:40]

    def centroid(img):
        return np.array([(uu * img).sum(), (vv * img).sum()]) / img.sum()

    assert np.ptp(x0, axis=0).max() > 0  # the photos are spread around the sun
    assert np.linalg.norm(centroid(got) - want_c) < 0.3
    # The peak survives (cubic spline shift; measured 0.95 of the truth's); the blend's three
    # copies are far fainter (0.32).
    assert got.max() > 0.85 * truth.max(), (got.max(), truth.max())
    assert blend.max() < 0.5 * truth.max(), (blend.max(), truth.max())
    # Measured 0.57 against the blend's 6.06.
    assert float(np.linalg.norm(got - truth)) < 0.2 * float(np.linalg.norm(blend - truth))


def test_unmatched_highlights_stay_blended():
    """Two spots too far apart to be the same highlight are cross-faded, not moved."""
    shape = (30, 30)
    img_a = np.zeros(shape + (3,))
    img_a[5, 5] = 1.0
    img_b = np.zeros(shape + (3,))
    img_b[20, 20] = 1.0
    spots = [hh.highlight_spots(img_a), hh.highlight_spots(img_b), []]
    got = hh.morph_highlights(spots, np.array([0.5, 0.5, 0.0]), shape)
    np.testing.assert_allclose(got, 0.5 * img_a + 0.5 * img_b, atol=1e-12)


def _pixel_spot(centre, shape, sigma, mass):
    """(H, W) an isotropic Gaussian glint of `mass` integrated over each pixel's area
    (exact: a product of error-function differences), centred at (u, v) `centre`."""
    from scipy.special import erf

    h, w = shape

    def axis(n, c):
        e = np.arange(n + 1) - 0.5
        return 0.5 * np.diff(erf((e - c) / (np.sqrt(2) * sigma)))

    return mass * np.outer(axis(h, centre[1]), axis(w, centre[0]))


def test_a_glint_narrower_than_a_pixel_drawn_from_its_moments():
    """A glint of σ = 0.25 px moving 16 px per radian: the photos' pixel footprints are
    those of a point at their own sub-pixel phase, which a spline shift of their pixels
    cannot move (it rings and spreads); drawn as a Gaussian of the spot's energy and its
    moments less the pixel's own (Sheppard), integrated over the pixels, it is the truth's
    footprint (known: the pixel integral at the sample's exact position).
    Measured: error 0.11 (Gaussian) against 0.29 (spline) of the truth's norm."""
    dirs, sd, tri, b = _photos_and_sun()
    a = np.array([[16.0, 4.0], [-3.0, 15.0]])
    shape = (30, 30)

    def centre_of(d):
        return np.array([15.3, 14.6]) + a @ ss.tangent_coordinates(d[None], SUN)[0]

    imgs = [np.repeat(_pixel_spot(centre_of(d), shape, 0.25, 6.0)[..., None], 3, axis=2) / 3
            for d in dirs]
    spots = [hh.highlight_spots(np.where(im > 1e-3, im, 0.0)) for im in imgs]
    errs = {"spline": [], "gaussian": []}
    norm = []
    for s0 in range(0, len(sd), 4):
        truth = _pixel_spot(centre_of(sd[s0]), shape, 0.25, 6.0)
        norm.append(np.linalg.norm(truth))
        for model in errs:
            got = hh.morph_highlights([spots[j] for j in tri[s0]], b[s0], shape,
                                      shape_model=model).sum(-1)
            errs[model].append(np.linalg.norm(got - truth))
    rel = {m: float(np.sum(e) / np.sum(norm)) for m, e in errs.items()}
    assert rel["gaussian"] < 0.5 * rel["spline"], rel
    assert rel["gaussian"] < 0.25, rel


def test_spot_moments_remove_the_pixels_own_spread():
    """A Gaussian of σ = 0.8 px integrated over the pixels: its pixels' second moment is
    σ² + 1/12; `spot_moments` gives back σ² (to 2 %)."""
    img = np.repeat(_pixel_spot((10.4, 9.7), (21, 21), 0.8, 1.0)[..., None], 3, axis=2)
    (sp,) = hh.highlight_spots(img)
    cov = hh.spot_moments(sp)
    np.testing.assert_allclose(np.diag(cov), [0.64, 0.64], rtol=0.02)
    assert abs(cov[0, 1]) < 0.01


def test_a_glint_missing_from_a_triangle_photo_moves_along_its_track():
    """A glint that only shows for light directions on one side of a line through the
    tangent plane (it leaves the surface at a rim): at the sun's centre two photos of the
    triangle miss it, so `morph_highlights` cannot match it and leaves the third photo's copy
    where that photo has it; `morph_tracked` moves it along its track through the 12 photos
    (an affine fit) — known truth: its position at the sample direction (measured: 0.02 px
    off against 1.49 px)."""
    dirs, sd, tri, b = _photos_and_sun()
    x = ss.tangent_coordinates(dirs, SUN)
    a = np.array([[16.0, 4.0], [-3.0, 15.0]])
    shape = (40, 40)
    s0 = int(np.argmin(np.linalg.norm(ss.tangent_coordinates(sd, SUN), axis=1)))
    js, bs = tri[s0], b[s0]
    # The glint shows where n·x > c: on the side of the triangle's photo `keep` only.
    keep = int(js[np.argmax(bs)])
    others = [int(j) for j in js if j != keep]
    n = cv.normalize(np.append(x[keep] - x[others].mean(axis=0), 0.0))[:2]
    c = float(np.max(x[others] @ n)) + 0.3 * float(x[keep] @ n - np.max(x[others] @ n))
    seen = x @ n > c
    assert seen[keep] and not seen[others].any() and seen.sum() >= 3

    def centre_of(xx):
        return np.array([20.0, 20.0]) + a @ xx

    imgs = [np.repeat(_pixel_spot(centre_of(x[k]), shape, 0.8, 5.0)[..., None], 3, axis=2)
            if seen[k] else np.zeros(shape + (3,)) for k in range(len(dirs))]
    spots = [hh.highlight_spots(np.where(im > 1e-3, im, 0.0)) for im in imgs]
    tracks = hh.track_spots(spots, x)
    assert len(tracks[(keep, 0)]) == seen.sum()  # found in every photo that shows it
    xs = ss.tangent_coordinates(sd[s0:s0 + 1], SUN)[0]
    want = centre_of(xs)
    vv, uu = np.mgrid[0:shape[0], 0:shape[1]]

    def centroid(img):
        return np.array([(uu * img).sum(), (vv * img).sum()]) / img.sum()

    old = hh.morph_highlights([spots[j] for j in js], bs, shape).sum(-1)
    new = hh.morph_tracked(spots, tracks, x, js, bs, xs, shape).sum(-1)
    e_old = float(np.linalg.norm(centroid(old) - want))
    e_new = float(np.linalg.norm(centroid(new) - want))
    assert e_new < 0.3 and e_new < 0.25 * e_old, (e_new, e_old)
    np.testing.assert_allclose(new.sum(), old.sum(), rtol=1e-3)  # the same energy, moved



def test_a_firefly_in_a_shadow_is_dropped_a_glint_on_a_lit_surface_kept():
    """`lit_spots`: a one-pixel spot whose surroundings are as dark as a shadow (a render's
    firefly: the light does not reach that surface, so it cannot glint there) is left out; a
    glint of the same energy on a lit surface is kept."""
    shape = (30, 30)
    where = np.ones(shape, dtype=bool)
    diffuse = np.full(shape, 0.3)
    diffuse[:, :12] = 0.01  # a shadow over the left part
    img = np.zeros(shape + (3,))
    img[10, 5] = 0.2  # in the shadow: a firefly
    img[10, 20] = 0.2  # on the lit part: a glint
    spots = hh.highlight_spots(img)
    assert len(spots) == 2
    kept = hh.lit_spots(spots, diffuse, where, 0.25 * float(np.quantile(diffuse, 0.9)))
    assert [tuple(np.rint(s.centre).astype(int)) for s in kept] == [(20, 10)]
