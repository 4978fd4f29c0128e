"""The viewer without a browser: the basis, the export, the read-only server, ``ffls view``."""

from __future__ import annotations

import gzip
import http.client
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.cli.main import main
from ffls.relight import envmap as em
from ffls.relight.combine import load_lights, relight_capture
from ffls.relight.field import build_field
from ffls.viewer import basis as bs
from ffls.viewer.export import (
    export_viewer,
    inputs_key,
    is_current,
    latlong_from_export,
    map_names,
    viewer_latlong,
)
from ffls.viewer.server import export_files, resolve_request, serve_in_thread
from relight_scene import fibonacci_hemisphere, write_capture
from viewer_scene import cached_procedurals  # noqa: F401 (a fixture)

SRC = Path(__file__).resolve().parents[1] / "src"

# ---------------------------------------------------------------------------------------------
# The basis
# ---------------------------------------------------------------------------------------------


def test_a_low_rank_field_is_recovered_and_quantisation_costs_a_step():
    rng = np.random.default_rng(0)
    planes = rng.normal(size=(5, 20, 30))
    coef = rng.normal(size=(12, 3, 5))
    photos = np.einsum("ick,khw->ihwc", coef, planes).astype(np.float32)
    exact = bs.fit_basis(photos, 8, bits=16, tiles=1)
    assert exact.tiles[0].n_planes == 5  # the rank, not the 8 asked for
    w = rng.normal(size=(12, 3))
    ref = np.einsum("ic,ihwc->hwc", w, photos.astype(np.float64))
    assert bs.relative_rmse(bs.basis_relight(exact, w), ref) < 1e-4
    coarse = bs.fit_basis(photos, 8, bits=8, tiles=1)
    err8 = bs.relative_rmse(bs.basis_relight(coarse, w), ref)
    assert 1e-4 < err8 < 2e-2  # 8 bits: about a step of 1/255 of each plane's range
    truncated = bs.fit_basis(photos, 3, bits=16, tiles=1)
    assert bs.relative_rmse(bs.basis_relight(truncated, w), ref) > 0.05
    assert 0.3 < bs.energy_kept(truncated) < 1.0 and bs.energy_kept(exact) > 0.999999


def test_tiles_recover_a_field_that_is_low_rank_only_locally():
    # Four quadrants, each the span of its own 4 planes (a different 4 in each): rank 16 over
    # the image, 4 in every tile.  Four planes a pixel in four tiles are exact; four global
    # planes are not.
    rng = np.random.default_rng(4)
    photos = np.zeros((10, 16, 24, 3), np.float32)
    for y in (0, 8):
        for x in (0, 12):
            planes = rng.normal(size=(4, 8, 12))
            coef = rng.normal(size=(10, 3, 4))
            photos[:, y:y + 8, x:x + 12] = np.einsum("ick,khw->ihwc", coef, planes)
    w = rng.normal(size=(10, 3))
    ref = np.einsum("ic,ihwc->hwc", w, photos.astype(np.float64))
    tiled = bs.fit_basis(photos, 4, bits=16, tiles=4)
    assert tiled.grid == (2, 2) and tiled.tile_shape == (8, 12)
    assert [t.n_planes for t in tiled.tiles] == [4, 4, 4, 4] and tiled.mean_planes == 4
    assert bs.relative_rmse(bs.basis_relight(tiled, w), ref) < 1e-4
    assert bs.relative_rmse(bs.basis_relight(bs.fit_basis(photos, 4, 16, tiles=1), w), ref) > 0.2


def test_planes_go_where_the_singular_values_are_largest_within_the_budget():
    big, small = np.array([9.0, 8, 7, 6, 5, 4, 3, 2]), np.array([1.0, 0.5, 0.1, 0.1])
    # 100 pixels each, 4 planes a pixel on average: the big tile takes 8, the small one none
    assert bs.allocate([big, small], [100, 100], 4) == [8, 0]
    # per pixel: over 400 pixels the big tile's planes still come first at its own energy, but
    # at a sixteenth of it the small tile's do (the budget, 3.2 a pixel, takes one group only)
    assert bs.allocate([big, small], [400, 100], 3.2) == [4, 0]
    assert bs.allocate([big / 16, small], [400, 100], 3.2) == [0, 4]
    # capped per tile, and never more planes than the tile's rank
    assert bs.allocate([big, small[:2]], [100, 100], 8, max_planes=4) == [4, 2]
    ks = bs.allocate([big, big, small], [50, 100, 100], 3)
    assert sum(k * p for k, p in zip(ks, [50, 100, 100], strict=True)) <= 3 * 250


def test_tile_grid_covers_the_image_with_about_the_tiles_asked_for():
    assert bs.tile_grid(240, 320, 80) == ((8, 10), (30, 32))
    assert bs.tile_grid(24, 32, 1) == ((1, 1), (24, 32))
    (rows, cols), (th, tw) = bs.tile_grid(384, 512, 80)
    assert (rows - 1) * th < 384 <= rows * th and (cols - 1) * tw < 512 <= cols * tw
    assert 60 <= rows * cols <= 100 and 0.8 < th / tw < 1.25


def test_blocks_hold_every_tile_s_planes_four_to_a_texel():
    rng = np.random.default_rng(2)
    photos = rng.random((8, 10, 13, 3)).astype(np.float32)
    b = bs.fit_basis(photos, 6, tiles=4)
    codes, first = bs.blocks(b)
    th, tw = b.tile_shape
    assert codes.shape[1:] == (b.grid[0] * th, b.grid[1] * tw, 4)
    n_blocks = sum(-(-t.n_planes // 4) for t in b.tiles)
    assert codes.shape[0] == -(-n_blocks // len(b.tiles)) and first[-1] < n_blocks
    for t, f in zip(b.tiles, first, strict=True):
        hh, ww = t.shape
        for j in range(t.n_planes):
            s, r, c = bs.block_origin(b, f + j // 4)
            assert np.array_equal(codes[s, r:r + hh, c:c + ww, j % 4], t.codes[j])
    b16 = bs.fit_basis(photos, 6, bits=16, tiles=1)
    c16, _ = bs.blocks(b16)
    assert c16.dtype == np.uint16 and c16.shape == (2, 10, 13, 4)
    assert np.array_equal(c16[1, ..., 1], b16.tiles[0].codes[5]) and not c16[1, ..., 2:].any()


def test_target_size_keeps_the_aspect_under_the_budget():
    assert bs.target_size(3000, 4000, 1_000_000) == (866, 1154)
    assert bs.target_size(240, 320, 1_000_000) == (240, 320)
    small = bs.resize_photos(np.ones((2, 40, 60, 3), np.float32) * 2, 600)
    assert small.shape == (2, 20, 30, 3) and np.allclose(small, 2)


# ---------------------------------------------------------------------------------------------
# The export
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    root = write_capture(tmp_path_factory.mktemp("vcap") / "cap", fibonacci_hemisphere(40),
                         irradiance=np.linspace(0.5, 2.0, 40), height=24, width=32)
    return load_capture(root)


@pytest.fixture(scope="module")
def site(capture, tmp_path_factory):
    folder = tmp_path_factory.mktemp("vsite") / "site"
    return export_viewer(capture, folder, procedurals=False, components=16,
                         envmaps=["procedural:windows", "procedural:windows"])


def test_export_writes_the_page_the_basis_and_the_maps(site, capture):
    f = site.folder
    for name in ("index.html", "viewer.js", "viewer.css", "data/viewer.json",
                 "data/planes.bin.gz", "data/coefficients.f32.gz", "data/hemisphere.png"):
        assert (f / name).is_file(), name
    meta = json.loads((f / "data/viewer.json").read_text())
    assert meta["format"] == "ffls-viewer" and meta["version"] == 2
    assert [m["name"] for m in meta["maps"]] == ["windows", "windows-2"]  # as ffls relight
    assert meta["width"] == 32 and meta["height"] == 24 and meta["components"] == 16
    assert len(meta["photos"]) == 40 and meta["grid"] == list(site.basis.grid)
    assert np.allclose(meta["irradiance"], np.linspace(0.5, 2.0, 40))
    coef = np.frombuffer(gzip.decompress((f / "data/coefficients.f32.gz").read_bytes()), "<f4")
    for entry, t in zip(meta["tiles"], site.basis.tiles, strict=True):
        assert (entry["y"], entry["x"], entry["planes"]) == (t.y, t.x, t.n_planes)
        mine = coef[entry["coefficients"]:entry["coefficients"] + t.coefficients.size]
        assert np.allclose(mine.reshape(t.coefficients.shape), t.coefficients, rtol=1e-6,
                           atol=1e-9)
    planes = np.frombuffer(gzip.decompress((f / "data/planes.bin.gz").read_bytes()), np.uint8)
    assert np.array_equal(planes, bs.blocks(site.basis)[0].ravel())
    env = latlong_from_export(f, "windows")
    assert np.array_equal(env.pixels, em.load_envmap("procedural:windows").pixels)
    html = (f / "index.html").read_text()
    assert "http" not in html and 'id="ffls-canvas"' in html  # nothing from the network
    assert "http" not in (f / "viewer.js").read_text().replace("HTTP ", "")


def test_basis_relight_of_the_export_is_close_to_the_full_relight(site, capture):
    lt = load_lights(capture)
    field = build_field(capture)
    res = relight_capture(capture, envmaps=em.load_envmap("procedural:windows"), field=field)
    err = bs.relative_rmse(bs.basis_relight(site.basis, res.weights[0][field.index_of(
        lt.images)]), res.images[0])
    assert err < 0.02


def test_a_wide_latlong_map_is_shrunk_keeping_its_integral():
    px = np.random.default_rng(3).gamma(1.0, 1.0, (512, 1024, 3)).astype(np.float32)
    env = em.envmap_from_array(px, "latlong")
    small = em.envmap_from_array(viewer_latlong(env), "latlong")
    assert small.shape == (256, 512)
    for domain in ("upper", "full"):
        assert np.allclose(small.integral(domain), env.integral(domain), rtol=1e-5)


def test_map_names_are_unique_stems():
    envs = [em.envmap_from_array(np.ones((4, 8, 3), np.float32), "latlong", source=s)
            for s in ("a/sky.hdr", "b/sky.exr", "procedural:sun", "c/sky.hdr")]
    assert map_names(envs) == ["sky", "sky-2", "sun", "sky-3"]


def test_inputs_key_changes_when_a_photo_or_an_option_changes(capture, site):
    k = inputs_key(capture, envmaps=["procedural:sun"], components=16)
    assert k == inputs_key(capture, envmaps=["procedural:sun"], components=16)
    assert k != inputs_key(capture, envmaps=["procedural:sun"], components=32)
    assert not is_current(site.folder, k)  # the fixture recorded no key


# ---------------------------------------------------------------------------------------------
# The server: 127.0.0.1, the export's files only, read-only
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def served(site):
    secret = site.folder.parent / "secret.txt"
    secret.write_text("not for the web")
    link = site.folder / "data" / "link.txt"
    if not link.exists():
        link.symlink_to(secret)
    server, url = serve_in_thread(site.folder)
    yield server, url
    server.shutdown()
    server.server_close()
    link.unlink()


def _get(server, target, method="GET"):
    conn = http.client.HTTPConnection("127.0.0.1", server.server_address[1], timeout=10)
    conn.putrequest(method, target, skip_host=False, skip_accept_encoding=True)
    conn.endheaders()
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r.status, body


def test_server_serves_the_export(served):
    server, url = served
    assert server.server_address[0] == "127.0.0.1"
    status, body = _get(server, "/")
    assert status == 200 and b"ffls-canvas" in body
    assert _get(server, "/data/viewer.json?x=1")[0] == 200
    assert _get(server, "/index.html", "HEAD") == (200, b"")


@pytest.mark.parametrize("target", [
    "/../secret.txt", "/data/../../secret.txt", "/%2e%2e/secret.txt", "/%2E%2E%2Fsecret.txt",
    "/data/%2e%2e/%2e%2e/secret.txt", "/..%2fsecret.txt", "/..%5csecret.txt", "/..\\secret.txt",
    "//etc/passwd", "/%2fetc%2fpasswd", "/etc/passwd", "/C:/Windows/win.ini", "/data/link.txt",
    "/data/", "/data", "/index.html%00.png", "/./index.html", "/%ff", "/data/maps",
])
def test_server_refuses_everything_outside_the_export(served, target):
    server, _ = served
    status, body = _get(server, target)
    assert status == 404, (target, status)
    assert b"not for the web" not in body and b"root:" not in body


def test_server_is_read_only_and_fixed_at_start(served, site):
    server, _ = served
    for method in ("POST", "PUT", "DELETE", "PATCH"):
        assert _get(server, "/index.html", method)[0] == 405
    late = site.folder / "data" / "late.txt"
    late.write_text("written after the start")
    try:
        assert _get(server, "/data/late.txt")[0] == 404
    finally:
        late.unlink()


def test_resolve_request_uses_the_allow_list_only(site):
    files = export_files(site.folder)
    assert resolve_request("/", files) == files["index.html"]
    assert resolve_request("/data/viewer.json", files) is not None
    assert resolve_request("data/viewer.json", files) is None  # not an origin-form target
    assert all(not k.startswith("/") and ".." not in k for k in files)


# ---------------------------------------------------------------------------------------------
# ffls view
# ---------------------------------------------------------------------------------------------


@pytest.mark.usefixtures("cached_procedurals")
def test_cli_export_then_serve_reuses_it_and_stops_on_ctrl_c(capture):
    out = capture.root / "viewer"  # where ``ffls view CAPTURE`` serves from
    assert main(["-q", "view", str(capture.root), "--export", str(out), "--components", "8"]) == 0
    meta = json.loads((out / "data" / "viewer.json").read_text())
    assert meta["components"] == 8 and len(meta["maps"]) == len(em.PROCEDURAL_NAMES)
    env = dict(os.environ, PYTHONPATH=f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    args = [sys.executable, "-m", "ffls.cli.main", "view", str(capture.root), "--components", "8"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/")
        port = int(url.rsplit(":", 1)[1].strip("/"))
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/data/viewer.json")
        assert conn.getresponse().status == 200
        conn.close()
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "up to date" in err and "stopped" in err and "Traceback" not in err
    assert rest == ""  # stdout: the URL only
    # a changed option is not current any more
    assert not is_current(out, inputs_key(capture, envmaps=[], layout=None, lights=None,
                                          components=16))


def test_cli_view_of_a_missing_capture_is_one_line(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nothing"), "--export", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ffls view: error:" in err


@pytest.mark.usefixtures("cached_procedurals")
def test_report_links_to_the_viewer_when_an_export_exists(tmp_path):
    from ffls.report.build import build_report, gather_inputs

    root = write_capture(tmp_path / "cap", fibonacci_hemisphere(12), height=12, width=16)
    out = tmp_path / "out" / "report.html"
    assert 'id="viewer"' not in build_report(gather_inputs(root), out).read_text()
    export_viewer(load_capture(root), root / "viewer", envmaps=["procedural:sun"],
                  procedurals=False, components=4)
    html = build_report(gather_inputs(root), out).read_text()
    assert 'id="viewer"' in html and 'href="../cap/viewer/index.html"' in html
    assert (out.parent / "../cap/viewer/index.html").is_file()
