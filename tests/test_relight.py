"""Relighting: the planar sum, radiometry, known-truth scenes, outputs, figures and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ffls import conventions as cv
from ffls import display
from ffls.capture.manifest import load_capture
from ffls.cli.main import main
from ffls.imaging.codec import read_exr, read_image, write_pfm
from ffls.relight import combine as rl
from ffls.relight import envmap as em
from ffls.relight import field as fl
from ffls.relight import figures as relight_figures
from ffls.relight import float16_product as fp
from ffls.relight import output as relight_output
from ffls.relight import weights as wt
from relight_scene import fibonacci_hemisphere, scene_normals, truth, write_capture


def rel_rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


# ---------------------------------------------------------------------------------------------
# The sum
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype,tol", [("float32", 1e-5), ("float16", 1e-3)])
@pytest.mark.parametrize("k", [1, 3])
def test_planar_sum_equals_float64_einsum(dtype, tol, k):
    rng = np.random.default_rng(k)
    photos = rng.gamma(1.0, 2.0, size=(17, 23, 29, 3)).astype(np.float32)
    w = rng.normal(size=(k, 17, 3))
    f = fl.field_from_images(photos, dtype=dtype)
    out = rl.relight_field(f, w)
    ref = np.einsum("kic,ihwc->khwc", w, photos.astype(np.float64))
    assert out.shape == (k, 23, 29, 3) and out.dtype == np.float32
    assert np.max(np.abs(out - ref)) < tol * np.max(np.abs(ref))
    single = rl.relight_field(f, w[0])
    # One relighting takes the matrix–vector kernel, several the matrix–matrix one: float32
    # sums in another order, equal to the rounding of the terms (not of a sum that cancels).
    assert single.shape == (23, 29, 3)
    assert np.max(np.abs(single - out[0])) < 1e-6 * np.max(np.abs(ref))


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("n,k", [(4, 1), (9, 2), (30, 5)])
def test_float16_product_over_many_blocks_equals_float64(monkeypatch, compiled, n, k):
    # 3 sub-blocks and a ragged tail, photo counts with and without a remainder of four
    if compiled and not fp.AVAILABLE:
        pytest.skip("numba not installed")
    monkeypatch.setattr(fp, "AVAILABLE", compiled)
    rng = np.random.default_rng(n)
    h, w_ = 7, 3 * fp.SUB_PIXELS // 7 + 5
    photos = rng.gamma(1.0, 2.0, size=(n, h, w_, 3)).astype(np.float32)
    photos[0, 0, 0] = 5e5  # beyond float16's range: the per-photo scale takes it
    w = rng.normal(size=(k, n, 3))
    f = fl.field_from_images(photos, dtype="float16")
    decoded = np.stack([f.photo(i) for i in range(n)]).astype(np.float64)
    ref = np.einsum("kic,ihwc->khwc", w, decoded)
    for threads in (1, 2):
        out = rl.relight_field(f, w, threads=threads)
        assert np.max(np.abs(out - ref)) < 1e-5 * np.max(np.abs(ref))


def test_float16_pixel_blocks_fit_the_accumulator_and_split_the_work():
    assert fp.pixel_block(1, 10**6, 2) * 4 <= fp.ACCUMULATOR_BYTES
    assert fp.pixel_block(8, 10**6, 2) * 4 * 8 <= fp.ACCUMULATOR_BYTES
    assert fp.pixel_block(1, 10**6, 2) % fp.SUB_PIXELS == 0
    # a small image still gives every thread a block
    assert -(-20_000 // fp.pixel_block(1, 20_000, 2)) >= 2


def test_float16_sum_stays_exact_with_huge_weights():
    rng = np.random.default_rng(0)
    photos = rng.random((5, 8, 8, 3)).astype(np.float32) * 1e4
    f = fl.field_from_images(photos, dtype="float16")
    w = np.full((5, 3), 1e30)  # w · scale · 2¹¹² would overflow float32
    out = rl.relight_field(f, w).astype(np.float64)
    ref = np.einsum("ic,ihwc->hwc", w, photos.astype(np.float64))
    assert np.all(np.isfinite(out)) and np.max(np.abs(out / ref - 1)) < 2e-3


# ---------------------------------------------------------------------------------------------
# Known truth, no renderer
# ---------------------------------------------------------------------------------------------


def test_one_texel_map_gives_that_photo_times_radiance_times_solid_angle(tmp_path):
    dirs = fibonacci_hemisphere(20)
    irr = np.linspace(0.5, 3.0, 20)
    cap = load_capture(write_capture(tmp_path / "c", dirs, irr))
    pixels = np.zeros((32, 64, 3), np.float32)
    pixels[9, 40] = (4.0, 2.0, 1.0)
    env = em.envmap_from_array(pixels)
    i = int(np.argmin(cv.angle_between_deg(dirs, env.directions[9, 40])))
    res = rl.relight_capture(cap, None, env, cache=False)
    photo_i = read_exr(cap.images[i]).astype(np.float64)
    expected = photo_i * np.array([4.0, 2.0, 1.0]) * env.solid_angles[9, 40] / irr[i]
    assert np.allclose(res.images[0], expected, rtol=1e-6, atol=1e-12)
    paper = rl.relight_capture(cap, None, env, use_irradiance=False, cache=False)
    assert np.allclose(paper.images[0], expected * irr[i], rtol=1e-6, atol=1e-12)


def test_irradiance_division_makes_lamp_distance_irrelevant_and_nothing_is_normalised(tmp_path):
    dirs = fibonacci_hemisphere(30)
    env = em.procedural_envmap("windows", 128)
    near = rl.relight_capture(load_capture(write_capture(tmp_path / "a", dirs,
                                                         np.linspace(0.2, 5.0, 30))),
                              None, env, cache=False).images[0]
    even = rl.relight_capture(load_capture(write_capture(tmp_path / "b", dirs)), None, env,
                              cache=False).images[0]
    assert np.allclose(near, even, rtol=1e-5, atol=1e-9)
    brighter = rl.relight_capture(load_capture(tmp_path / "b"), None, env.scaled(10.0),
                                  cache=False).images[0]
    assert np.allclose(brighter, 10 * even, rtol=1e-5)


def test_linear_filter_reproduces_a_small_sun_far_better_than_the_box_filter(tmp_path):
    # Measured on this scene: sun N = 50 1.1 % (box filter 7.3 %), N = 200 0.33 % (2.9 %); on
    # the smooth overcast sky the box filter, a midpoint rule, stays ahead (0.04 % against 0.22 %
    # at N = 200).  The limits are about twice the measured errors.
    normals, albedo = scene_normals()
    for n, sun_limit in ((50, 0.025), (200, 0.007)):
        cap = load_capture(write_capture(tmp_path / f"c{n}", fibonacci_hemisphere(n)))
        sun = em.procedural_envmap("sun", 256)
        want = truth(normals, albedo, sun)
        box = rel_rmse(rl.relight_capture(cap, None, sun, cache=False).images[0], want)
        res = rl.relight_capture(cap, None, [sun, sun.rotated(180.0)], cache=False,
                                 method="linear")
        assert rel_rmse(res.images[0], want) < sun_limit
        assert box > 4 * rel_rmse(res.images[0], want)
        assert rel_rmse(res.images[1], want) > 10 * rel_rmse(res.images[0], want)
    sky = em.procedural_envmap("overcast", 256)
    linear = rl.relight_capture(cap, None, sky, cache=False, method="linear").images[0]
    assert rel_rmse(linear, truth(normals, albedo, sky)) < 0.005


@pytest.mark.parametrize("name,n,limit", [("overcast", 200, 0.002), ("windows", 200, 0.01),
                                          ("sun", 400, 0.02), ("sun", 50, 0.12)])
def test_relit_lambertian_scene_matches_the_direct_integral(tmp_path, name, n, limit):
    # Lambertian shading is a smooth function of direction, so Voronoi quadrature with N lights
    # converges to it.  Measured: overcast 0.04 %, windows 0.5 %, sun 1.0 % (N = 400) and 7.3 %
    # (N = 50); the limits are about twice that.  The 180°-turned maps score 73 % and 40 %.
    cap = load_capture(write_capture(tmp_path / "c", fibonacci_hemisphere(n)))
    env = em.procedural_envmap(name, 256)
    normals, albedo = scene_normals()
    want = truth(normals, albedo, env)
    res = rl.relight_capture(cap, None, [env, env.rotated(180.0)], cache=False)
    good = rel_rmse(res.images[0], want)
    assert good < limit
    # negative control: the map's azimuth off by 180° must score far worse
    if name != "overcast":  # the overcast sky is rotation invariant
        assert rel_rmse(res.images[1], want) > 3 * good


def test_error_falls_with_the_number_of_photos(tmp_path):
    env = em.procedural_envmap("sun", 256)
    normals, albedo = scene_normals()
    want = truth(normals, albedo, env)
    errs = []
    for n in (25, 100, 400):
        cap = load_capture(write_capture(tmp_path / f"c{n}", fibonacci_hemisphere(n)))
        errs.append(rel_rmse(rl.relight_capture(cap, None, env, cache=False).images[0], want))
    assert errs[0] > errs[1] > errs[2]


def test_full_sphere_domain_uses_light_from_below(tmp_path):
    dirs = np.vstack([fibonacci_hemisphere(60), fibonacci_hemisphere(60) * [1, 1, -1]])
    cap = load_capture(write_capture(tmp_path / "c", dirs))
    env = em.procedural_envmap("overcast", 128)
    up = rl.relight_capture(cap, None, env, domain="upper", cache=False).images[0]
    full = rl.relight_capture(cap, None, env, domain="full", cache=False).images[0]
    normals, albedo = scene_normals()
    assert rel_rmse(full, truth(normals, albedo, env, "full")) < 0.02
    assert rel_rmse(up, truth(normals, albedo, env, "upper")) < 0.02


def test_rotations_in_one_pass_equal_separate_runs_and_subsets(tmp_path):
    cap = load_capture(write_capture(tmp_path / "c", fibonacci_hemisphere(40)))
    env = em.procedural_envmap("artificial", 128)
    batch = rl.relight_capture(cap, None, env, [0.0, 90.0, 360.0], cache=False)
    one = rl.relight_capture(cap, None, env.rotated(90.0), cache=False)
    assert np.allclose(batch.images[1], one.images[0], rtol=1e-5, atol=1e-9)
    assert np.allclose(batch.images[2], batch.images[0], rtol=1e-5, atol=1e-9)
    names = [f"images/{i:04d}.exr" for i in range(0, 40, 2)]
    sub = rl.relight_capture(cap, None, env, subset=names, cache=False)
    used = np.flatnonzero(np.any(sub.weights[0] != 0, axis=1))
    assert set(used) <= set(range(0, 40, 2)) and len(sub.lights.images) == 20


def test_a_rejected_unreadable_photo_does_not_stop_relighting(tmp_path):
    from ffls.errors import CaptureError
    from ffls.lights.lightsfile import read_lights, write_lights_json

    dirs = fibonacci_hemisphere(30)
    root = write_capture(tmp_path / "c", dirs)
    cap = load_capture(root)
    cap.images[3].write_bytes(b"truncated")
    env = em.procedural_envmap("overcast", 64)
    with pytest.raises(CaptureError, match="0003.exr"):  # its light is still accepted
        rl.relight_capture(cap, None, env, cache=False)
    data = read_lights(root / "lights.json")
    data.entries[3].status, data.entries[3].reason = "rejected", "cannot decode"
    write_lights_json(root / "lights.json", data)
    res = rl.relight_capture(cap, None, env, cache=False)
    assert len(res.lights.images) == 29 and np.all(np.isfinite(res.images))
    assert not np.any(res.weights[0, 3])


def test_lights_from_an_lp_file(tmp_path):
    from ffls.lights.lightsfile import read_lights, write_lp

    dirs = fibonacci_hemisphere(30)
    cap = load_capture(write_capture(tmp_path / "c", dirs))
    env = em.procedural_envmap("ceiling", 128)
    write_lp(tmp_path / "c" / "lights.lp", read_lights(tmp_path / "c" / "lights.json"))
    a = rl.relight_capture(cap, tmp_path / "c" / "lights.lp", env, use_irradiance=False,
                           cache=False).images[0]
    b = rl.relight_capture(cap, None, env, use_irradiance=False, cache=False).images[0]
    assert np.allclose(a, b, rtol=1e-5, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Outputs and figures
# ---------------------------------------------------------------------------------------------


def test_outputs(tmp_path):
    rng = np.random.default_rng(0)
    img = (rng.random((9, 11, 3)) * 4).astype(np.float32)
    relight_output.write_image(tmp_path / "a.exr", img)
    assert np.array_equal(read_exr(tmp_path / "a.exr"), img)
    relight_output.write_image(tmp_path / "h.exr", img, half=True)
    assert np.allclose(read_exr(tmp_path / "h.exr"), img, rtol=1e-3)
    relight_output.write_image(tmp_path / "a.png", img, exposure_ev=-2, operator="none")
    png = read_image(tmp_path / "a.png").pixels
    assert png.dtype == np.uint8
    lin = img * 0.25
    exp = np.round(255 * np.where(lin <= 0.0031308, 12.92 * lin,
                                  1.055 * np.minimum(lin, 1) ** (1 / 2.4) - 0.055))
    assert np.max(np.abs(png.astype(float) - np.clip(exp, 0, 255))) <= 1
    for op in display.TONEMAPS:
        t = display.tonemap(np.linspace(0, 100, 50)[:, None] * np.ones(3), 0.0, op)
        assert t.min() >= 0 and t.max() <= 1 and np.all(np.diff(t[:, 0]) >= 0)
    assert display.auto_exposure_ev(np.full((4, 4, 3), 0.2)) == pytest.approx(2.0)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_animation(tmp_path, suffix):
    import imageio.v3 as iio

    frames = [np.full((15, 21, 3), 40 * i, np.uint8) for i in range(5)]
    relight_output.write_animation(tmp_path / f"t{suffix}", frames, fps=5)
    back = iio.imread(tmp_path / f"t{suffix}", index=None)
    assert back.shape[0] == 5 and back.shape[1] >= 15 and back.shape[2] >= 21


def test_disc_figures_are_oriented_as_documented(tmp_path):
    # light from the camera's right (+y) is on the right of the disc, from behind (−x) on top
    right = np.zeros((64, 128, 3), np.float32)
    right[16:32, 88:104] = 1.0  # around u = 0.75 (+y), θ 45°–90°
    disc = relight_figures.hemisphere_disc(em.envmap_from_array(right), 64).mean(-1)
    assert disc[:, 40:].sum() > 0 and disc[:, :24].sum() == 0
    back = np.zeros((64, 128, 3), np.float32)
    back[16:32, 56:72] = 1.0  # around u = 0.5 (−x)
    disc = relight_figures.hemisphere_disc(em.envmap_from_array(back), 64).mean(-1)
    assert disc[:24].sum() > 0 and disc[40:].sum() == 0
    env = em.procedural_envmap("ceiling", 128)
    dirs = fibonacci_hemisphere(50)
    paths = relight_figures.write_figures(tmp_path / "f", env, dirs, size=96)
    assert [p.name for p in paths] == ["fig6_hemisphere.png", "fig8_voronoi.png",
                                       "fig8_resampled.png"]
    for p in paths:
        assert read_image(p).pixels.shape == (96, 96, 3)
    res = relight_figures.resampled_disc(env, dirs, 96)
    inside = relight_figures._disc_grid(96)[0]
    # the resampled map is piecewise constant: about one colour per cell
    assert len(np.unique(res[inside].round(6), axis=0)) <= 50
    # with the linear filter, the triangles: white on the arc midway between two neighbours
    paths = relight_figures.write_figures(tmp_path / "g", env, dirs, size=256, method="linear")
    assert paths[-1].name == "fig8_triangles.png"
    img = read_image(paths[-1]).pixels
    tri = wt.triangulate(dirs)
    i, j = next((a, b) for a, b in tri.simplices[:, :2] if max(a, b) < len(dirs))
    mid = cv.normalize(dirs[i] + dirs[j])
    u, v = cv.direction_to_disc(mid[None])[0]
    col, row = int((u + 1) / 2 * 256), int((1 - v) / 2 * 256)
    assert np.all(img[row, col] == 255)


# ---------------------------------------------------------------------------------------------
# The command line
# ---------------------------------------------------------------------------------------------


def test_cli_relight(tmp_path, capsys):
    cap = write_capture(tmp_path / "c", fibonacci_hemisphere(30))
    out = tmp_path / "out.exr"
    rc = main(["-q", "relight", str(cap), "--envmap", "procedural:sun", "-o", str(out),
               "--figures", str(tmp_path / "figs"), "--rotate", "30", "--exposure", "1"])
    assert rc == 0
    env = em.load_envmap("procedural:sun", rotate_deg=30, exposure_ev=1)
    want = rl.relight_capture(load_capture(cap), None, env, cache=False).images[0]
    assert np.allclose(read_exr(out), want, rtol=1e-5, atol=1e-9)
    assert len(list((tmp_path / "figs").glob("*.png"))) == 3
    # the smooth reconstruction
    rc = main(["-q", "relight", str(cap), "--envmap", "procedural:sun", "-o",
               str(tmp_path / "linear.exr"), "--filter", "linear"])
    assert rc == 0
    want = rl.relight_capture(load_capture(cap), None, em.load_envmap("procedural:sun"),
                              cache=False, method="linear").images[0]
    assert np.allclose(read_exr(tmp_path / "linear.exr"), want, rtol=1e-5, atol=1e-9)
    # several maps into a folder, PNG
    rc = main(["-q", "relight", str(cap), "--envmap", "procedural:sun", "--envmap",
               "procedural:ceiling", "-o", str(tmp_path / "many"), "--format", "png",
               "--auto-exposure", "--tonemap", "filmic"])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "many").iterdir()) == ["ceiling.png", "sun.png"]
    # a turntable
    rc = main(["-q", "relight", str(cap), "--envmap", "procedural:artificial", "-o",
               str(tmp_path / "turn.gif"), "--turntable", "4", "--auto-exposure"])
    assert rc == 0 and (tmp_path / "turn.gif").stat().st_size > 0
    capsys.readouterr()


def test_cli_errors_are_one_line(tmp_path, capsys):
    cap = write_capture(tmp_path / "c", fibonacci_hemisphere(10))
    bad = np.ones((16, 32, 3), np.float32)
    bad[2, 3] = np.nan
    write_pfm(tmp_path / "nan.pfm", bad)
    rc = main(["relight", str(cap), "--envmap", str(tmp_path / "nan.pfm"), "-o",
               str(tmp_path / "o.exr")])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "\n" not in err and "nan.pfm" in err and "NaN" in err
    rc = main(["relight", str(cap), "--envmap", "procedural:sun", "-o", str(tmp_path / "o.mp4")])
    assert rc == 2 and "--turntable" in capsys.readouterr().err
    (tmp_path / "c" / "lights.json").unlink()
    rc = main(["relight", str(cap), "--envmap", "procedural:sun", "-o", str(tmp_path / "o.exr")])
    err = capsys.readouterr().err
    assert rc == 1 and "lights.json" in err and "ffls lights" in err


def test_cli_envmap(tmp_path, capsys):
    assert main(["envmap", "make", "sun", "-o", str(tmp_path / "sun.exr"), "--width", "64"]) == 0
    assert np.array_equal(read_exr(tmp_path / "sun.exr"), em.make_procedural("sun", 64))
    assert main(["envmap", "info", str(tmp_path / "sun.exr"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["layout"] == "latlong" and info["solid_angle_sum_sr"] == pytest.approx(4 * np.pi)
    assert main(["envmap", "convert", str(tmp_path / "sun.exr"), "-o", str(tmp_path / "r.exr"),
                 "--rotate", "90"]) == 0
    rot = em.read_envmap(tmp_path / "r.exr")
    assert em.envmap_info(rot)["brightest_phi_deg"] == pytest.approx(-135, abs=4)
    with pytest.raises(SystemExit) as info:
        main(["envmap", "make", "moon", "-o", str(tmp_path / "m.exr")])
    assert info.value.code == 2
    capsys.readouterr()


# ---------------------------------------------------------------------------------------------
# Against an independent renderer (Mitsuba, via ffls.synth)
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_relight_matches_a_mitsuba_render_of_the_same_map(tmp_path):
    """40 Fibonacci directional photos at 96×72 (direct lighting) vs Mitsuba's render of the
    scene under the map's upper hemisphere.

    Asserted: overcast < 6 % relative RMSE (measured 3.4 %: a smooth sky is reproduced well even
    by 40 cells; the truth's own Monte Carlo noise at 512 spp is below 1 %) and, for the sun map,
    the correct orientation beats the map turned by 180° by more than 3× (measured 21 % vs 129 %:
    40 cells cannot place a 2° sun's shadows, which is the paper's figure 9 point).
    """
    synth = pytest.importorskip("ffls.synth.render")
    from ffls.synth.config import SynthConfig

    cfg = SynthConfig(light="directional", layout="fibonacci", count=40, width=96, height=72,
                      spp=16, envmaps=("procedural:overcast", "procedural:sun"),
                      envmap_spp=512, direct_only=True)
    root = synth.render_capture(tmp_path / "syn", cfg)
    t = json.loads((root / "truth.json").read_text())
    lights = rl.Lights([e["image"] for e in t["lights"]],
                       np.array([e["direction_stage"] for e in t["lights"]]),
                       np.array([e["irradiance"] for e in t["lights"]]))
    cap = load_capture(root)
    scores = {}
    for item in t["envmaps"]:
        want = read_exr(root / item["image"])
        env = em.load_envmap(item["source"])
        res = rl.relight_capture(cap, lights, env, [0.0, 180.0], cache=False)
        scores[item["source"]] = [rel_rmse(img, want) for img in res.images]
    assert scores["procedural:overcast"][0] < 0.06
    good, flipped = scores["procedural:sun"]
    assert good < 0.3 and flipped > 3 * good
