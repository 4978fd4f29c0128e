"""The floor's normal from its own shading (`ffls.lights.floor`), with fewer than three spheres."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ffls.capture.manifest import load_capture
from ffls.conventions import angle_between_deg, normalize
from ffls.lights.driver import estimate_capture_lights, params_for_capture, prepare_spheres
from ffls.lights.floor import consensus_normal, pixel_normals, ring_pixels
from sphere_scene import Scene, spread_lights, write_capture


def _lights(n: int, seed: int, up: np.ndarray) -> np.ndarray:
    """(n, 3) unit directions above the plane of normal `up`, 10–80° from it."""
    rng = np.random.default_rng(seed)
    e1 = normalize(np.cross(up, [1.0, 0.0, 0.0]))
    e2 = np.cross(up, e1)
    th = np.radians(rng.uniform(10, 80, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    return normalize(np.cos(th)[:, None] * up + (np.sin(th) * np.cos(ph))[:, None] * e1
                     + (np.sin(th) * np.sin(ph))[:, None] * e2)


def test_photometric_stereo_finds_the_plane_through_shadows_and_clutter():
    """600 floor pixels of one normal (a third of them in a cast shadow in some photo) and 300
    pixels of an object (random normals): the consensus is the floor's normal within 0.3°."""
    rng = np.random.default_rng(1)
    floor = normalize(np.array([0.1, -0.8, -0.5]))
    L = _lights(14, 2, floor)
    n_obj = normalize(rng.normal(size=(300, 3)))
    normals = np.concatenate([np.repeat(floor[None], 600, 0), n_obj])
    albedo = np.concatenate([rng.uniform(0.2, 0.4, 600), rng.uniform(0.1, 0.9, 300)])
    Y = np.maximum(L @ normals.T, 0.0) * albedo[None]
    Y = Y * (1 + 0.02 * rng.normal(size=Y.shape))
    shadowed = (rng.uniform(size=Y.shape) < 0.08) & (np.arange(900) < 200)[None]
    Y[shadowed] *= 0.05
    n_est, rho = pixel_normals(Y, np.ones_like(Y, bool), L)
    fitted = np.all(np.isfinite(n_est), axis=1)
    assert fitted[:600].mean() > 0.95
    assert np.median(angle_between_deg(n_est[:600][fitted[:600]], floor[None])) < 1.0
    got = consensus_normal(n_est, rho, toward=np.array([0.0, 0.0, -1.0]))
    assert got is not None
    assert float(angle_between_deg(got.normal, floor)) < 0.3
    assert got.support > 0.6


def test_no_floor_when_the_pixels_do_not_agree():
    rng = np.random.default_rng(3)
    n = normalize(rng.normal(size=(500, 3)))
    assert consensus_normal(n, np.ones(500), toward=np.array([0.0, 0.0, -1.0])) is None


def test_ring_pixels_stay_off_every_sphere():
    circles = [[50.0, 40.0, 10.0], [75.0, 40.0, 8.0]]
    rows, cols = ring_pixels(circles, (100, 120))
    assert len(rows) > 200
    for u, v, r in circles:
        assert np.all((cols - u) ** 2 + (rows - v) ** 2 > (1.2 * r) ** 2)
    assert rows.min() >= 0 and cols.max() < 120


@dataclass
class OneSphere(Scene):
    """The analytic stage with its one sphere at the stage's centre, on a grey floor."""

    @property
    def centers_stage(self) -> np.ndarray:
        return np.zeros((1, 3))


def test_one_sphere_takes_the_floor_normal_from_the_floor(tmp_path):
    """One sphere on a floor of albedo 0.3: without the floor's normal the stage's z is the
    camera's image-up (35° off) and the bounce cannot be modelled — the lights come out 3.6°
    off in the median, 4.7° at most.  The floor's own shading gives its normal within 0.5°,
    and then the lights are within 0.15° (0.08° measured).  The fixture's floor bounce is
    uniform (no sphere shadow, no second order): the model is told so."""
    sc = OneSphere(floor_albedo=0.3, radius=0.04, f=900.0)
    truth = write_capture(tmp_path, sc, spread_lights(12, seed=5, theta_max=70.0), ss=3)
    cap = load_capture(tmp_path)
    params = replace(params_for_capture(cap), bounce_shadow=False, second_bounce=False)
    true_up = np.array(truth["stage"]["axes"])[2]

    def errors(p) -> tuple[list[float], object]:
        spheres = prepare_spheres(cap, p, use_cache=False)
        data = estimate_capture_lights(cap, spheres, params=p, jobs=1, use_cache=False)
        return [float(angle_between_deg(e.direction_camera, t["direction_camera"]))
                for e, t in zip(data.entries, truth["lights"], strict=True) if e.ok], spheres

    errs, spheres = errors(params)
    floor = spheres.calibration.get("floor")
    assert floor is not None and spheres.up_known
    assert float(angle_between_deg(floor["normal_camera"], true_up)) < 0.5
    assert float(angle_between_deg(spheres.stage.axes_camera[2], true_up)) < 0.5
    assert floor["support"] >= 0.5
    assert len(errs) == 12 and max(errs) < 0.15
    blind, _ = errors(replace(params, bounce=False))  # no floor normal sought, no bounce
    assert np.median(blind) > 2.0
