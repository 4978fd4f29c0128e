"""ffls.composite.hardlight: a box on a table under a sun between the captured directions.

Analytic captures (ray casting, no renderer): a Lambertian box standing on a Lambertian table,
seen obliquely by a pinhole camera, under directional lights (Fibonacci hemisphere); the
surface capture is the table alone.  The truth under a small sun is the same ray casting
under every texel of the sun, so the cast shadow's place is known to the pixel.
"""

from __future__ import annotations

import numpy as np
import pytest

from ffls import conventions as cv
from ffls.capture.manifest import load_capture
from ffls.composite import hardlight as hl
from ffls.composite.pipeline import composite_captures
from ffls.relight import envmap as em
from relight_scene import fibonacci_hemisphere

W, H, FX = 160, 120, 170.0
RADIUS = 0.03  # the spheres' radius: the table is z = −R
TABLE_Z = -RADIUS
BOX_LO = np.array([-0.05, -0.04, TABLE_Z])
BOX_HI = np.array([0.05, 0.04, TABLE_Z + 0.14])
TABLE_ALBEDO, BOX_ALBEDO = 0.5, np.array([0.7, 0.4, 0.2])
CAMERA = np.array([1.0, 0.0, 0.75])  # stage frame
SUN = cv.normalize(np.array([-0.55, -0.62, 0.45]))  # 26.7° up, behind the box on the left


def stage_frame() -> cv.StageFrame:
    """Camera at `CAMERA` looking at the origin; stage +y is the camera's right."""
    f = cv.normalize(-CAMERA)
    right = np.array([0.0, 1.0, 0.0])
    down = np.cross(f, right)
    m = np.stack([right, down, f])  # rows: camera axes in stage coordinates
    return cv.StageFrame(-m @ CAMERA, m.T)


def _slab(origin, d, lo, hi):
    """Ray–box intersection (slab method): entry t (inf when missed) and the entry axis."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - origin) / d
        t1 = (hi - origin) / d
    tn = np.nanmax(np.minimum(t0, t1), axis=-1)
    tf = np.nanmin(np.maximum(t0, t1), axis=-1)
    axis = np.nanargmax(np.minimum(t0, t1), axis=-1)
    hit = (tf >= np.maximum(tn, 1e-9))
    return np.where(hit, tn, np.inf), axis


def render(with_box: bool, direction, irradiance: float = 1.0,
           offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(H, W, 3) radiance under one directional light of irradiance E (no interreflection),
    each pixel sampled at its centre shifted by `offset` (du, dv) pixels."""
    stage = stage_frame()
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    vv, uu = vv + offset[1], uu + offset[0]
    K = cv.intrinsic_matrix(FX, FX, (W - 1) / 2, (H - 1) / 2)
    rays = stage.directions_to_stage(cv.pixels_to_rays(np.stack([uu.ravel(), vv.ravel()], 1), K))
    light = cv.normalize(np.asarray(direction, float))
    tp = (TABLE_Z - CAMERA[2]) / rays[:, 2]
    out = np.zeros((H * W, 3))
    ground = TABLE_ALBEDO / np.pi * irradiance * max(light[2], 0.0)
    out[:] = np.where((tp > 0)[:, None], ground, 0.0)
    if with_box:
        tb, axis = _slab(CAMERA[None], rays, BOX_LO, BOX_HI)
        on_box = tb < tp
        p = CAMERA[None] + tb[:, None] * rays
        n = np.zeros((H * W, 3))
        n[np.arange(H * W), axis] = -np.sign(rays[np.arange(H * W), axis])
        shade = np.clip(n @ light, 0, None)[:, None] * BOX_ALBEDO / np.pi * irradiance
        g = CAMERA[None] + tp[:, None] * rays
        ts, _ = _slab(g + 1e-9 * light, np.broadcast_to(light, g.shape), BOX_LO, BOX_HI)
        shadowed = np.isfinite(ts) & ~on_box
        out[shadowed] = 0.0
        out[on_box] = shade[on_box]
        del p
    return out.reshape(H, W, 3).astype(np.float32)


def silhouette() -> np.ndarray:
    return render(True, [0, 0, 1])[..., 1] != render(False, [0, 0, 1])[..., 1]


def write(root, with_box: bool, directions):
    from ffls.imaging.codec import write_exr
    from ffls.lights.lightsfile import LightEntry, LightsData, SphereRecord, write_lights_json

    (root / "images").mkdir(parents=True, exist_ok=True)
    entries = []
    for i, d in enumerate(directions):
        name = f"images/{i:04d}.exr"
        write_exr(root / name, render(with_box, d))
        entries.append(LightEntry(image=name, direction=np.asarray(d), irradiance=1.0))
    (root / "ffls.toml").write_text(
        f"[camera]\nfx = {FX}\nfy = {FX}\ncx = {(W - 1) / 2}\ncy = {(H - 1) / 2}\n"
        f"width = {W}\nheight = {H}\n[spheres]\nradius = {RADIUS}\n"
        "[images]\nglob = \"images/*.exr\"\n")
    stage = stage_frame()
    # Spheres far out of view: only their radius (the table's height) is used.
    far = [stage.points_to_camera(np.array([[-3.0, y, 0.0]]))[0] for y in (-2.0, 2.0)]
    write_lights_json(root / "lights.json", LightsData(
        stage=stage, entries=entries, spheres=[SphereRecord(c, RADIUS) for c in far]))
    return load_capture(root)


SKY = 0.1  # uniform sky radiance: irradiance π · 0.1 on the table, a third of the sun's


def sun_map(direction=SUN, radius_deg: float = 1.5, height: int = 64,
            sky: float = SKY) -> em.EnvMap:
    """A uniform sky with a small uniform sun disc of unit irradiance (lat-long)."""
    u, v = cv.latlong_texel_uv(height, 2 * height)
    sup = 8
    acc = np.zeros((height, 2 * height))
    for dv in (np.arange(sup) + 0.5) / sup - 0.5:
        for du in (np.arange(sup) + 0.5) / sup - 0.5:
            d = cv.latlong_to_direction(u + du / (2 * height), v + dv / height)
            acc += d @ direction >= np.cos(np.radians(radius_deg))
    omega = 2 * np.pi * (1 - np.cos(np.radians(radius_deg)))
    px = np.repeat((acc / sup ** 2 / omega + sky)[..., None], 3, axis=-1)
    return em.envmap_from_array(px.astype(np.float32), "latlong")


def truth_under(env: em.EnvMap, with_box: bool, sky: float = 0.0,
                sky_height: int = 24) -> np.ndarray:
    """The ray-cast truth: every texel of `env` above `sky` radiance (the sun) as a light,
    plus a uniform sky of radiance `sky` through the texels of a `sky_height`-row map."""
    d, L, om = env.texels("upper")
    out = np.zeros((H, W, 3))
    for di, li, oi in zip(d, L - sky, om, strict=True):
        if li.sum() > 1e-6:
            out += render(with_box, di) * (li * oi)
    if sky > 0:
        coarse = em.envmap_from_array(np.full((sky_height, 2 * sky_height, 3), sky, np.float32),
                                      "latlong")
        for di, li, oi in zip(*coarse.texels("upper"), strict=True):
            out += render(with_box, di) * (li * oi)
    return out.astype(np.float32)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("hardlight")
    dirs = fibonacci_hemisphere(100, 0.08)
    obj = write(root / "object", True, dirs)
    surf = write(root / "surface", False, dirs)
    env = sun_map()
    return {"object": obj, "surface": surf, "dirs": dirs, "env": env,
            "truth": truth_under(env, True, SKY), "bg": truth_under(env, False, SKY)}


def shadow_centroid(image, background):
    """Centroid (u, v) of the table pixels darker than half the background."""
    m = (image.sum(-1) < 0.5 * background.sum(-1)) & ~silhouette()
    v, u = np.nonzero(m)
    return np.array([u.mean(), v.mean()]), m


def test_split_takes_a_small_sun_and_leaves_a_broad_source():
    env = sun_map()
    light = hl.split_concentrated(env, 2 * np.pi / 100)
    # ∫ L dΩ: the sun's 1 and the sky behind its texels, of the sun's 1 and the sky's 2π·SKY.
    want = (1.0 + SKY * float(light.solid_angles.sum())) / (1.0 + 2 * np.pi * SKY)
    assert light.fraction == pytest.approx(want, rel=0.01)
    mean = cv.normalize(light.energy.sum(-1) @ light.directions)
    assert cv.angle_between_deg(mean, SUN) < 0.5
    assert float(light.rest.pixels.max()) == pytest.approx(SKY)
    # A 15° source is larger than a capture cell (≈ 3.6° across at N = 100): kept in the map.
    broad = sun_map(radius_deg=15.0)
    assert len(hl.split_concentrated(broad, 2 * np.pi / 100).directions) == 0


def _carving_inputs(dirs):
    """The table plane, the matte, and the photo/table ratio with where it is known, of the
    box scene rendered under `dirs`."""
    plane = hl.table_plane(cv.intrinsic_matrix(FX, FX, (W - 1) / 2, (H - 1) / 2), stage_frame(),
                           (W, H), TABLE_Z)
    photos = np.stack([render(True, d) for d in dirs]).sum(-1)
    table = np.stack([render(False, d) for d in dirs]).sum(-1)
    matte = silhouette().astype(np.float32)
    known = hl.table_mask(plane, matte, None)[None] & (table > 0)
    ratio = np.where(known, photos / np.maximum(table, 1e-12), 1.0)
    return plane, matte, ratio, known


def test_carved_hull_casts_the_shadow_between_captured_directions(scene):
    """The hull's shadow under the sun (≥ 4° from every photo's light) against the box's."""
    dirs = scene["dirs"]
    assert np.min(cv.angle_between_deg(dirs, SUN)) > 3.0
    plane, matte, ratio, known = _carving_inputs(dirs)
    hull = hl.carve_hull(plane, matte, dirs, hl.lit_masks(ratio, known, erode_px=0))
    g = plane.points.reshape(-1, 3)
    hit, _ = hl.first_hits(hull, g, SUN)
    got = hit.reshape(H, W) & hl.table_mask(plane, matte, None, 0)
    want = (render(True, SUN)[..., 0] == 0) & hl.table_mask(plane, matte, None, 0)
    iou = (got & want).sum() / (got | want).sum()
    err = np.linalg.norm(np.argwhere(got).mean(0) - np.argwhere(want).mean(0))
    # The nearest photo's shadow, what the box filter puts there.
    near = dirs[np.argmax(dirs @ SUN)]
    box = (render(True, near)[..., 0] == 0) & hl.table_mask(plane, matte, None, 0)
    err_box = np.linalg.norm(np.argwhere(box).mean(0) - np.argwhere(want).mean(0))
    assert iou > 0.85, iou
    assert err < 1.0, err
    assert err_box > 3 * err, (err_box, err)


def _sun_shadow_iou(dirs_carve, tolerance_deg, votes=1):
    """IoU of the hull's shadow under the sun with the box's, the photos taken under the true
    `scene` lights but carved with `dirs_carve`."""
    plane, matte, ratio, known = _carving_inputs(fibonacci_hemisphere(100, 0.08))
    hull = hl.carve_hull(plane, matte, dirs_carve, hl.lit_masks(ratio, known),
                         tolerance_deg=tolerance_deg, votes=votes)
    hit, _ = hl.first_hits(hull, plane.points.reshape(-1, 3), SUN)
    on_table = hl.table_mask(plane, matte, None, 0)
    got = hit.reshape(H, W) & on_table
    want = (render(True, SUN)[..., 0] == 0) & on_table
    return (got & want).sum() / (got | want).sum()


def test_carving_tolerates_the_lights_direction_error():
    """Lights 2° off (estimated ones: median 1°, a few 6°) carve the hull thin; the tolerance
    keeps it (measured IoU 0.93 exact, 0.69 2° off, 0.91 2° off with the tolerance)."""
    dirs = fibonacci_hemisphere(100, 0.08)
    rng = np.random.default_rng(7)
    kick = rng.normal(size=dirs.shape)
    kick -= (kick * dirs).sum(1, keepdims=True) * dirs  # tangent: a pure direction error
    off = cv.normalize(dirs + np.radians(2.0) * cv.normalize(kick))
    exact = _sun_shadow_iou(dirs, 0.0)
    naive = _sun_shadow_iou(off, 0.0)
    tolerant = _sun_shadow_iou(off, 2.0)
    assert naive < exact - 0.15, (naive, exact)
    assert tolerant > naive + 0.15, (tolerant, naive)
    assert tolerant > 0.85, tolerant


def test_tolerance_is_the_lights_files_sphere_disagreement():
    from ffls.composite.pipeline import direction_tolerance_deg
    from ffls.lights.lightsfile import LightEntry, LightsData

    def entry(*dis):
        return LightEntry("a.exr", direction=np.array([0, 0, 1.0]), per_sphere=[
            {"sphere": i, "used": True, "disagreement_deg": d} for i, d in enumerate(dis)])

    data = LightsData(stage=None, entries=[entry(0.2, 0.4, 0.9), entry(1.0, 2.0),
                                           entry(0.1, 0.3, 0.5)])
    assert direction_tolerance_deg(data) == pytest.approx(0.4)  # median of 0.4, 1.5, 0.3
    assert direction_tolerance_deg(LightsData(stage=None, entries=[LightEntry("a.exr")])) == 0.0


def test_composite_with_carving_puts_the_sun_shadow_in_place(scene):
    want, bg = scene["truth"], scene["bg"]
    changed = np.abs(want.sum(-1) - bg.sum(-1)) > 0.05 * np.maximum(bg.sum(-1), 1e-12)
    err, centre = {}, {}
    for name, method, hard in (("box", "voronoi", "off"), ("linear", "linear", "off"),
                               ("carve", "voronoi", "carve")):
        res = composite_captures(scene["object"], scene["surface"], bg, scene["env"],
                                 method=method, hard_light=hard, cache=False)
        c = res.image
        err[name] = float(np.sqrt(np.mean((c[changed] - want[changed]) ** 2))
                          / np.sqrt(np.mean(want[changed] ** 2)))
        centre[name] = shadow_centroid(c, bg)[0]
    true_centre = shadow_centroid(want, bg)[0]
    off = {k: float(np.linalg.norm(v - true_centre)) for k, v in centre.items()}
    assert off["carve"] < 1.0, off
    assert off["box"] > 3 * off["carve"], off
    assert err["carve"] < 0.6 * min(err["box"], err["linear"]), err


def test_a_map_without_hard_light_composites_as_before(scene):
    sky = em.envmap_from_array(np.full((32, 64, 3), 0.3, np.float32), "latlong")
    bg = truth_under(sky, False, 0.3)
    a = composite_captures(scene["object"], scene["surface"], bg, sky, cache=False)
    b = composite_captures(scene["object"], scene["surface"], bg, sky, cache=False,
                           hard_light="carve")
    assert b.hard_light is None
    np.testing.assert_array_equal(a.image, b.image)


def test_cli_hard_light_option(scene, tmp_path):
    from ffls.cli.main import main
    from ffls.imaging.codec import read_exr, write_exr

    write_exr(tmp_path / "bg.exr", scene["bg"])
    em_path = tmp_path / "sun.exr"
    write_exr(em_path, scene["env"].pixels)
    out = tmp_path / "c.exr"
    rc = main(["composite", str(scene["object"].root), "--surface", str(scene["surface"].root),
               "--background", str(tmp_path / "bg.exr"), "--envmap", str(em_path),
               "-o", str(out), "--hard-light", "carve", "--no-cache"])
    assert rc == 0
    got = read_exr(out)
    want = composite_captures(scene["object"], scene["surface"], scene["bg"], scene["env"],
                              hard_light="carve", cache=False).image
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_subpixel_shadow_edges_carve_the_hull_to_its_size(scene):
    """Carving "between four lit pixel centres" leaves the hull up to a pixel fat all round,
    so its shadow under the sun is too large; the edge at the ½ iso-line of the ratio's lit
    coverage (`lit_coverage`, bilinear) carves to the box's size (known truth: the box's
    shadow ray cast under the sun; the photos are pixel areas, 3 × 3 samples a pixel, so an
    edge crossing a pixel leaves it partly lit).  Measured: shadow area 1.08× the
    truth's (IoU 0.924) with pixel edges, 0.97× (IoU 0.932) with sub-pixel ones."""
    dirs = scene["dirs"]
    plane = hl.table_plane(cv.intrinsic_matrix(FX, FX, (W - 1) / 2, (H - 1) / 2), stage_frame(),
                           (W, H), TABLE_Z)
    offs = [(du, dv) for du in (-1 / 3, 0.0, 1 / 3) for dv in (-1 / 3, 0.0, 1 / 3)]
    photos = np.stack([np.mean([render(True, d, offset=o) for o in offs], axis=0)
                       for d in dirs]).sum(-1)
    table = np.stack([render(False, d) for d in dirs]).sum(-1)
    matte = silhouette().astype(np.float32)
    known = hl.table_mask(plane, matte, None)[None] & (table > 0)
    ratio = np.where(known, photos / np.maximum(table, 1e-12), 1.0)
    lit = hl.lit_masks(ratio, known, erode_px=0)
    shade = hl.shade_masks(ratio, known)
    on_table = hl.table_mask(plane, matte, None, 0)
    want = (render(True, SUN)[..., 0] == 0) & on_table
    out = {}
    for name, cover in (("pixel", None), ("subpixel", hl.lit_coverage(ratio, known, shade))):
        hull = hl.carve_hull(plane, matte, dirs, lit, coverage=cover)
        hit, _ = hl.first_hits(hull, plane.points.reshape(-1, 3), SUN)
        got = hit.reshape(H, W) & on_table
        out[name] = (got.sum() / want.sum(), (got & want).sum() / (got | want).sum())
    assert abs(out["subpixel"][0] - 1.0) < 0.5 * abs(out["pixel"][0] - 1.0), out
    assert out["subpixel"][1] > out["pixel"][1], out
