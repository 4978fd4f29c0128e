"""Glossy spheres at ``[spheres] circles`` hints (issue 10, item 3): fitted as glossy ones
(`ffls.lights.glossy_spheres.fit_hinted_spheres`), not as matte ones."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ffls.capture.manifest import load_capture
from ffls.conventions import angle_between_deg
from ffls.lights.driver import estimate_capture_lights
from ffls.lights.silhouette import outline_circle
from ffls.synth import SynthConfig, read_truth, render_capture
from ffls.synth.stage import make_stage


def _stage(out, finishes: tuple[str, ...]) -> tuple:
    """The generalisation grid's stage (camera 30° above the floor) with these sphere
    finishes, 12 distant lights, 320×240, 16 spp: (folder, truth)."""
    render_capture(out, SynthConfig(light="directional", layout="fibonacci", count=12,
                                    width=320, height=240, spp=16, seed=0, threads=2,
                                    stage=make_stage(finishes=finishes)))
    return out, read_truth(out)


def _circles(truth: dict, off_px: float = 0.0) -> list:
    """The spheres' outline circles, each centre moved up to `off_px` (a user's clicks)."""
    K = np.asarray(truth["K"])
    rng = np.random.default_rng(3)
    return [[round(float(x), 2) for x in np.asarray(outline_circle(
        np.asarray(s["center_camera"]), truth["sphere_radius"], K, None))
        + np.r_[rng.uniform(-off_px, off_px, 2), 0.0]] for s in truth["spheres"]]


@pytest.fixture(scope="module")
def chrome_stage(tmp_path_factory):
    """The generalisation grid's glossy stage (2 chrome, 2 black spheres, camera 30° above
    the floor), 12 distant lights, 320×240, 16 spp; ``ffls.toml`` with the true circles."""
    out, truth = _stage(tmp_path_factory.mktemp("chrome") / "capture",
                        ("chrome", "black", "black", "chrome"))
    circles = _circles(truth)
    text = (out / "ffls.toml").read_text()
    assert 'kind = "glossy"' in text and "circles" not in text
    (out / "ffls.toml").write_text(text.replace("[images]",
                                                f"circles = {json.dumps(circles)}\n[images]"))
    return out, truth


@pytest.mark.slow
def test_hinted_chrome_spheres_are_fitted_as_glossy_ones(chrome_stage):
    # A chrome sphere seen from above mirrors the lit floor in its upper half: its outline has
    # no clean edge in the maximum image there, and the matte spheres' fit (stop 16's code for
    # every hinted sphere) stopped with "no clean silhouette at the hinted circle".  Fitted as
    # a glossy one — eq. (1) on the log-maximum image, then the highlights and shadows — the
    # centres are within a millimetre and the lights within half a degree.
    folder, truth = chrome_stage
    data = estimate_capture_lights(load_capture(folder), jobs=1, use_cache=False)
    true = np.array([s["center_camera"] for s in truth["spheres"]])
    assert len(data.spheres) == 4
    for s in data.spheres:
        assert np.min(np.linalg.norm(true - np.asarray(s.center), axis=1)) < 1e-3
    assert all("glossy_refinement" in c for c in data.extra["candidates"])
    assert all(e.ok for e in data.entries)
    errs = [angle_between_deg(e.direction_camera, t["direction_camera"])
            for e, t in zip(data.entries, truth["lights"], strict=True)]
    assert max(errs) < 0.5


@pytest.mark.slow
def test_a_mixed_sets_glossy_centres_follow_the_matte_spheres_lights(tmp_path):
    # Two matte and two glossy spheres at hints as a user clicks them (2 px off) with their
    # kinds.  Two glossy spheres fix no floor plane, so their centres were eq. (1)'s on
    # their silhouettes, 2–4 cm too deep: their highlights then disagreed with the matte
    # spheres by 2–26°, most were dropped, and the stage tilted 2° (the generalisation
    # grid's mixed row).  Under the lights the matte spheres measure, each glossy sphere's
    # highlights fix its centre: within a centimetre, and every sphere's ray is used.
    out, truth = _stage(tmp_path / "capture", ("chrome", "matte", "black", "matte"))
    circles = _circles(truth, off_px=2.0)
    kinds = [s["kind"] for s in truth["spheres"]]
    text = (out / "ffls.toml").read_text()
    (out / "ffls.toml").write_text(text.replace(
        "[images]", f"circles = {json.dumps(circles)}\nkinds = {json.dumps(kinds)}\n[images]"))
    data = estimate_capture_lights(load_capture(out), jobs=1, use_cache=False)
    true = np.array([s["center_camera"] for s in truth["spheres"]])
    assert len(data.spheres) == 4
    for s in data.spheres:
        nearest = int(np.argmin(np.linalg.norm(true - np.asarray(s.center), axis=1)))
        assert np.linalg.norm(true[nearest] - np.asarray(s.center)) < 0.01
    record = data.extra["calibration"]["glossy_by_matte_lights"]
    assert sorted(r is None for r in record) == [False, False, True, True]
    assert all(r is None or r["refused"] is None for r in record)
    assert all(e.ok for e in data.entries)
    used = [sum(p["used"] for p in e.per_sphere) for e in data.entries]
    assert sum(u == 4 for u in used) >= 10
    errs = [angle_between_deg(e.direction_camera, t["direction_camera"])
            for e, t in zip(data.entries, truth["lights"], strict=True)]
    assert max(errs) < 0.5


@pytest.mark.slow
def test_a_hint_a_few_pixels_off_is_refitted_to_the_outline(tmp_path):
    # The grid's mixed stage, 24 photos, seed 1: the front matte sphere's hint (as
    # `benchmarks/generalisation.py` writes a user's click: 1.2 px and 1.5 px off, the radius
    # 0.9 px over) puts its far side's edge at the reach of the profiles across the hint,
    # and eq. (1) found too few edge points there ("no clean silhouette at the hinted
    # circle": `ffls lights` stopped), though the outline is clean.  Fitted from the hint
    # re-fitted to the outline too (`fit_hinted_sphere` keeps the fit with more edges), the
    # sphere is found within 2 mm.
    from ffls.display import luminance
    from ffls.imaging.linear import load_radiance
    from ffls.lights.spheres import fit_hinted_sphere, fit_sphere

    out = tmp_path / "capture"
    render_capture(out, SynthConfig(light="directional", layout="fibonacci", count=24,
                                    distance=2.0, lamp="even", width=400, height=300, spp=32,
                                    seed=1, floor_albedo=0.04, threads=2,
                                    stage=make_stage(finishes=("chrome", "matte", "black",
                                                               "matte"))))
    truth = read_truth(out)
    K = np.asarray(truth["K"])
    maximum = np.max([luminance(load_radiance(out / t["image"]).radiance)
                      for t in truth["lights"]], axis=0).astype(np.float64)
    true = np.asarray(truth["spheres"][3]["center_camera"])
    hint = [344.3, 235.6, 36.4]  # the grid's, against the outline (345.53, 237.12, 35.46)
    assert np.allclose(outline_circle(true, truth["sphere_radius"], K, None),
                       (345.53, 237.12, 35.46), atol=0.01)
    # From the hint alone eq. (1) finds too few edge points, or (rendered on another machine,
    # other noise) a dozen, which put the sphere 1.4 m off.
    try:
        alone = fit_sphere(maximum, hint, truth["sphere_radius"], K)
        assert np.linalg.norm(alone.center - true) > 0.02
    except ValueError:
        pass
    got = fit_hinted_sphere(maximum, hint, truth["sphere_radius"], K)
    assert np.linalg.norm(got.center - true) < 0.002
