"""Sphere detection the object cannot fool (issue 10): every candidate needs evidence — a centre
on the plane of the others', shading that follows their light, a neutral colour — and the ones
that fail are listed with the reason; a fit that diverges never reaches a file.

The decoy scene (tests/sphere_scene.py `decoy_scene`, 288 × 192 px) has the four spheres and
four round things that are not spheres, one per piece of evidence, with exact truth.
"""

import json

import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.conventions import angle_between_deg, rays_to_pixels
from ffls.display import luminance
from ffls.errors import ManifestError
from ffls.lights.detect import detect_spheres
from ffls.lights.driver import guard_entry, prepare_spheres, reject_diverged
from ffls.lights.evidence import coplanar_evidence, limit_spheres, screen_spheres
from ffls.lights.lightsfile import LightEntry
from ffls.lights.model import LightsParams
from ffls.lights.percentile import TopK
from ffls.lights.spheres import Sphere
from sphere_scene import (
    DECOY_RAISED,
    DECOY_SHADOWED,
    DECOY_YELLOW,
    Scene,
    decoy_lights,
    decoy_scene,
    render,
    spread_lights,
    write_capture,
)

FAST = LightsParams(footprint="center")


@pytest.fixture(scope="module")
def decoys():
    sc = decoy_scene()
    lights, shadowed = decoy_lights(10)
    assert 3 <= sum(shadowed) < len(lights)
    photos = [render(sc, light, ss=2) for light in lights]
    acc = TopK(1)
    for im in photos:
        acc.add(luminance(im))
    detected = detect_spheres(acc.result(), sc.radius, sc.K)
    pairs = [(im, np.zeros(im.shape[:2], dtype=bool)) for im in photos]
    return sc, acc.result(), pairs, detected


def _at(scene, stage_point):
    """Image position (u, v) of a stage-frame point."""
    return rays_to_pixels(scene.stage.points_to_camera(np.array([stage_point], float)),
                          scene.K)[0]


def _candidate(result, scene, stage_point):
    uv = _at(scene, stage_point)
    return min(result.candidates, key=lambda c: np.hypot(c["circle_px"][0] - uv[0],
                                                         c["circle_px"][1] - uv[1]))


def test_coplanar_evidence_rejects_another_size_and_another_height():
    R = 0.025
    table = np.array([[0.1, 0.05, 1.1], [-0.1, 0.05, 1.1], [0.1, -0.05, 1.3], [-0.1, -0.05, 1.3],
                      [0.0, 0.0, 1.2]])
    normal = np.cross(table[1] - table[0], table[2] - table[0])
    normal /= np.linalg.norm(normal)
    raised = np.array([0.05, 0.0, 1.2]) + 3 * R * normal  # 3 radii above the table
    big = np.array([-0.05, 0.02, 1.2]) * 0.8  # eq. (1) with too small a radius: too near
    centres = np.vstack([table, raised, big])
    on, dist = coplanar_evidence(centres, R, np.full(7, 15.0))
    assert on.tolist() == [True] * 5 + [False, False]
    assert dist[5] == pytest.approx(3.0, abs=0.05)
    assert np.all(dist[:5] < 1e-6)
    # Four centres decide nothing without the up axis; with it, three do.
    assert coplanar_evidence(centres[[0, 1, 2, 5]][:3], R, np.full(3, 15.0))[0].all()
    up_on, _ = coplanar_evidence(centres[[0, 1, 5]], R, np.full(3, 15.0), up=normal)
    assert up_on.tolist() == [True, True, False]


def test_decoys_are_rejected_each_with_its_reason_and_the_spheres_kept(decoys):
    sc, _, photos, detected = decoys
    # (a) the plane: the white ball of another size and the part above the table.
    big = _candidate(detected, sc, (0.0, -0.17, 0.0))
    raised = _candidate(detected, sc, DECOY_RAISED)
    for c in (big, raised):
        assert c["sphere"] is None and "off the plane" in c["reason"]
    assert raised["plane_distance_radii"] == pytest.approx(0.07 / sc.radius, rel=0.1)
    assert len(detected.spheres) == 6
    screened = screen_spheres(detected, photos, FAST)
    # (b) the shading: the part shadowed by its object in most photos.
    shadowed = _candidate(screened, sc, DECOY_SHADOWED)
    assert shadowed["sphere"] is None and "shading does not follow" in shadowed["reason"]
    # (c) the colour: the yellow part of a sphere's size on the table.
    yellow = _candidate(screened, sc, DECOY_YELLOW)
    assert yellow["sphere"] is None and "colour" in yellow["reason"]
    assert yellow["chroma_difference"] > 0.1
    # The four spheres, all kept, at their true centres (eq. (1) alone: a few tenths of a pixel
    # of radius at ss = 2, up to half a radius in depth; every decoy is 3.4 radii away or more).
    assert len(screened.spheres) == 4
    truth = sc.centers_camera
    nearest = [int(np.argmin(np.linalg.norm(truth - s.center, axis=1))) for s in screened.spheres]
    assert sorted(nearest) == [0, 1, 2, 3]
    for s, i in zip(screened.spheres, nearest, strict=True):
        assert np.linalg.norm(truth[i] - s.center) < 0.6 * sc.radius
        assert angle_between_deg(truth[i], s.center) < 0.02
    # (before the shading calibration; with the big ball or the raised part it would be far off)
    assert angle_between_deg(screened.stage.axes_camera[2], sc.stage.axes_camera[2]) < 2.0
    kept = [c for c in screened.candidates if c["sphere"] is not None]
    assert all(c["reason"] is None for c in kept) and len(kept) == 4
    assert sorted(c["sphere"] for c in kept) == [0, 1, 2, 3]
    json.dumps(screened.to_dict(), allow_nan=False)


def test_the_switches_keep_what_the_evidence_would_reject(decoys):
    sc, pct, photos, detected = decoys
    anywhere = detect_spheres(pct, sc.radius, sc.K, coplanar=False)
    assert len(anywhere.spheres) == 8
    coloured = screen_spheres(detected, photos, FAST, neutral=False)
    assert _candidate(coloured, sc, DECOY_YELLOW)["sphere"] is not None
    assert _candidate(coloured, sc, DECOY_SHADOWED)["sphere"] is None
    # Circle hints win over every piece of evidence.
    hints = sc.circles()[:2] + [list(_at(sc, DECOY_YELLOW)) + [sc.circles()[0][2]]]
    hinted = detect_spheres(pct, sc.radius, sc.K, hints=hints)
    assert len(screen_spheres(hinted, photos, FAST).spheres) == 3
    # count: the best-scored, after the evidence.
    three = limit_spheres(detected, 3)
    assert len(three.spheres) == 3
    assert sum("beyond the 3 best" in (c["reason"] or "") for c in three.candidates) == 3


def test_a_diverged_light_fit_becomes_a_rejected_photo():
    entry = LightEntry(image="images/0001.exr", direction=np.array([np.nan, 0.0, 1.0]),
                       direction_camera=np.array([np.nan, 0.0, -1.0]), irradiance=2.0,
                       per_sphere=[{"sphere": 0, "used": True, "relative_rms": float("nan")}])
    out = guard_entry(entry)
    assert not out.ok and "diverged" in out.reason
    assert out.per_sphere[0]["relative_rms"] is None
    json.dumps(out.to_dict(), allow_nan=False)
    fine = LightEntry(image="a", direction=np.array([0.0, 0.0, 1.0]),
                      direction_camera=np.array([0.0, 0.0, -1.0]), irradiance=1.0)
    assert guard_entry(fine).ok


def test_a_diverged_calibration_drops_that_sphere_and_the_cache_is_written(tmp_path, monkeypatch):
    sc = Scene()
    write_capture(tmp_path, sc, spread_lights(6), ss=2)
    cap = load_capture(tmp_path)
    import ffls.lights.driver as driver

    real = driver.calibrate_spheres

    def diverging(spheres, *args, **kwargs):
        out = real(spheres, *args, **kwargs)
        s = out.spheres[1]
        out.spheres[1] = Sphere(np.full(3, np.nan), s.radius, s.circle_px, s.edge_residual_px,
                                s.edge_points, s.silhouette_center, float("nan"), s.excluded)
        out.calibration["relative_rms"][1] = float("nan")
        return out

    monkeypatch.setattr(driver, "calibrate_spheres", diverging)
    params = LightsParams(footprint="center", calibration_photos=6)
    spheres = prepare_spheres(cap, params)
    assert len(spheres.spheres) == 3
    assert all(np.all(np.isfinite(s.center)) for s in spheres.spheres)
    dropped = [c for c in spheres.candidates if c["reason"]]
    assert len(dropped) == 1 and "diverged" in dropped[0]["reason"]
    caches = list((tmp_path / ".ffls-cache" / "lights").glob("calibrated-*.json"))
    assert len(caches) == 1
    json.loads(caches[0].read_text())
    # Everything diverged: the silhouettes' spheres, the calibration marked as failed.
    before = spheres
    broken = driver.SpheresResult([Sphere(np.full(3, np.nan), s.radius, s.circle_px, 0.0, 0)
                                   for s in before.spheres], before.stage, before.shape,
                                  before.K, before.distortion)
    back = reject_diverged(broken, before)
    assert back is before and "failed" in back.calibration


def test_manifest_spheres_count_coplanar_neutral(tmp_path):
    sc = Scene()
    write_capture(tmp_path, sc, spread_lights(1), ss=1)
    toml = tmp_path / "ffls.toml"
    text = toml.read_text()
    toml.write_text(text.replace("[spheres]\n",
                                 "[spheres]\ncount = 3\ncoplanar = false\nneutral = false\n"))
    spec = load_capture(tmp_path).spheres
    assert (spec.count, spec.coplanar, spec.neutral) == (3, False, False)
    toml.write_text(text.replace("[spheres]\n", "[spheres]\ncoplanar = \"no\"\n"))
    with pytest.raises(ManifestError, match="coplanar"):
        load_capture(tmp_path)
    toml.write_text(text)
    spec = load_capture(tmp_path).spheres
    assert (spec.count, spec.coplanar, spec.neutral) == (None, True, True)


def test_a_sphere_the_object_shadows_now_and_then_is_kept():
    # A real sphere standing in front of the object is shadowed by it in the back-lit photos
    # (four of twelve in the generalisation grid); the photo's own check drops it there, so the
    # screening must keep it — while a part shadowed in most photos (the decoy test) goes.
    sc = Scene(width=240, height=180)
    front = np.array([sc.spread, sc.spread, 0.0])  # stage frame: +x towards the camera
    lights, shadowed = [], []
    for light in spread_lights(12):
        d = np.asarray(light["direction"], float)
        d = d / np.linalg.norm(d)
        block = d[0] < -0.25  # lit from behind the object, as seen from that sphere
        if block:
            caster = front + 0.07 * d  # an invisible part of the object, towards the light
            light = dict(light, shadow_casters=[(caster, 0.02)])
        lights.append(light)
        shadowed.append(block)
    assert 3 <= sum(shadowed) <= 6, sum(shadowed)
    photos = [render(sc, light, ss=2) for light in lights]
    acc = TopK(1)
    for im in photos:
        acc.add(luminance(im))
    detected = detect_spheres(acc.result(), sc.radius, sc.K)
    assert len(detected.spheres) == 4
    pairs = [(im, np.zeros(im.shape[:2], dtype=bool)) for im in photos]
    screened = screen_spheres(detected, pairs, FAST)
    rec = _candidate(screened, sc, tuple(front))
    assert rec["sphere"] is not None and rec["reason"] is None, rec
    bad, n = rec["inconsistent_photos"]
    assert 1 <= bad <= sum(shadowed) and n >= 8, rec["inconsistent_photos"]
    assert len(screened.spheres) == 4


def test_the_read_pixels_cover_a_sphere_moved_by_a_pixel():
    # The calibration moves centres after the photos were read: the lattice of a thinned
    # sphere is anchored to the image, and the read set has a margin, so every pixel the moved
    # sphere needs was read (an unread one would be taken for a black pixel).
    from ffls.conventions import stage_frame_from_spheres
    from ffls.lights.sphere_pixels import sphere_pixels, sphere_read_pixels
    from ffls.lights.spheres import SpheresResult

    K = np.array([[7000.0, 0, 1999.5], [0, 7000.0, 1499.5], [0, 0, 1]])
    for radius in (0.06, 0.01):  # thinned (one ray per pixel) and full
        c = np.array([0.1, -0.05, 1.8])
        rows, cols = sphere_read_pixels(c, radius, K, None, (3000, 4000), grow_px=2.0)
        have = set(zip(rows.tolist(), cols.tolist(), strict=True))
        base = sphere_pixels(c, radius, K, None, (3000, 4000))
        for shift_px in ([0.7, 0.0], [-0.4, 0.9], [1.5, -1.2]):
            moved = c + np.array([shift_px[0], shift_px[1], 0.0]) * c[2] / K[0, 0]
            sp = sphere_pixels(moved, radius, K, None, (3000, 4000))
            need = set(zip(sp.rows.tolist(), sp.cols.tolist(), strict=True))
            assert need <= have, len(need - have)
            assert abs(len(sp) - len(base)) < 0.05 * len(base)
    centers = np.array([[0.1, -0.05, 1.8], [-0.1, -0.05, 1.8], [0.0, 0.1, 1.7]])
    spheres = SpheresResult([Sphere(x, 0.06, (0, 0, 1), 0.1, 10) for x in centers],
                            stage_frame_from_spheres(centers), (3000, 4000), K, np.zeros(5))
    rows, cols = spheres.read_pixels()
    each = [sphere_read_pixels(x, 0.06, K, None, (3000, 4000)) for x in centers]
    assert np.array_equal(rows, np.concatenate([r for r, _ in each]))
    assert np.array_equal(cols, np.concatenate([q for _, q in each]))
    # Thinned to at most the fits' 1000 pixels a sphere (a whole stride), plus the margin.
    assert all(700 <= len(r) <= 1200 for r, _ in each), [len(r) for r, _ in each]


def test_a_capture_of_distant_lights_is_fitted_as_one():
    # A directional capture whose calibration photos found one "near" light in twelve (a
    # sphere's error turned into a position) is fitted with distant lights; a hand-held one
    # keeps the near model; without the record nothing changes.
    from ffls.conventions import stage_frame_from_spheres
    from ffls.lights.driver import capture_light_model
    from ffls.lights.spheres import SpheresResult

    centers = np.array([[0.1, -0.05, 1.8], [-0.1, -0.05, 1.8], [0.0, 0.1, 1.7]])
    spheres = SpheresResult([Sphere(x, 0.06, (0, 0, 1), 0.1, 10) for x in centers],
                            stage_frame_from_spheres(centers), (300, 400), np.eye(3),
                            np.zeros(5))
    params = LightsParams()
    assert params.near
    for record, near in (([1, 12], False), ([0, 24], False), ([5, 12], True),
                         ([1, 4], True), (None, True)):
        spheres.calibration = {} if record is None else {"near_lights": record}
        assert capture_light_model(params, spheres).near is near, record
    assert capture_light_model(LightsParams(near=False), spheres).near is False


def test_frame_centres_weigh_the_two_depths_by_their_errors():
    # The calibrated centre's line of sight, at the inverse-variance mean of the shading depth
    # (error R × residual share) and the silhouette's (error z σ_r / r).
    from ffls.lights.spheres import frame_centers

    true = np.array([0.1, -0.05, 1.8])
    sight = true / np.linalg.norm(true)
    cal = sight * (np.linalg.norm(true) + 0.004)            # shading depth 4 mm off
    sil = sight * (np.linalg.norm(true) - 0.001) + [2e-4, 0, 0]  # 1 mm off, a little aside
    sharp = Sphere(cal, 0.06, (100.0, 100.0, 35.0), 0.08, 800, silhouette_center=sil)
    blurred = Sphere(cal, 0.06, (100.0, 100.0, 12.0), 0.8, 60, silhouette_center=sil)
    # A 35 px silhouette (σ 0.15 mm) against interreflections (1.5 % of R: 0.9 mm).
    f = frame_centers([sharp], [0.015])[0]
    assert angle_between_deg(f, cal) < 1e-9  # the calibrated line of sight
    assert abs(np.linalg.norm(f) - np.linalg.norm(sil)) < 0.0002
    # A 12 px blurred silhouette (σ 15 mm) against a clean shading fit (0.1 %: 0.06 mm).
    f = frame_centers([blurred], [0.001])[0]
    assert abs(np.linalg.norm(f) - np.linalg.norm(cal)) < 0.0001
    # Not calibrated: the centre is the silhouette's and stays.
    plain = Sphere(sil, 0.06, (100.0, 100.0, 35.0), 0.08, 800)
    assert np.allclose(frame_centers([plain])[0], sil)


def test_the_spheres_size_window_holds_the_cleanest_or_the_largest_disc():
    """With a bright floor four spheres of 25–35 px score no better than a 5 px blob of the
    object (the grid's "floor albedo 0.3", seed 1): the window of the largest disc keeps them.
    With one sphere, the cleanest and largest disc outranks two smaller round things that
    outnumber it."""
    from ffls.lights.candidates import _screen_discs

    floor = [(0.651, (197.0, 142.0, 5.5)), (0.636, (53.0, 237.0, 35.4)),
             (0.635, (345.0, 237.0, 35.4)), (0.632, (94.0, 86.0, 25.3)),
             (0.632, (304.0, 86.0, 25.3))]
    kept = [c[2] for c, _, reason in _screen_discs(floor, 0.3) if reason is None]
    assert sorted(kept) == [25.3, 25.3, 35.4, 35.4]
    one = [(0.95, (100.0, 100.0, 35.0)), (0.90, (300.0, 100.0, 10.0)),
           (0.68, (300.0, 200.0, 5.0))]
    out = _screen_discs(one, 0.3)
    assert [c[2] for c, _, reason in out if reason is None] == [35.0]
    assert all("outside the spheres'" in reason for c, _, reason in out if c[2] < 35)
