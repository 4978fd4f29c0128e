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


@pytest.fixture(scope="module")
def chrome_stage(tmp_path_factory):
    """The generalisation grid's glossy stage (2 chrome, 2 black spheres, camera 30° above
    the floor), 12 distant lights, 320×240, 16 spp; ``ffls.toml`` with the true circles."""
    out = tmp_path_factory.mktemp("chrome") / "capture"
    render_capture(out, SynthConfig(light="directional", layout="fibonacci", count=12,
                                    width=320, height=240, spp=16, seed=0, threads=2,
                                    stage=make_stage(finishes=("chrome", "black", "black",
                                                               "chrome"))))
    truth = read_truth(out)
    K = np.asarray(truth["K"])
    circles = [[round(float(x), 2) for x in outline_circle(np.asarray(s["center_camera"]),
                                                           truth["sphere_radius"], K, None)]
               for s in truth["spheres"]]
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
