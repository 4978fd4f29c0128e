"""The light's angular size from its shadows' penumbrae (`ffls.lights.penumbra`), on the analytic
stage of `sphere_scene`: a square area light against a point light at the same place."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from ffls.conventions import normalize
from ffls.display import luminance
from ffls.lights.penumbra import (
    SHARP_PENUMBRA_PX,
    edge_widths,
    outline_sensitivity,
    photo_edge_widths,
    sharp_edges,
    source_spread,
)
from ffls.lights.shadows import floor_plane
from sphere_scene import Scene, render

# Four black spheres on a grey floor, a 70 mm-ish lens: their shadows are clean steps.
SCENE = Scene(width=320, height=240, f=900.0, albedo=0.03, floor_albedo=0.3, bounce=False,
              radius=0.03, spread=0.09, distance=1.1)
DISTANCE, SIZE = 1.2, 0.1  # the lamp, metres from the stage's centre; the area light's side


def _lamp(elevation_deg: float, azimuth_deg: float, size: float | None) -> dict:
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    pos = DISTANCE * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    if size is None:
        return {"type": "point", "position": pos, "intensity": 4.0}
    return {"type": "area", "position": pos, "intensity": 4.0, "size": size, "samples": 8}


def _widths(size: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Every clean shadow edge's width and sensitivity under lamps 20–40° above the floor."""
    st = SCENE.stage
    C = SCENE.centers_camera
    n, d = floor_plane(C, SCENE.radius)
    widths, sens = [], []
    for elevation, azimuth in [(20, 30), (28, 150), (35, 250), (24, 320)]:
        lamp = _lamp(elevation, azimuth, size)
        image = luminance(render(SCENE, lamp, ss=2).astype(np.float64))
        P = st.points_to_camera(np.asarray(lamp["position"])[None])[0]
        lights = np.array([normalize(P - c) for c in C])
        w, g = photo_edge_widths(image, C, SCENE.radius, lights, n, d, SCENE.K, None, P)
        widths.append(w)
        sens.append(g)
    return np.concatenate(widths), np.concatenate(sens)


@pytest.fixture(scope="module")
def measured():
    return {"area": _widths(SIZE), "point": _widths(None)}


def test_an_area_lights_size_is_measured_from_its_penumbrae_and_a_point_lights_is_none(
        measured):
    # A uniform square of side a seen from D has a spread of a / (√12 D) radians; an error
    # function fitted to the linear ramp of its penumbra is 1.108 times as wide (the spread is
    # the Gaussian-equivalent one).  Lamp by lamp it came out 1.05–1.18 times that.
    truth = 1.108 * SIZE / (np.sqrt(12.0) * DISTANCE)
    w_area, g_area = measured["area"]
    w_point, g_point = measured["point"]
    assert len(w_area) > 200 and len(w_point) > 200
    spread_area, blur_area = source_spread(w_area, g_area)
    spread_point, blur_point = source_spread(w_point, g_point)
    assert spread_area == pytest.approx(truth, rel=0.25)
    assert spread_point < 0.15 * truth
    # The image's own blur (one ray a pixel on the floor: a sampled step) is well under a pixel
    # either way; the area light's long shadows are far wider than a step, the point's not.
    assert blur_area < 0.8 and blur_point < 0.8
    assert spread_area * np.percentile(g_area, 90) > 2 * SHARP_PENUMBRA_PX
    assert spread_point * np.percentile(g_point, 90) < SHARP_PENUMBRA_PX


def test_a_shadows_outline_moves_most_where_it_is_farthest_from_the_sphere():
    # Under a lamp 20° above the floor the shadow's far end moves across itself as the light
    # turns about 1/sin(20°) times more than its flanks; at its foot, by about R.
    st = SCENE.stage
    C = SCENE.centers_camera
    n, d = floor_plane(C, SCENE.radius)
    lamp = _lamp(20, 30, None)
    P = st.points_to_camera(np.asarray(lamp["position"])[None])[0]
    px, normals, G = outline_sensitivity(C[0], SCENE.radius, normalize(P - C[0]), n, d,
                                         SCENE.K, None, P)
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert G.max() > 4.0 * np.median(G)
    # Turning the light by a small angle moves the outline by G times it (finite difference
    # against a second, smaller one).
    _, _, G_fine = outline_sensitivity(C[0], SCENE.radius, normalize(P - C[0]), n, d, SCENE.K,
                                       None, P, turn=1e-5)
    assert np.allclose(G, G_fine, rtol=1e-2, atol=0.5)
    keep = sharp_edges(px, (px, normals, G), 0.01)
    assert keep.any() and not keep.all() and np.all(G[keep] <= SHARP_PENUMBRA_PX / 0.01)


def test_an_edges_blur_and_place_are_fitted_on_a_sloped_noisy_profile():
    rng = np.random.default_rng(5)
    h, w = 80, 120
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    sigma, edge_u = 1.6, 60.3
    image = (0.2 + 0.01 * u + 0.8 * 0.5 * (1 + erf((u - edge_u) / (np.sqrt(2) * sigma)))
             + rng.normal(0, 0.004, (h, w)))
    points = np.stack([np.full(30, 59.0), np.linspace(15, 65, 30)], axis=1)
    normals = np.tile([1.0, 0.0], (30, 1))
    s, t0, ok = edge_widths(image, points, normals)
    assert ok.all()
    assert np.median(s) == pytest.approx(sigma, rel=0.03)
    assert np.median(t0) == pytest.approx(edge_u - 59.0, abs=0.03)
    # The other way round (bright to dark along the normal) is no clean rising step.
    assert not edge_widths(image, points, -normals)[2].any()


@pytest.mark.parametrize("long_px, asked, used", [(1.9, None, False), (0.0, None, None),
                                                   (1.9, True, True), (0.0, False, False)])
def test_an_extended_lights_shadows_are_left_out_unless_asked_for(long_px, asked, used):
    # The glossy centres' record (its measured errors and light size) sets the photos' fit:
    # the long shadows' penumbra over a pixel turns the shadow refit off when left to the
    # capture (None), never when the user says which.
    from types import SimpleNamespace

    from ffls.lights.driver import capture_light_model
    from ffls.lights.params import LightsParams

    record = {"sphere": 0, "glossy_refinement": {
        "highlight_rms": 0.12, "shadow_rms_px": 0.05, "source_spread_rad": 0.0155,
        "edge_blur_px": 0.5, "long_shadow_penumbra_px": long_px, "reduced_by": 2}}
    spheres = SimpleNamespace(candidates=[record], calibration={})
    params = capture_light_model(LightsParams(near=False, glossy_shadows=asked), spheres)
    assert params.glossy_shadows is used
    assert params.glossy_source_spread == pytest.approx(0.0155)
    # Its errors in the full-size photos' pixels: the stated 0.15 px was in the reduced ones.
    assert params.glossy_highlight_px == pytest.approx(2 * 0.15 * 0.12 / 0.6745, rel=1e-3)
    assert params.glossy_shadow_px == pytest.approx(0.05 / 0.6745, rel=1e-3)
