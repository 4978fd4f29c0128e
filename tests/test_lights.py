"""Light directions from the spheres: accuracy against exact truth, rejection with reasons,
corrupt photos, two cameras, the CLI, and an interrupted run resuming to the same bytes.

Small analytic captures (tests/sphere_scene.py, 160 × 120 px, spheres ≈ 14–15 px in radius)
carry exact truth; one slow test runs the Mitsuba virtual stage (`ffls.synth`).
"""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.cli.main import main
from ffls.conventions import (
    StageFrame,
    angle_between_deg,
    direction_from_angles,
    normalize,
    rays_to_pixels,
)
from ffls.display import luminance
from ffls.lights.driver import (
    estimate_capture_lights,
    estimate_photo_light,
    params_for_capture,
    prepare_spheres,
)
from ffls.lights.footprint import footprint_from_name
from ffls.lights.joint import JointFit, distance_plausible, pair_inverse_distance, triangulate
from ffls.lights.lightsfile import read_lights
from ffls.lights.model import LightsParams, estimate_light
from ffls.lights.robust import sphere_weights
from ffls.lights.spheres import Sphere, SpheresResult
from sphere_scene import Scene, directional, render, spread_lights, write_capture

FLOOR = 0.03


def _errors(data, truth):
    by_name = {t["image"]: t for t in truth["lights"]}
    return np.array([angle_between_deg(e.direction, by_name[e.image]["direction_stage"])
                     for e in data.entries if e.ok])


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    """16 directional lights over the hemisphere, a 3 % floor bounce, linear EXR."""
    folder = tmp_path_factory.mktemp("cap")
    truth = write_capture(folder, Scene(floor_albedo=FLOOR), spread_lights(16), ss=4)
    return folder, truth


@pytest.fixture(scope="module")
def estimated(capture_dir):
    folder, truth = capture_dir
    cap = load_capture(folder)
    spheres = prepare_spheres(cap, use_cache=False)
    data = estimate_capture_lights(cap, spheres, jobs=1, use_cache=False)
    return cap, spheres, data, truth


def _true_spheres(scene, bounce=0.0):
    return SpheresResult([Sphere(c, scene.radius, (0, 0, 0), 0.0, 0, None, bounce)
                          for c in scene.centers_camera], scene.stage,
                         (scene.height, scene.width), scene.K, np.zeros(5))


def test_directional_lights_are_accurate(estimated):
    cap, spheres, data, truth = estimated
    assert all(e.ok for e in data.entries)
    err = _errors(data, truth)
    # "Well under 0.5°" at this resolution; measured 0.01° max.
    assert err.max() < 0.1 and np.median(err) < 0.05
    # The calibration from the shading puts the centres within a hundredth of a pixel and
    # recovers the floor's albedo as the bounce coefficient.
    sc = Scene()
    for s in spheres.spheres:
        j = int(np.argmin(np.linalg.norm(sc.centers_camera - s.center, axis=1)))
        px = rays_to_pixels(np.stack([s.center, sc.centers_camera[j]]), sc.K)
        assert np.linalg.norm(px[0] - px[1]) < 0.01
        assert s.bounce == pytest.approx(FLOOR, abs=0.005)
    assert np.all(angle_between_deg(spheres.stage.axes_camera, sc.stage.axes_camera) < 0.05)
    # Irradiance at the scene centre, with the albedo from ffls.toml.
    by_name = {t["image"]: t for t in truth["lights"]}
    ratio = [e.irradiance / by_name[e.image]["irradiance"] for e in data.entries]
    assert np.allclose(ratio, 1.0, atol=0.01)
    for e in data.entries:
        assert e.position_camera is None and e.extra["model"] == "distant"
        assert e.extra["spheres_used"] == 4


def test_pixel_footprints_matter_with_the_true_centres():
    sc = Scene()
    spheres = _true_spheres(sc)
    errs = {}
    for name in ("center", "box4"):
        params = LightsParams(footprint=name, calibrate=False)
        pixels = spheres.pixels(footprint_from_name(name), params.min_cos_view)
        e = []
        for theta, phi in ((0, 0), (40, 60), (70, 150), (60, 270)):
            light = directional(theta, phi)
            img = render(sc, light, ss=8)
            est = estimate_light(img, np.zeros(img.shape[:2], bool), spheres, pixels, params)
            e.append(angle_between_deg(est.direction, light["direction"]))
        errs[name] = max(e)
    # One ray per pixel (the paper) is biased where shading curves within a pixel.
    assert errs["box4"] < 0.01
    assert errs["center"] > 3 * errs["box4"]


def test_near_point_light_position():
    sc = Scene()
    spheres = _true_spheres(sc)
    params = LightsParams(calibrate=False)
    pixels = spheres.pixels(footprint_from_name("box4"))
    for theta, phi, dist in ((30, 40, 0.6), (60, 200, 0.8)):
        pos = dist * direction_from_angles(theta, phi)
        light = {"type": "point", "position": pos, "intensity": 2.0 * dist**2}
        img = render(sc, light, ss=6)
        e = estimate_light(img, np.zeros(img.shape[:2], bool), spheres, pixels, params)
        assert e.ok and e.extra["model"] == "near"
        assert angle_between_deg(e.direction, pos) < 0.2
        assert e.extra["distance"] == pytest.approx(dist, rel=0.05)
        true_cam = sc.stage.points_to_camera(pos[None])[0]
        assert np.linalg.norm(e.position_camera - true_cam) < 0.05 * dist
        # Each sphere alone sees the light from its own side (figure 5).
        per = [np.asarray(p["direction"]) for p in e.per_sphere]
        assert max(angle_between_deg(a, b) for a in per for b in per) > 5
    # Figure 5 itself: rays through a common point meet there; parallel rays do not.
    C = sc.centers_stage
    X = np.array([0.2, 0.3, 0.9])
    assert np.allclose(triangulate(C, X - C), X)
    assert triangulate(C, np.tile([0.0, 0.0, 1.0], (4, 1))) is None


def test_rays_meeting_at_a_near_light_are_told_from_a_distant_light_by_their_scatter():
    # Four rays, their directions noisy by σ = 0.1° (their weights say 1°: ten times too
    # large, as a glossy highlight's stated error is).  Towards a light 2 m away across a
    # stage of 0.4 m they are 11° apart: the near light is significant whatever the weights'
    # scale.  Towards a distant light the best meeting point fits no better than chance.
    from ffls.lights.joint import rays_meet_significantly

    rng = np.random.default_rng(3)
    O = np.array([[-0.3, -0.25, 0.0], [0.3, -0.25, 0.0], [-0.3, 0.25, 0.0], [0.3, 0.25, 0.0]])
    w = np.full(4, 1.0 / np.radians(1.0) ** 2)

    def noisy(D):
        return normalize(D + np.radians(0.1) * rng.normal(size=D.shape))

    near_hits, far_hits = 0, 0
    for _ in range(50):
        X = 2.0 * normalize(rng.normal(size=3) * [0.5, 0.5, 0.2] + [0, 0, 1])
        D = noisy(normalize(X - O))
        near_hits += rays_meet_significantly(O, D, w, triangulate(O, D, w), 4.0)
        D = noisy(np.tile(normalize(X), (4, 1)))
        Y = triangulate(O, D, w)
        far_hits += Y is not None and rays_meet_significantly(O, D, w, Y, 4.0)
    assert near_hits == 50 and far_hits <= 1
    # Two rays always nearly meet: they never vouch for a near light.
    assert not rays_meet_significantly(O[:2], normalize(X - O[:2]), w[:2], X, 4.0)


def test_two_sphere_light_checked_against_the_capture_distance():
    """Two spheres' rays always nearly meet, so a photo resting on two cannot vouch for its
    light's distance: one sphere lit from a nearer point (as a shadowed one reads) puts the
    light at 0.45 m in a capture whose lights are at 1 m.  Held at the capture's distance the
    two disagree and the photo is rejected; without the capture's distance it is accepted at
    the wrong place (what the check is for)."""
    sc = Scene()
    spheres = _true_spheres(sc)
    pixels = spheres.pixels(footprint_from_name("box4"))
    d = direction_from_angles(40, 30)
    far = 1.0 * d
    c0 = sc.centers_stage[0]
    near = c0 + 0.45 * normalize(far - c0)  # on sphere 0's ray, 0.45 m from it
    img_far = render(sc, {"type": "point", "position": far, "intensity": 2.0}, ss=4)
    img_near = render(sc, {"type": "point", "position": near,
                           "intensity": 2.0 * np.sum((near - sc.centers_stage[1]) ** 2)}, ss=4)
    v, u = np.mgrid[:sc.height, :sc.width]

    def disc(k: int) -> np.ndarray:
        c = spheres.spheres[k].center
        cu, cv = rays_to_pixels(c[None], sc.K)[0]
        r = sc.f * sc.radius / np.linalg.norm(c) + 2
        return (u - cu) ** 2 + (v - cv) ** 2 <= r**2

    img = np.zeros_like(img_far)
    for k, src in ((0, img_far), (1, img_near)):
        img[disc(k)] = src[disc(k)]
    sat = np.zeros(img.shape[:2], bool)
    base = LightsParams(calibrate=False)
    fooled = estimate_light(img, sat, spheres, pixels, base)
    assert fooled.ok and fooled.extra["spheres_used"] == 2
    assert fooled.extra["distance"] < 0.7  # the two rays meet near sphere 0
    checked = estimate_light(img, sat, spheres, pixels,
                             replace(base, capture_inverse_distance=(1.0, 0.05)))
    assert not checked.ok
    assert "this capture's lights" in checked.reason
    # A photo whose two spheres see the light where the capture's lights are is kept.
    both = img_far.copy()
    for k in (2, 3):
        both[disc(k)] = 0.0
    kept = estimate_light(both, sat, spheres, pixels,
                          replace(base, capture_inverse_distance=(1.0, 0.05)))
    assert kept.ok and kept.extra["spheres_used"] == 2
    assert angle_between_deg(kept.direction, far) < 0.3
    assert kept.extra["distance"] == pytest.approx(1.0, rel=0.1)
    assert distance_plausible(JointFit(d, 1.0, 0.01, np.ones(2), np.zeros(2), np.zeros(2)),
                              1.05, 0.02, 4.0)
    assert not distance_plausible(JointFit(d, 1.0, 0.01, np.ones(2), np.zeros(2),
                                           np.zeros(2)), 1.2, 0.02, 4.0)


def test_two_close_spheres_take_their_lights_distance_from_the_capture():
    """Two spheres 6 cm apart, 25 cm in front of the scene centre (issue 10's stage A), see a
    light 1.2 m off, one ray 0.25° wrong (as light from the object or a neighbour leaves it):
    their rays meet at 2.2 m, within the capture's spread of distances, and the direction at
    the scene centre is 3.4° off.  With the capture's lights at the true distance (spread
    0.1 m⁻¹) the distance leans on the capture's (1.35 m) and the direction comes within
    0.4°; spheres far apart across the light keep their own distance."""
    sc = Scene(spread=0.03, radius=0.02)
    origin = np.array([-0.25, 0.0, 0.0])  # the scene centre, stage frame
    spheres = _true_spheres(sc)
    spheres.stage = StageFrame(sc.stage.points_to_camera(origin[None])[0],
                               sc.stage.axes_camera)
    pixels = spheres.pixels(footprint_from_name("box4"))
    c0, c1 = sc.centers_stage[0], sc.centers_stage[1]  # (0.03, ∓0.03, 0): 6 cm apart in y
    X = c0 + 1.0 * direction_from_angles(50, 0)  # across the pair
    # Sphere 1 lit from a point 0.25° off its true ray, at the same distance, turned in the
    # plane of the two rays (where it moves the point they meet at).
    axis = normalize(np.cross(c0 - c1, X - c1))
    to1 = X - c1
    tilted = c1 + np.cos(np.radians(0.25)) * to1 + np.sin(np.radians(0.25)) * np.cross(axis, to1)
    lamp = {"type": "point", "position": X, "intensity": 2.0}
    img = render(sc, lamp, ss=4)
    img1 = render(sc, {**lamp, "position": tilted}, ss=4)
    v, u = np.mgrid[:sc.height, :sc.width]

    def disc(k: int) -> np.ndarray:
        cu, cv = rays_to_pixels(spheres.spheres[k].center[None], sc.K)[0]
        r = sc.f * sc.radius / np.linalg.norm(spheres.spheres[k].center) + 2
        return (u - cu) ** 2 + (v - cv) ** 2 <= r**2

    img[disc(1)] = img1[disc(1)]
    for k in (2, 3):
        img[disc(k)] = 0.0
    sat = np.zeros(img.shape[:2], bool)
    true_w = 1.0 / float(np.linalg.norm(X - origin))
    base = LightsParams(calibrate=False, capture_inverse_distance=(true_w, 0.1))
    own = estimate_light(img, sat, spheres, pixels, replace(base, pair_direction_error_deg=0.0))
    kept = estimate_light(img, sat, spheres, pixels, base)
    assert own.ok and kept.ok and kept.extra["spheres_used"] == 2
    err_own = angle_between_deg(own.direction, X - origin)
    err_kept = angle_between_deg(kept.direction, X - origin)
    assert err_own > 0.8  # what the prior is for
    assert err_kept < 0.5 * err_own
    true_d = 1.0 / true_w
    assert abs(kept.extra["distance"] - true_d) < 0.5 * abs(own.extra["distance"] - true_d)
    # The rule itself: the nearer the spheres across the light, the more the capture's.
    d = normalize(X)
    fit = JointFit(d, 0.5, 0.01, np.ones(2), np.zeros(2), np.zeros(2))
    across = normalize(np.cross(d, [0.0, 0.0, 1.0]))
    near_pair = np.array([0.03 * across, -0.03 * across])
    far_pair = 10 * near_pair
    along_pair = np.array([0.3 * d, -0.3 * d])
    w_near = pair_inverse_distance(fit, near_pair, 1.0, 0.1, 0.5)
    w_far = pair_inverse_distance(fit, far_pair, 1.0, 0.1, 0.5)
    assert 0.5 < w_far < w_near < 1.0
    assert w_far - 0.5 < 0.1 * (1.0 - 0.5)
    assert w_near - 0.5 > 0.5 * (1.0 - 0.5)
    assert pair_inverse_distance(fit, along_pair, 1.0, 0.1, 0.5) == pytest.approx(1.0, abs=1e-3)
    assert pair_inverse_distance(fit, near_pair, 1.0, 0.1, 0.0) == pytest.approx(
        (0.5 / 0.01**2 + 1.0 / 0.1**2) / (1 / 0.01**2 + 1 / 0.1**2))


def _shadowing(sc, light, spheres_to_hide, radius=0.032, gap=0.085):
    """Invisible casters between `light` (directional) and chosen spheres."""
    d = np.asarray(light["direction"], float)
    return [(sc.centers_stage[k] + gap * d, radius) for k in spheres_to_hide]


def test_a_shadowed_sphere_is_dropped_and_the_others_still_agree():
    sc = Scene()
    spheres = _true_spheres(sc)
    params = LightsParams(calibrate=False)
    pixels = spheres.pixels(footprint_from_name("box4"))
    light = directional(45, 100)
    for radius, gap in ((0.032, 0.085), (0.02, 0.06)):  # a full shadow, then a partial one
        shadowed = dict(light, shadow_casters=_shadowing(sc, light, [2], radius, gap))
        img = render(sc, shadowed, ss=6)
        e = estimate_light(img, np.zeros(img.shape[:2], bool), spheres, pixels, params)
        assert e.ok, e.reason
        assert e.extra["spheres_used"] == 3
        dropped = e.per_sphere[2]
        assert not dropped["used"] and dropped["reason"]
        assert angle_between_deg(e.direction, light["direction"]) < 0.05


def test_a_sphere_shadowed_across_its_crescent_weighs_less_in_the_joint_fit():
    """A grazing light (80° from the zenith) and a soft object shadow across part of one
    sphere's lit crescent: that sphere's residual is six times the others' but under the
    capture's poor-fit threshold (5 %, as a real capture measures), so it is kept.  Counted
    by its pixels, it turns the photo's light 0.35°; weighed by its excess residual
    (`sphere_weights`), the light comes within 0.1°.  Unshadowed, every weight stays 1."""
    sc = Scene()
    spheres = SpheresResult([Sphere(c, sc.radius, (0, 0, 0), 0.0, 0, None, 0.0)
                             for c in sc.centers_camera], sc.stage, (sc.height, sc.width),
                            sc.K, np.zeros(5), calibration={"rms_threshold": [0.05] * 4})
    pixels = spheres.pixels(footprint_from_name("box4"))
    light = directional(80, 180)
    d = np.asarray(light["direction"], float)
    clean = render(sc, light, ss=3)
    rng = np.random.default_rng(0)
    noise = 0.01 * float(np.percentile(clean, 99)) * rng.normal(0, 1, clean.shape[:2])[..., None]
    side = normalize(np.cross(d, [0.0, 0.0, 1.0]))
    caster = (sc.centers_stage[2] + 0.07 * d + 0.01 * side, 0.02)
    img = render(sc, dict(light, shadow_casters=[caster]), ss=3) + noise
    sat = np.zeros(img.shape[:2], bool)
    weighed = LightsParams(calibrate=False)
    by_pixels = estimate_light(img, sat, spheres, pixels,
                               replace(weighed, sphere_weight_ratio=None))
    e = estimate_light(img, sat, spheres, pixels, weighed)
    assert by_pixels.ok and e.ok and e.per_sphere[2]["used"]
    assert angle_between_deg(by_pixels.direction, d) > 0.25  # what the weights are for
    assert angle_between_deg(e.direction, d) < 0.1
    assert e.per_sphere[2]["joint_weight"] < 0.3
    assert all(e.per_sphere[k]["joint_weight"] == 1.0 for k in (0, 1, 3))
    e = estimate_light(clean + noise, sat, spheres, pixels, weighed)
    assert [p["joint_weight"] for p in e.per_sphere] == [1.0] * 4
    assert angle_between_deg(e.direction, d) < 0.1
    # The rule: within twice the median, 1; beyond, the inverse square of the excess.
    w = sphere_weights(np.array([0.01, 0.012, 0.019, 0.05, np.nan]), 2.0)
    m = np.median([0.01, 0.012, 0.019, 0.05])
    np.testing.assert_allclose(w, [1.0, 1.0, 1.0, (2 * m / 0.05) ** 2, 1.0])
    assert np.all(sphere_weights(np.array([0.01, 0.05]), None) == 1.0)


def test_too_few_good_spheres_rejects_the_photo_with_a_reason():
    sc = Scene()
    spheres = _true_spheres(sc)
    pixels = spheres.pixels(footprint_from_name("box4"))
    light = directional(45, 100)
    img = render(sc, dict(light, shadow_casters=_shadowing(sc, light, [0, 2, 3])), ss=4)
    e = estimate_light(img, np.zeros(img.shape[:2], bool), spheres, pixels,
                       LightsParams(calibrate=False))
    assert e.status == "rejected" and e.direction is None
    assert "only 1 of 4 spheres usable" in e.reason and "sphere 0" in e.reason
    # Saturation: a badly overexposed sphere is no good either.
    sat = np.zeros(img.shape[:2], bool)
    for sp in pixels[1:]:
        sat[sp.rows, sp.cols] = True
    e = estimate_light(render(sc, light, ss=4), sat, spheres, pixels,
                       LightsParams(calibrate=False))
    assert e.status == "rejected" and "saturated" in e.reason


def test_corrupt_photos_are_rejected_not_fatal(capture_dir, tmp_path):
    folder, truth = capture_dir
    work = tmp_path / "cap"
    shutil.copytree(folder, work, ignore=shutil.ignore_patterns(".ffls-cache"))
    (work / "images" / "0003.exr").write_bytes(b"not an exr at all")
    data = (work / "images" / "0007.exr").read_bytes()
    (work / "images" / "0007.exr").write_bytes(data[: len(data) // 3])
    cap = load_capture(work)
    lights = estimate_capture_lights(cap, jobs=1)
    bad = {e.image: e for e in lights.entries if not e.ok}
    assert set(bad) == {"images/0003.exr", "images/0007.exr"}
    assert all("cannot read" in e.reason for e in bad.values())
    assert sum(e.ok for e in lights.entries) == 14
    # The live, photo-by-photo entry point says the same.
    spheres = prepare_spheres(cap)
    e = estimate_photo_light(work / "images" / "0003.exr", cap, spheres)
    assert e.status == "rejected" and "cannot read" in e.reason
    e = estimate_photo_light(work / "images" / "0004.exr", cap, spheres)
    assert e.ok and e.image == "images/0004.exr"


def test_a_sphere_partly_hidden_by_the_object_still_serves(tmp_path):
    sc0 = Scene()
    e = np.radians(sc0.elevation_deg)
    blocker = (sc0.centers_stage[0] + 0.06 * np.array([np.cos(e), 0.0, np.sin(e)])
               + [0.0, 0.012, 0.0])
    sc = Scene(occluders=[(tuple(blocker), 0.01, 0.04)])
    truth = write_capture(tmp_path, sc, spread_lights(12, seed=2), ss=4)
    cap = load_capture(tmp_path)
    spheres = prepare_spheres(cap, use_cache=False)
    assert sum(len(s.excluded) > 0 for s in spheres.spheres) == 1
    data = estimate_capture_lights(cap, spheres, jobs=1, use_cache=False)
    assert all(e.ok for e in data.entries)
    # Masked, the hidden part costs nothing (without the mask: 0.16° and the sphere dropped).
    assert _errors(data, truth).max() < 0.05
    assert sum(e.extra["spheres_used"] == 4 for e in data.entries) >= 10


def test_a_single_hinted_sphere_is_enough(capture_dir, tmp_path):
    folder, truth = capture_dir
    work = tmp_path / "cap"
    shutil.copytree(folder, work, ignore=shutil.ignore_patterns(".ffls-cache"))
    sc = Scene()
    u, v, r = sc.circles()[3]
    up = [float(x) for x in sc.stage.axes_camera[2]]
    # One sphere fixes no floor plane: [stage] up says where the floor is (for the bounce).
    text = (work / "ffls.toml").read_text().replace(
        "[spheres]\n", f"[spheres]\ncircles = [[{u:.0f}, {v:.0f}, {r:.0f}]]\n")
    (work / "ffls.toml").write_text(text + f"[stage]\nup = {up}\n")
    cap = load_capture(work)
    data = estimate_capture_lights(cap, jobs=1, use_cache=False)
    assert len(data.spheres) == 1 and all(e.ok for e in data.entries)
    err = [angle_between_deg(e.direction_camera, t["direction_camera"])
           for e, t in zip(data.entries, truth["lights"], strict=True)]
    assert max(err) < 0.2
    assert data.entries[0].position_camera is None  # one sphere cannot range a light


def test_srgb_8bit_photos(tmp_path):
    lights = [dict(light, exposure=1.2) for light in spread_lights(12, seed=1)]
    truth = write_capture(tmp_path, Scene(floor_albedo=FLOOR), lights, encoding="png8", ss=4)
    cap = load_capture(tmp_path)
    data = estimate_capture_lights(cap, jobs=1, use_cache=False)
    assert all(e.ok for e in data.entries)
    assert _errors(data, truth).max() < 0.3


def test_two_cameras_name_the_object_photos(capture_dir, tmp_path):
    folder, truth = capture_dir
    work = tmp_path / "cap"
    shutil.copytree(folder / "images", work / "wide")
    (work / "object").mkdir()
    for i in range(16):  # the object camera's photos are never read for the lights
        (work / "object" / f"obj{i}.jpg").write_bytes(b"x")
    text = (folder / "ffls.toml").read_text().replace(
        'glob = "images/*.exr"', 'glob = "object/*.jpg"\nspheres_glob = "wide/*.exr"')
    (work / "ffls.toml").write_text(text)
    cap = load_capture(work)
    data = estimate_capture_lights(cap, jobs=1, use_cache=False)
    assert [e.image for e in data.entries] == [f"object/obj{i}.jpg" for i in range(16)]
    assert data.entries[5].extra["sphere_image"] == "wide/0005.exr"
    by_wide = {t["image"].replace("images/", "wide/"): t for t in truth["lights"]}
    err = [angle_between_deg(e.direction, by_wide[e.extra["sphere_image"]]["direction_stage"])
           for e in data.entries]
    assert max(err) < 0.1
    (work / "object" / "obj15.jpg").unlink()
    with pytest.raises(Exception, match="paired in order"):
        load_capture(work)


def test_cli_writes_lights_lp_and_figures_and_resumes_byte_identical(capture_dir, tmp_path):
    folder, truth = capture_dir
    work = tmp_path / "cap"
    shutil.copytree(folder, work, ignore=shutil.ignore_patterns(".ffls-cache"))
    lp = work / "lights.lp"
    assert main(["-q", "--jobs", "1", "lights", str(work), "--lp", str(lp)]) == 0
    first = (work / "lights.json").read_bytes()
    assert (work / "lights.png").stat().st_size > 10_000
    assert (work / "spheres.png").stat().st_size > 10_000
    raw = json.loads(first)
    assert raw["format"] == "ffls-lights" and len(raw["lights"]) == 16
    assert 0 <= raw["coverage"]["uncovered_fraction_15deg"] <= 1
    # The .lp file carries the same directions (RTI frame) and reads back with the stage.
    from_lp = read_lights(lp)
    _, d_lp, _ = from_lp.accepted()
    _, d_json, _ = read_lights(work / "lights.json").accepted()
    assert np.max(angle_between_deg(d_lp, d_json)) < 1e-5
    # Interrupted: half of the per-photo results are lost; the rerun (in parallel) resumes.
    cached = sorted((work / ".ffls-cache" / "lights" / "photos").glob("*.json"))
    assert len(cached) == 16
    for f in cached[::2]:
        f.unlink()
    assert main(["-q", "--jobs", "2", "lights", str(work), "--lp", str(lp)]) == 0
    assert (work / "lights.json").read_bytes() == first
    # Killed in the middle of a fresh run (an exception from the progress callback) …
    shutil.rmtree(work / ".ffls-cache" / "lights" / "photos")
    cap = load_capture(work)
    spheres = prepare_spheres(cap)

    def stop(done, total):
        if done >= 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        estimate_capture_lights(cap, spheres, params_for_capture(cap), progress=stop)
    assert 0 < len(list((work / ".ffls-cache" / "lights" / "photos").glob("*.json"))) < 16
    # … resumes to the same bytes.
    assert main(["-q", "--jobs", "1", "lights", str(work), "--lp", str(lp)]) == 0
    assert (work / "lights.json").read_bytes() == first


@pytest.mark.slow
def test_mitsuba_virtual_stage_with_interreflections(tmp_path):
    synth = pytest.importorskip("ffls.synth")
    cfg = synth.SynthConfig(light="directional", layout="fibonacci", count=12, width=240,
                            height=180, spp=32, direct_only=False, encoding="exr")
    synth.render_capture(tmp_path, cfg)
    truth = synth.read_truth(tmp_path)
    cap = load_capture(tmp_path)
    params = params_for_capture(cap, sphere_albedo=truth["sphere_albedo"])
    data = estimate_capture_lights(cap, params=params, jobs=2, use_cache=False)
    assert all(e.ok for e in data.entries)
    err = _errors(data, truth)
    assert err.max() < 0.5, err
    ratio = [e.irradiance / t["irradiance"] for e, t in zip(data.entries, truth["lights"],
                                                            strict=True)]
    assert np.allclose(ratio, 1.0, atol=0.03)



def test_lights_figure_reports_the_coverage(estimated, tmp_path):
    from ffls.lights.coverage import largest_empty_cap, uncovered_fraction
    from ffls.lights.figures import draw_lights_disc, rejected_positions
    from ffls.lights.lightsfile import LightEntry

    _, _, data, _ = estimated
    data = type(data)(data.stage, list(data.entries), data.spheres)
    shown = direction_from_angles(50, 300)
    data.entries.append(LightEntry("images/x.exr", status="rejected", reason="test",
                                   per_sphere=[{"direction": list(shown)}]))
    info = draw_lights_disc(data, tmp_path / "lights.png")
    assert (tmp_path / "lights.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    _, dirs, _ = data.accepted()
    assert info["accepted"] == 16 and info["rejected"] == 1
    assert info["largest_empty_cap_deg"] == pytest.approx(largest_empty_cap(dirs)[1])
    assert info["uncovered_fraction"] == pytest.approx(uncovered_fraction(dirs, 15.0))
    assert np.allclose(rejected_positions(data), [shown])


def test_a_crescent_too_thin_for_a_large_spheres_lattice_is_read_again_denser(tmp_path):
    """Spheres of 71 px radius (fitted one ray a pixel) on a lattice capped at 150 pixels,
    and one photo lit from behind them, 15° above the table: the camera sees only a crescent
    of each, which the sparse lattice samples too thinly to count and the photo is
    rejected.  Read once more on a lattice six times as dense, it is accepted and its light
    found within 0.5°; the photos that were fine are not read again."""
    from dataclasses import replace

    from ffls.conventions import angle_between_deg
    from ffls.lights.driver import estimate_photo_light, params_for_capture, prepare_spheres
    from ffls.lights.model import fit_pixels
    from sphere_scene import Scene, directional, spread_lights, write_capture

    sc = Scene(width=640, height=480, f=3400.0)
    lights = spread_lights(10, seed=2, theta_max=60.0) + [directional(75.0, 180.0)]
    truth = write_capture(tmp_path, sc, lights, ss=2)
    cap = load_capture(tmp_path)
    params = replace(params_for_capture(cap), one_ray_pixels=150)
    spheres = prepare_spheres(cap, params, use_cache=False)
    assert min(s.circle_px[2] for s in spheres.spheres) > 64
    pixels = fit_pixels(spheres, params)
    photos = sorted((tmp_path / "images").iterdir())
    behind = photos[-1]
    once = estimate_photo_light(behind, cap, spheres, params, pixels, re_read=False)
    assert not once.ok and "lit pixels" in once.reason
    again = estimate_photo_light(behind, cap, spheres, params, pixels)
    assert again.ok and again.extra["re_read_pixels"] == 900
    assert float(angle_between_deg(again.direction_camera,
                                   truth["lights"][-1]["direction_camera"])) < 0.5
    first = estimate_photo_light(photos[0], cap, spheres, params, pixels)
    assert first.ok and "re_read_pixels" not in first.extra


def test_a_sphere_whose_own_start_led_nowhere_is_fitted_again_from_the_others_light(
        monkeypatch):
    """A sphere whose fit ends with no lit pixel at the light it found (eq. (2)'s start on a
    thin crescent under a light near the horizon) is, when the photo has too few spheres
    without it, fitted again started at the other spheres' light and kept when it passes
    their tests; with enough spheres it is left out; the start itself changes nothing where
    eq. (2)'s already converges; a poor fit (a shadow) is not fitted again."""
    import ffls.lights.model as model

    sc = Scene()
    spheres = _true_spheres(sc)
    params = LightsParams(calibrate=False)
    pixels = spheres.pixels(footprint_from_name("box4"))
    light = directional(70, 130)
    d = np.asarray(light["direction"], float)
    img = render(sc, light, ss=4)
    sat = np.zeros(img.shape[:2], bool)
    plain = estimate_light(img, sat, spheres, pixels, params)
    assert plain.ok and plain.extra["spheres_used"] == 4
    # Started 10° off, the footprint model's fit lands where eq. (2)'s start took it.
    k = 1
    values = luminance(pixels[k].read(img)).astype(np.float64)
    up = spheres.stage.axes_camera[2]
    own = model.fit_sphere_light(values, np.zeros(len(values), bool), pixels[k], up, params, k)
    d_cam = np.asarray(own.direction)
    off = normalize(d_cam + np.tan(np.radians(10.0)) * normalize(np.cross(d_cam, up)))
    started = model.fit_sphere_light(values, np.zeros(len(values), bool), pixels[k], up,
                                     params, k, start=off)
    assert started.ok and angle_between_deg(started.direction, own.direction) < 0.01

    real_fit = model.fit_sphere_light

    def lost_unless_started(values, saturated, sp, up_camera, params=LightsParams(), index=0,
                            *args, start=None, **kw):
        fit = real_fit(values, saturated, sp, up_camera, params, index, *args, start=start,
                       **kw)
        if index == 2 and start is None:
            # What the thin crescent's start gives: a light below the horizon, nothing lit.
            fit.ok, fit.reason = False, "only 0 lit pixels (light nearly behind the sphere)"
            fit.led_nowhere = True
        return fit

    monkeypatch.setattr(model, "fit_sphere_light", lost_unless_started)
    enough = estimate_light(img, sat, spheres, pixels, params)
    assert enough.ok and enough.extra["spheres_used"] == 3 and not enough.per_sphere[2]["used"]
    all_four = replace(params, min_spheres=4)
    e = estimate_light(img, sat, spheres, pixels, all_four)
    assert e.ok and e.extra["spheres_used"] == 4 and e.per_sphere[2]["used"]
    assert e.per_sphere[2]["disagreement_deg"] < 0.1
    assert angle_between_deg(e.direction, d) < 0.05
    assert angle_between_deg(e.direction, plain.direction) < 1e-3

    def shadowed_unless_started(values, saturated, sp, up_camera, params=LightsParams(),
                                index=0, *args, start=None, **kw):
        fit = real_fit(values, saturated, sp, up_camera, params, index, *args, start=start,
                       **kw)
        if index == 2:
            fit.ok, fit.reason = False, "poor fit (RMS 9.9 % of its scale: shadowed?)"
        return fit

    monkeypatch.setattr(model, "fit_sphere_light", shadowed_unless_started)
    e = estimate_light(img, sat, spheres, pixels, all_four)
    assert not e.ok and "sphere 2: poor fit" in e.reason
