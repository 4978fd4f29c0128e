"""The floor's normal from its own shading (`ffls.lights.floor`), with fewer than three spheres."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ffls.capture.manifest import load_capture
from ffls.conventions import angle_between_deg, normalize
from ffls.lights.driver import estimate_capture_lights, params_for_capture, prepare_spheres
from ffls.lights.floor import consensus_normal, floor_albedo, pixel_normals, ring_pixels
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


def test_floor_albedo_through_shadows_a_room_light_and_a_varying_lamp():
    """800 floor pixels of albedo 0.3 under 12 lights of irradiance 0.5–2 (a hand-held lamp),
    a room's light on top (a constant per pixel), a quarter of the pixels in a cast shadow in
    some photo, 1 % noise: the albedo within 1 %.  Told the irradiance 10 % high, it reads
    10 % low — the measure is of the floor against the lights, nothing fixed."""
    rng = np.random.default_rng(3)
    floor = normalize(np.array([0.0, -0.7, -0.7]))
    L = _lights(12, 4, floor)
    J, P = 12, 800
    E = np.repeat(rng.uniform(0.5, 2.0, J)[:, None], P, axis=1)
    cos = np.repeat((L @ floor)[:, None], P, axis=1)
    room = rng.uniform(0.0, 0.02, P)
    Y = 0.3 / np.pi * E * cos + room[None]
    Y = Y * (1 + 0.01 * rng.normal(size=Y.shape))
    shadowed = (rng.uniform(size=Y.shape) < 0.15) & (np.arange(P) < 200)[None]
    Y[shadowed] = room[None].repeat(J, 0)[shadowed]
    rho, n = floor_albedo(Y, np.ones_like(Y, bool), E, cos)
    assert n > 700 and abs(rho - 0.3) < 0.003
    rho_high, _ = floor_albedo(Y, np.ones_like(Y, bool), 1.1 * E, cos)
    assert abs(rho_high - 0.3 / 1.1) < 0.003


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


@dataclass
class TwoSpheres(Scene):
    """Two spheres 12 cm apart on a grey floor: no stage plane from their centres."""

    @property
    def centers_stage(self) -> np.ndarray:
        return np.array([[0.0, -0.06, 0.0], [0.0, 0.06, 0.0]])


def test_two_spheres_under_near_lights_find_the_floor_where_it_is_lit(tmp_path):
    """Bare bulbs 0.5–1.1 m away light the floor ring from up to 11° off the direction they
    have at the scene centre, and brighter near them: the floor's points are found on the
    plane through the spheres' feet (three rounds) and lit from there.  Measured: floor
    normal 2.2° off, lights 0.17° median, 0.75° at most, against 3.2° / 4.1° without the
    floor (its bounce on a floor of albedo 0.3 unmodelled)."""
    from ffls.conventions import direction_from_angles

    sc = TwoSpheres(floor_albedo=0.3, radius=0.03, f=800.0, distance=1.0)
    lights = []
    for i in range(12):
        dist = 0.5 + 0.3 * (i % 3)
        pos = dist * np.array(direction_from_angles(15 + 55 * i / 11, (i * 137.5) % 360))
        lights.append({"type": "point", "position": pos, "intensity": 2.0 * dist**2})
    truth = write_capture(tmp_path, sc, lights, ss=3)
    cap = load_capture(tmp_path)
    params = replace(params_for_capture(cap), emitter="isotropic", bounce_shadow=False,
                     second_bounce=False)

    def run(p):
        spheres = prepare_spheres(cap, p, use_cache=False)
        data = estimate_capture_lights(cap, spheres, params=p, jobs=1, use_cache=False)
        return spheres, [float(angle_between_deg(e.direction_camera, t["direction_camera"]))
                         for e, t in zip(data.entries, truth["lights"], strict=True) if e.ok]

    spheres, errs = run(params)
    floor = spheres.calibration.get("floor")
    assert floor is not None
    assert float(angle_between_deg(floor["normal_camera"], truth["stage"]["axes"][2])) < 3.0
    assert len(errs) == 12 and np.median(errs) < 0.3 and max(errs) < 1.0
    _, blind = run(replace(params, bounce=False))
    assert np.median(blind) > 2.0


def _floor_capture(tmp_path, ambient: float = 0.0, bounce: bool = True):
    sc = Scene(floor_albedo=0.3, bounce=bounce)
    truth = write_capture(tmp_path, sc, spread_lights(12, seed=5, theta_max=70.0), ss=3,
                          ambient=ambient)
    return load_capture(tmp_path), truth


def _errors(cap, spheres, params, truth) -> list[float]:
    data = estimate_capture_lights(cap, spheres, params=params, jobs=1, use_cache=False)
    return [float(angle_between_deg(e.direction_camera, t["direction_camera"]))
            for e, t in zip(data.entries, truth["lights"], strict=True) if e.ok]


def test_the_floor_bounce_is_the_albedo_measured_on_the_floor(tmp_path):
    """Four spheres of known albedo on a floor of 0.3, lit by the lamp alone: the floor ring's
    own pixels give its albedo within 0.01, it becomes the spheres' κ, and the lights are
    within table 1's 0.25° (0.19° measured; κ fitted to the shading instead, 0.299, gave
    0.12°: free, κ takes in some of the render's misfit).  The fits are told there is no
    constant term, so that no steady light can be seen on the spheres."""
    cap, truth = _floor_capture(tmp_path / "bounce")
    params = replace(params_for_capture(cap), bounce_shadow=False, second_bounce=False,
                     ambient=False)
    assert params.floor_kappa  # set by the spheres' albedo in ffls.toml
    spheres = prepare_spheres(cap, params, use_cache=False)
    record = spheres.calibration["floor_albedo"]
    assert record["steady_light"] is False and record["pixels"] > 1000
    assert abs(record["kappa"] - 0.3) < 0.01
    assert all(s.bounce == record["kappa"] for s in spheres.spheres)
    errs = _errors(cap, spheres, params, truth)
    assert len(errs) == 12 and max(errs) < 0.25


def test_a_floor_that_sends_no_light_to_the_spheres_gets_no_bounce(tmp_path):
    """The same floor of 0.3 seen in the photos, but rendered without interreflections: no
    sphere's shading sees even half of what that floor would send, so the shading's κ stands
    (at most 0.002) and the lights are within 0.1° (0.09°); held at the floor's 0.3 they were
    3.7° off in the median, 4.7° at most."""
    cap, truth = _floor_capture(tmp_path, bounce=False)
    params = replace(params_for_capture(cap), bounce_shadow=False, second_bounce=False,
                     ambient=False)
    spheres = prepare_spheres(cap, params, use_cache=False)
    assert abs(spheres.calibration["floor_albedo"]["kappa"] - 0.3) < 0.01
    assert all(s.bounce < 0.02 for s in spheres.spheres)
    errs = _errors(cap, spheres, params, truth)
    assert len(errs) == 12 and max(errs) < 0.1


def test_a_steady_room_light_leaves_the_floor_bounce_to_the_spheres_shading(tmp_path):
    """The same stage under a room light that stays from photo to photo (2 % of the lamp's
    radiance on every surface): the floor's pixels would need an offset each, so the floor is
    not measured (``steady_light``) and the shading calibration fits κ unbounded — 0.3
    within 0.02."""
    cap, _ = _floor_capture(tmp_path, ambient=0.02)
    params = replace(params_for_capture(cap), bounce_shadow=False, second_bounce=False)
    spheres = prepare_spheres(cap, params, use_cache=False)
    record = spheres.calibration["floor_albedo"]
    assert record["steady_light"] is True and record["kappa"] is None
    assert all(abs(s.bounce - 0.3) < 0.02 for s in spheres.spheres)
