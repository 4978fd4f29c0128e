"""The report: figure helpers on inputs with known answers, the HTML, and a real browser.

The capture here is drawn analytically (Lambertian spheres on a floor, no renderer): its
``lights.json`` holds the true directions turned by exactly 2°, so the report's error table must
show 2.0° everywhere; its relit images are the truth scaled by 1/1.1, so the relative error must
read 9.1 %.  The browser test opens the report in Debian's Chromium through Playwright (never
``playwright install``) and checks that every picture decoded.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from ffls import conventions as cv
from ffls.imaging import codec as io
from ffls.report import figures as fg
from ffls.report.build import (
    RelitResult,
    SubsetResult,
    build_report,
    env_disc_picture,
    gather_inputs,
    relative_rmse,
    voronoi_pictures,
)
from ffls.report.html import Picture, Row, Section, Table, Text, render_html, write_report

CHROMIUM = Path("/usr/bin/chromium")

# --------------------------------------------------------------------------------------------
# Figure helpers
# --------------------------------------------------------------------------------------------


def test_tonemap_brings_the_percentile_to_the_target():
    img = np.full((10, 10, 3), 2.0, np.float32)
    assert fg.display_scale(img) == pytest.approx(0.8 / 2.0)  # display.DISPLAY_TARGET
    # one rule everywhere: the EV of the relit previews is the same scale in stops
    from ffls.display import auto_exposure_ev

    assert 2.0 ** auto_exposure_ev(img) == pytest.approx(fg.display_scale(img))
    # a black background (velvet) does not drag the exposure up: only lit pixels count
    velvet = img.copy()
    velvet[:8] = 0.0
    assert fg.display_scale(velvet) == pytest.approx(0.8 / 2.0)
    out = fg.tonemap(img)
    expected = round(255 * float(cv_srgb(0.8)))
    assert out.dtype == np.uint8 and np.all(out == expected)
    # NaN and negatives show black, never raise
    img[0, 0] = np.nan
    img[0, 1] = -5
    out = fg.tonemap(img, 0.5)
    assert tuple(out[0, 0]) == (0, 0, 0) and tuple(out[0, 1]) == (0, 0, 0)


def cv_srgb(v: float) -> float:
    return 12.92 * v if v <= 0.0031308 else 1.055 * v ** (1 / 2.4) - 0.055


def test_error_table_bins_like_table_1():
    # one photo at each of three known (θ, φ) cells; φ = −40 folds onto 40 (left–right symmetry)
    theta = np.array([10.0, 30.0, 30.0, 70.0])
    phi = np.array([0.0, 40.0, -40.0, 180.0])
    err = np.array([1.0, 2.0, 4.0, 7.0])
    thetas, phis, mean, count = fg.error_table(theta, phi, err)
    assert thetas[:8] == [0, 10, 20, 30, 40, 50, 60, 70] and phis == list(range(0, 181, 20))
    assert mean[0, 1] == 1.0 and count[0, 1] == 1
    assert mean[2, 3] == 3.0 and count[2, 3] == 2
    assert mean[9, 7] == 7.0
    assert count.sum() == 4 and np.isnan(mean[1, 1])


def test_contact_sheet_frames_flagged_tiles_red():
    t = np.zeros((6, 8, 3), np.uint8)
    sheet = fg.contact_sheet([t, t, None], [False, True, False], columns=3, border=2)
    assert sheet.shape == (10, 36, 3)
    assert tuple(sheet[0, 12 + 1]) == (220, 30, 30)  # frame of the flagged tile
    assert tuple(sheet[0, 1]) == (255, 255, 255)
    assert tuple(sheet[5, 24 + 5]) == (128, 128, 128)  # unreadable photo drawn grey


def test_cap_outline_stays_at_its_angle():
    center = cv.direction_from_angles(40.0, 30.0)
    outline = fg.cap_outline(center, 20.0)
    ok = np.all(np.isfinite(outline), axis=1)
    d = cv.disc_to_direction(outline[ok])
    assert np.allclose(cv.angle_between_deg(d, center), 20.0, atol=1e-6)


def test_relative_rmse():
    a = np.random.default_rng(0).random((5, 6, 3))
    assert relative_rmse(a / 1.1, a) == pytest.approx(0.1 / 1.1)
    assert relative_rmse(a, a) == 0.0


# --------------------------------------------------------------------------------------------
# Light-map pictures: orientation and the Voronoi resampling
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def maps():
    from ffls.relight.envmap import procedural_envmap

    return {n: procedural_envmap(n, 128) for n in ("artificial", "windows", "overcast")}


def test_env_disc_picture_puts_the_windows_right_and_red_at_the_back(maps):
    win = env_disc_picture(maps["windows"], 96).astype(float)
    lum = win.sum(axis=2)
    assert lum[:, 60:].mean() > 1.5 * lum[:, :36].mean()  # windows on the camera's right (+y)
    art = env_disc_picture(maps["artificial"], 96).astype(float)
    top, bottom = art[8:40, 30:66], art[56:88, 30:66]  # back (−x) up, camera side (+x) down
    assert top[..., 0].mean() > 2 * top[..., 1].mean()  # red behind the object
    assert bottom[..., 1].mean() > 0.6 * bottom[..., 0].mean()  # yellow in front
    assert bottom[..., 1].mean() > 2 * top[..., 1].mean()


def _disc_dirs(size):
    c = (np.arange(size) + 0.5) / size * 2 - 1
    a, b = np.meshgrid(c, -c)
    inside = a * a + b * b <= 1.0
    return cv.disc_to_direction(np.stack([a, b], axis=-1)), inside


def test_voronoi_pictures_show_flat_cells_and_the_map_is_conserved(maps):
    from ffls.relight.weights import assign_texels, resampled_map, voronoi_weights

    env = maps["artificial"]
    sites = cv.direction_from_angles([20.0, 50.0, 50.0, 70.0], [0.0, 90.0, 200.0, 300.0])
    cells, res = voronoi_pictures(sites, env, size=120)
    assert cells.shape == res.shape == (120, 120, 3)
    dirs, inside = _disc_dirs(120)
    assert np.all(res[~inside] == 255) and np.all(cells[~inside] == 255)
    # each pixel's nearest light by angle (brute force): the resampled picture is one colour
    # per cell, and cells differ
    labels = np.argmin(cv.angle_between_deg(dirs[inside][:, None], sites[None]), axis=1)
    colours = []
    for k in range(len(sites)):
        mine = res[inside][labels == k].astype(int)
        assert np.all(mine == mine[0]), f"cell {k} is not flat"
        colours.append(tuple(mine[0]))
    assert len(set(colours)) == len(sites)
    # the red back cell (φ = 200° is behind) is redder than the front one (φ = 0°)
    assert colours[2][0] > colours[2][1] and colours[0][1] > colours[2][1]
    # the pipeline's resampled map integrates to the weights (energy conserved)
    r = resampled_map(assign_texels(sites, env), env)
    total = np.einsum("hw,hwc->c", env.domain_mask() * env.solid_angles, r.astype(float))
    assert np.allclose(total, voronoi_weights(sites, env).sum(axis=0), rtol=1e-5)
    assert np.allclose(total, env.integral("upper"), rtol=1e-5)


# --------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------


def _png(h=4, w=5, value=100):
    return fg.png_bytes(np.full((h, w, 3), value, np.uint8))


def test_html_escapes_text_and_writes_assets(tmp_path):
    sections = [Section("a", "A <b>", [
        Text("x < y & \"z\""),
        Picture("p one", _png(), "cap <i>"),
        Row((Picture("p one", _png(value=3)), Picture("two", _png()))),
        Table(("k", "v"), (("<script>", "1.5 %"),)),
    ])]
    text, files = render_html("T", sections, embed=True)
    assert "<script>" not in text and "&lt;script&gt;" in text and "<b>" not in text
    assert files == {} and text.count("data:image/png;base64,") == 3
    out = write_report(tmp_path / "r.html", "T", sections, embed=False)
    html = out.read_text()
    srcs = re.findall(r'<img src="([^"]+)"', html)
    assert len(srcs) == 3 and len(set(srcs)) == 3  # same name, other bytes → another file
    for s in srcs:
        assert (tmp_path / s).is_file() and (tmp_path / s).read_bytes().startswith(b"\x89PNG")
    assert not list(tmp_path.glob(".*tmp*"))  # atomic writes leave no temporary files


# --------------------------------------------------------------------------------------------
# A synthetic capture with known truth, and the whole report
# --------------------------------------------------------------------------------------------

W, H = 80, 60
K = cv.intrinsic_matrix(100.0, 100.0, (W - 1) / 2, (H - 1) / 2)
CENTERS = np.array([[-0.25, 0.05, 1.2], [0.25, 0.05, 1.2], [0.0, 0.05, 1.5]])
RADIUS = 0.08


def _shade(light_camera: np.ndarray) -> np.ndarray:
    from ffls.lights.sphere_pixels import intersect_sphere

    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = cv.pixels_to_rays(np.stack([u, v], -1).reshape(-1, 2), K)
    img = np.full(rays.shape[0], 0.02)
    nearest = np.full(rays.shape[0], np.inf)
    for c in CENTERS:
        t, hit = intersect_sphere(rays, c, RADIUS)
        n = (rays * t[:, None] - c) / RADIUS
        shade = np.clip(n @ light_camera, 0, None)
        take = hit & (t < nearest)
        img[take] = shade[take]
        nearest[take] = t[take]
    return np.repeat(img.reshape(H, W, 1), 3, axis=2).astype(np.float32)


def _rotate(d: np.ndarray, deg: float) -> np.ndarray:
    """Turn each unit vector by exactly `deg` about an axis perpendicular to it."""
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    axis = cv.normalize(np.cross(d, helper))
    t = np.radians(deg)
    return d * np.cos(t) + np.cross(axis, d) * np.sin(t)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from ffls.lights.lightsfile import LightEntry, LightsData, SphereRecord, write_lights_json

    root = tmp_path_factory.mktemp("cap")
    (root / "images").mkdir()
    stage = cv.stage_frame_from_spheres(CENTERS)
    theta = np.array([10, 20, 30, 40, 50, 60, 70, 20, 35, 50, 65, 45, 30, 55], float)
    phi = np.array([0, 40, 80, 120, 160, 200, 240, 280, 320, 10, 100, 190, 250, 300], float)
    true_stage = cv.direction_from_angles(theta, phi)
    est_stage = _rotate(true_stage, 2.0)
    entries, truth_lights = [], []
    for k, d in enumerate(true_stage):
        name = f"images/{k:04d}.png"
        dc = stage.directions_to_camera(d)
        img = _shade(dc)
        io.write_png(root / name, np.round(np.clip(img, 0, 1) * 65535).astype(np.uint16))
        truth_lights.append({"image": name, "type": "directional", "seed": k,
                             "direction_stage": d.tolist(), "direction_camera": dc.tolist(),
                             "position_stage": None, "position_camera": None, "irradiance": 1.0})
        e = LightEntry(name, direction=est_stage[k],
                       direction_camera=stage.directions_to_camera(est_stage[k]), irradiance=1.0)
        if k == 3:
            e.status, e.reason = "rejected", "two spheres in shadow"
        if k == 5:  # an unreadable photo, rejected without a direction
            (root / name).write_bytes((root / name).read_bytes()[:100])
            e = LightEntry(name, status="rejected",
                           reason="cannot decode image (corrupt, truncated or unsupported)")
        entries.append(e)
    spheres = [SphereRecord(c, RADIUS, 0.1) for c in CENTERS]
    write_lights_json(root / "lights.json", LightsData(stage, entries, spheres))
    (root / "truth.json").write_text(json.dumps({
        "format": "ffls-truth", "version": 1, "K": K.tolist(), "width": W, "height": H,
        "stage": stage.to_dict(), "sphere_radius": RADIUS, "spheres": [], "floor_albedo": 0.04,
        "direct_only": True, "variant": "analytic", "spp": 1, "encoding": "png16",
        "lights": truth_lights, "envmaps": []}))
    (root / "ffls.toml").write_text(
        "[camera]\nfx = 100.0\nfy = 100.0\ncx = 39.5\ncy = 29.5\nwidth = 80\nheight = 60\n"
        "[spheres]\nradius = 0.08\n[images]\nglob = \"images/*.png\"\n")
    return root


def _inputs(capture, maps):
    inp = gather_inputs(capture)
    _, dirs, _ = inp.lights.accepted()
    rng = np.random.default_rng(0)
    base = rng.random((H, W, 3)).astype(np.float32)
    for name in ("artificial", "windows"):
        inp.relit.append(RelitResult(name, maps[name], base / np.float32(1.1), truth=base,
                                     n_photos=len(dirs)))
    inp.subset = SubsetResult("artificial", maps["artificial"], base * 0.5, base / 1.1,
                              dirs[:6], dirs, truth=base)
    inp.timings = [("render", 12.5), ("lights", 3.25), ("relight", 0.5)]
    return inp


def test_report_shows_known_errors_reasons_and_sections(capture, maps, tmp_path):
    out = build_report(_inputs(capture, maps), tmp_path / "report.html")
    html = out.read_text()
    for sid in ("summary", "overview", "lights", "errors", "voronoi", "gallery", "subset",
                "timings"):
        assert f'<section id="{sid}">' in html, sid
    # table-1 style errors: every estimate is the truth turned by exactly 2°
    body = html.split('<section id="errors">')[1].split("</section>")[0]
    assert "<td>2.00</td>" in body  # median
    table1 = [t for t in body.split("<table>") if "φ \\ θ" in t][0]
    cells = re.findall(r"<td>(\d+\.\d)</td>", table1)
    assert cells and set(cells) == {"2.0"}
    assert "two spheres in shadow" in html and "cannot decode image" in html
    assert "12 used, 2 rejected" in html
    assert "9.1 %" in html and "0.909" in html  # relit = truth / 1.1
    assert "50.0 %" in html  # the subset image is half the truth
    assert html.count("<img ") >= 12


def test_report_tolerates_a_capture_without_lights(capture, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(capture, bare)
    (bare / "lights.json").unlink()
    (bare / "truth.json").unlink()
    out = build_report(gather_inputs(bare))
    html = out.read_text()
    assert out == bare / "report.html" and "run `ffls lights`" in html


# --------------------------------------------------------------------------------------------
# A real browser
# --------------------------------------------------------------------------------------------


def _open_in_chromium(html_path: Path, tmp_path: Path) -> dict:
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium is not installed (tools/system-deps.sh installs it)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed")
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=str(CHROMIUM), headless=True, args=args)
        try:
            page = ctx.new_page()
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            failed: list[str] = []
            page.on("requestfailed", lambda r: failed.append(r.url))
            page.goto(html_path.resolve().as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate(
                "Array.from(document.images).map(i => ({src: i.src.slice(0, 80),"
                " complete: i.complete, w: i.naturalWidth, h: i.naturalHeight}))")
            sections = page.evaluate(
                "Array.from(document.querySelectorAll('section')).map(s => s.id)")
            title = page.title()
        finally:
            ctx.close()
    return {"images": images, "sections": sections, "errors": errors, "failed": failed,
            "title": title}


@pytest.mark.parametrize("embed", [True, False], ids=["embedded", "beside"])
def test_report_opens_in_chromium_with_every_image_loaded(capture, maps, tmp_path, embed):
    out = build_report(_inputs(capture, maps), tmp_path / "report.html", embed=embed)
    seen = _open_in_chromium(out, tmp_path)
    assert len(seen["images"]) >= 12
    bad = [im for im in seen["images"] if not (im["complete"] and im["w"] > 0 and im["h"] > 0)]
    assert not bad, bad
    assert not seen["failed"] and not seen["errors"], (seen["failed"], seen["errors"])
    assert "gallery" in seen["sections"] and "errors" in seen["sections"]
    assert seen["title"].startswith("ffls report")


def test_gallery_picture_lays_pairs_out_in_a_grid(maps):
    from ffls.report.build import relit_gallery_picture

    img = np.full((60, 80, 3), 0.5, np.float32)
    r = [RelitResult(n, maps[n], img) for n in ("artificial", "windows", "overcast")]
    pic = relit_gallery_picture(r, height=50, columns=2)
    pair = 50 + 4 + round(80 * 50 / 60)
    assert pic.shape == (50 + 16 + 50, 2 * pair + 16, 3)
    assert tuple(pic[0, 0]) == (255, 255, 255)  # the corner outside the first disc
    assert np.all(pic[25, 54 + 10] == pic[25, 54 + 11])  # inside the flat relit image
    assert np.all(pic[66:, pair + 16:] == 255)  # the empty fourth place of the grid
