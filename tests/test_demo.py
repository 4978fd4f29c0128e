"""The demo end to end at a small size: ``ffls demo OUT --count 30 --size 96x72``.

It must render, find the spheres, estimate the lights from the photos alone (checked against the
synth truth), relight under the four figure-11 maps (checked against renders under the same
maps), write a report with every section and a gallery picture, and rerun from its caches
quickly and identically.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from ffls import io
from ffls.conventions import angle_between_deg

ARGS = ["--count", "30", "--size", "96x72", "--spp", "16", "--variant", "scalar_rgb",
        "--subset", "10", "-q"]


def ffls(*args) -> tuple[subprocess.CompletedProcess, float]:
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "ffls.cli.main", *map(str, args)],
                          capture_output=True, text=True, timeout=900, stdin=subprocess.DEVNULL,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return proc, time.perf_counter() - t


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    proc, first = ffls("demo", out, *ARGS)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "Traceback" not in proc.stderr
    snapshot = {p.relative_to(out): p.read_bytes()
                for p in [out / "capture" / "lights.json", *sorted((out / "relit").glob("*.exr"))]}
    return out, first, snapshot, proc


@pytest.mark.slow
def test_demo_writes_a_complete_report(demo):
    out, _, _, proc = demo
    html = (out / "report.html").read_text()
    for sid in ("summary", "overview", "lights", "errors", "voronoi", "gallery", "subset",
                "timings"):
        assert f'<section id="{sid}">' in html, sid
    for name in ("artificial", "ceiling", "windows", "overcast"):
        assert f"light map &#x27;{name}&#x27;" in html or f"light map '{name}'" in html
        assert io.read_image(out / "relit" / f"{name}.exr").shape == (72, 96)
        assert (out / "envmaps" / f"{name}.exr").is_file()
    assert (out / "relit" / "artificial-10.exr").is_file()  # figure 9's subset
    assert len(re.findall(r"<img ", html)) >= 15
    gallery = out / "gallery.png"
    assert gallery.stat().st_size < 400_000 and io.read_image(gallery).shape[0] > 50
    assert proc.stdout == ""  # -q


@pytest.mark.slow
def test_demo_light_directions_match_the_truth(demo):
    out = demo[0]
    lights = json.loads((out / "capture" / "lights.json").read_text())
    truth = json.loads((out / "capture" / "truth.json").read_text())
    by_image = {t["image"]: t for t in truth["lights"]}
    errs = [float(angle_between_deg(e["direction_camera"],
                                    by_image[e["image"]]["direction_camera"]))
            for e in lights["lights"] if e["status"] == "ok"]
    assert len(errs) >= 27  # at most 3 of 30 photos rejected
    # the paper: 3–4° for a small area light in a virtual set-up (table 1); photos of 96×72
    # give each sphere only ~8 px of radius, so allow twice that for the worst photo
    assert np.median(errs) < 3.0 and max(errs) < 8.0, (np.median(errs), max(errs))


@pytest.mark.slow
def test_demo_relit_images_match_renders_under_the_same_maps(demo):
    out = demo[0]
    truth = json.loads((out / "capture" / "truth.json").read_text())
    for entry in truth["envmaps"]:
        name = entry["source"].split(":", 1)[1]
        relit = io.read_image(out / "relit" / f"{name}.exr").pixels.astype(np.float64)
        ref = io.read_image(out / "capture" / entry["image"]).pixels.astype(np.float64)
        # energy: the weights integrate the map exactly, irradiance is estimated per photo
        ratio = relit.sum() / ref.sum()
        assert 0.85 < ratio < 1.15, (name, ratio)
        # 30 photos interpolate shadows coarsely (figure 9): bound the error, not demand zero
        rel = np.sqrt(np.sum((relit - ref) ** 2) / np.sum(ref ** 2))
        assert rel < 0.5, (name, rel)


@pytest.mark.slow
def test_demo_rerun_is_quick_and_identical(demo):
    out, first, snapshot, _ = demo
    proc, second = ffls("demo", out, *ARGS)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert second < max(0.5 * first, 20.0), (first, second)
    for rel, data in snapshot.items():
        assert (out / rel).read_bytes() == data, f"{rel} changed on a cached rerun"
