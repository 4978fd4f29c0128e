"""The viewer page in headless Chromium (software WebGL2) against ``ffls relight``.

The capture is the analytic Lambertian scene of ``relight_scene`` (no renderer): 60 lights over
the hemisphere with uneven irradiance, so the page's division by irradiance is exercised.
"""

from __future__ import annotations

import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.cli.main import main
from ffls.display import auto_exposure_ev, srgb_to_linear
from ffls.imaging.codec import read_image
from ffls.relight import envmap as em
from ffls.relight import weights as wt
from ffls.relight.combine import load_lights, relight_capture
from ffls.relight.field import build_field
from ffls.viewer import basis as bs
from ffls.viewer import headless
from ffls.viewer.export import export_viewer, latlong_from_export
from ffls.viewer.server import serve_in_thread
from relight_scene import fibonacci_hemisphere, write_capture
from viewer_scene import cached_procedurals  # noqa: F401 (a fixture)

ROTATIONS = (0.0, 90.0, 200.0)


def decode(srgb8: np.ndarray) -> np.ndarray:
    return srgb_to_linear(np.asarray(srgb8, dtype=np.float32) / 255.0).astype(np.float64)


def rel_rmse(a, b) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


@pytest.fixture(scope="module")
def site(tmp_path_factory, request):
    why = headless.unavailable()
    if why:
        pytest.skip(why)
    request.getfixturevalue("cached_procedurals")
    base = tmp_path_factory.mktemp("viewer")
    rng = np.random.default_rng(7)
    dirs = fibonacci_hemisphere(60)
    irr = rng.uniform(0.5, 2.0, len(dirs))
    root = write_capture(base / "cap", dirs, irradiance=irr, height=48, width=64)
    cap = load_capture(root)
    # the voronoi site has the default basis (tiled, 8 bits); the linear-filter site one global
    # basis of 32 planes in 16 bits
    results = {"voronoi": export_viewer(cap, base / "site-voronoi", method="voronoi"),
               "linear": export_viewer(cap, base / "site-linear", method="linear", components=32,
                                       bits=16, tiles=1)}
    exports = {m: r.folder for m, r in results.items()}
    servers = {m: serve_in_thread(f) for m, f in exports.items()}
    with headless.browser() as page:
        yield {"root": root, "cap": cap, "exports": exports, "page": page, "base": base,
               "basis": {m: r.basis for m, r in results.items()},
               "url": {m: s[1] for m, s in servers.items()}}
    for s, _ in servers.values():
        s.shutdown()
        s.server_close()


def page_weights(site, method, query):
    page = site["page"]
    headless.open_view(page, site["url"][method] + "index.html?" + query)
    return np.asarray(page.evaluate("window.ffls.weights()")).reshape(-1, 3)


@pytest.mark.parametrize("method", ["voronoi", "linear"])
def test_page_weights_are_the_python_weights(site, method):
    lt = load_lights(site["cap"])
    for name, rot in (("sun", 0.0), ("windows", 200.0), ("ceiling", 37.5)):
        got = page_weights(site, method, f"map={name}&rotate={rot}")
        env = latlong_from_export(site["exports"][method], name).rotated(rot)
        want = wt.light_weights(lt.directions, env, "upper", method) / lt.irradiance[:, None]
        assert got.shape == want.shape
        # the same texels in the same cells: equal to rounding (float32 map, float64 sums);
        # the linear filter picks a texel's triangle in float32, so on a shared edge it may
        # take the neighbour, whose clipped barycentric coordinates agree to float32 rounding
        tol = 1e-9 if method == "voronoi" else 1e-6
        assert np.max(np.abs(got - want)) < tol * np.max(np.abs(want)), (name, rot)


@pytest.mark.parametrize("method", ["voronoi", "linear"])
def test_canvas_is_the_basis_relight_tile_by_tile(site, method):
    # What the shader sums is `basis_relight` (every tile's planes, blocks and coefficients):
    # the canvas equals it to 8-bit rounding, far closer than to the full relight.
    from ffls.display import to_display

    page, basis = site["page"], site["basis"][method]
    assert (len(basis.tiles) > 1) == (method == "voronoi")
    lt = load_lights(site["cap"])
    for name, rot in (("windows", 30.0), ("sun", 200.0)):
        env = latlong_from_export(site["exports"][method], name).rotated(rot)
        w = wt.light_weights(lt.directions, env, "upper", method) / lt.irradiance[:, None]
        mine = bs.basis_relight(basis, w)
        ev = float(np.round(auto_exposure_ev(mine)))
        headless.open_view(page, site["url"][method]
                           + f"index.html?map={name}&rotate={rot:g}&exposure={ev:g}")
        got = decode(headless.read_canvas(page))
        want = decode(to_display(mine, ev, "none"))
        assert rel_rmse(got, want) < 0.005, (method, name, rel_rmse(got, want))


@pytest.mark.slow
def test_canvas_matches_ffls_relight_for_every_map_and_rotation(site, tmp_path):
    page, root = site["page"], site["root"]
    field = build_field(site["cap"])
    seen = {}
    for name in em.PROCEDURAL_NAMES:
        # One display exposure per map that puts it well inside 8 bits (same for both sides).
        ref = relight_capture(site["cap"], envmaps=em.load_envmap(f"procedural:{name}"),
                              field=field).images[0]
        ev = float(np.round(auto_exposure_ev(ref)))
        for rot in ROTATIONS:
            out = tmp_path / f"{name}-{rot:g}.png"
            assert main(["-q", "relight", str(root), "--envmap", f"procedural:{name}",
                         "--rotate", f"{rot:g}", "--exposure", f"{ev:g}", "-o", str(out)]) == 0
            want = decode(read_image(out).pixels)
            headless.open_view(page, site["url"]["voronoi"]
                               + f"index.html?map={name}&rotate={rot:g}&exposure={ev:g}")
            got = decode(headless.read_canvas(page))
            assert got.shape == want.shape
            err = rel_rmse(got, want)
            assert err < 0.03, (name, rot, err)
            seen[name, rot] = (got, want)
    # the comparison can fail: the sun turned by 200° is a different picture
    assert rel_rmse(seen["sun", 200.0][1], seen["sun", 0.0][1]) > 0.1


def test_linear_filter_and_16_bit_planes_match_ffls_relight(site, tmp_path):
    page, root = site["page"], site["root"]
    out = tmp_path / "x.png"
    assert main(["-q", "relight", str(root), "--envmap", "procedural:sun", "--rotate", "90",
                 "--exposure", "1", "--filter", "linear", "-o", str(out)]) == 0
    headless.open_view(page, site["url"]["linear"] + "index.html?map=sun&rotate=90&exposure=1")
    assert rel_rmse(decode(headless.read_canvas(page)), decode(read_image(out).pixels)) < 0.03


@pytest.mark.parametrize("method", ["voronoi", "linear"])
def test_single_light_is_the_photo_nearest_the_light(site, method):
    page, cap = site["page"], site["cap"]
    lt = load_lights(cap)
    field = build_field(cap)
    rng = np.random.default_rng(3)
    for _ in range(2):
        i = int(rng.integers(len(lt.images)))
        # a little off photo i's own direction (well inside its Voronoi cell)
        d = lt.directions[i] + rng.normal(scale=0.01, size=3)
        d /= np.linalg.norm(d)
        if np.argmax(lt.directions @ d) != i:
            continue
        query = "light=" + ",".join(f"{v:.6f}" for v in d)
        headless.open_view(page, site["url"][method] + "index.html?" + query)
        got = decode(headless.read_canvas(page))
        photo = field.photo(field.index_of([lt.images[i]])[0]) / lt.irradiance[i]
        if method == "voronoi":
            want = decode(_srgb8(photo))
            assert rel_rmse(got, want) < 0.03
        else:  # three photos share it: close to, but not exactly, the nearest
            want = decode(_srgb8(photo))
            assert rel_rmse(got, want) < 0.25
        assert page.evaluate("window.ffls.state().light") is not None


def _srgb8(linear):
    from ffls.display import to_display

    return to_display(linear, 0.0, "none")


def test_page_runs_without_errors_and_keeps_the_view_in_the_url(site):
    page = site["page"]
    headless.open_view(page, site["url"]["voronoi"]
                       + "index.html?map=overcast&rotate=45&exposure=1")
    assert page.evaluate("document.getElementById('ffls-canvas').width") == 64
    assert page.evaluate("document.getElementById('ffls-canvas').height") == 48
    assert page.evaluate("document.querySelectorAll('.map').length") == len(em.PROCEDURAL_NAMES)
    page.evaluate("window.ffls.setParams({map: 'sun', rotate: 10})")
    headless.wait_ready(page)
    q = page.evaluate("location.search")
    assert "map=sun" in q and "rotate=10" in q and "exposure=1" in q
    page.goto(site["url"]["voronoi"] + "index.html?map=nosuchmap")
    page.wait_for_function(headless.READY)
    assert "nosuchmap" in page.evaluate("document.documentElement.dataset.error")
    assert not [e for e in page.errors if "nosuchmap" not in e]
