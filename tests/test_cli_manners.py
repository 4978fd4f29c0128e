"""CLI manners of issue 14 item 5, each with the finding that prompted it.

* stdout carries only data (``--json``, or nothing); warnings, messages and progress go to
  stderr, so ``--json`` output parses even when a warning fires;
* ``-q`` silences all but errors and ``-v`` adds per-stage timings and what was cached or
  recomputed, in every command;
* a capture folder named ``été 😀 "1"`` goes through ``init``, ``lights`` and ``relight``;
* ``ffls synth --layout handheld 20 OUT`` (OUT after the layout) works.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ffls.cli.main import main
from ffls.conventions import angle_between_deg
from ffls.imaging.codec import read_image, write_png
from relight_scene import fibonacci_hemisphere
from relight_scene import write_capture as write_relight_capture
from sphere_scene import Scene, spread_lights
from sphere_scene import write_capture as write_sphere_capture

NAME = 'été 😀 "1"'
ROOT = Path(__file__).resolve().parents[1]


def ffls(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ffls.cli.main", *map(str, args)], capture_output=True,
        text=True, timeout=600, stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONIOENCODING": "utf-8"},
    )


def _ldr_map(path: Path) -> Path:
    """An 8-bit lat-long map: reading it warns (decoded as sRGB, dynamic range clipped)."""
    yy = np.linspace(1, 0, 16)[:, None, None] * np.ones((16, 32, 3))
    write_png(path, np.round(yy * 200 + 20).astype(np.uint8))
    return path


def test_envmap_info_json_stays_valid_when_a_warning_fires(tmp_path):
    proc = ffls("envmap", "info", _ldr_map(tmp_path / "sky.png"), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)  # the warning did not land in the data
    assert info["layout"] == "latlong" and info["solid_angle_sum_sr"] == pytest.approx(4 * np.pi)
    assert "warning:" in proc.stderr and "decoded as sRGB" in proc.stderr
    quiet = ffls("envmap", "info", tmp_path / "sky.png", "--json", "-q")
    assert json.loads(quiet.stdout) == info and quiet.stderr == ""  # -q: nothing but errors


def test_relight_says_everything_on_stderr_q_silences_it_v_times_it(tmp_path, capsys):
    cap = write_relight_capture(tmp_path / "cap", fibonacci_hemisphere(12))
    sky = _ldr_map(tmp_path / "sky.png")
    out = tmp_path / "o.exr"
    argv = ["relight", str(cap), "--envmap", str(sky), "-o", str(out), "--jobs", "1"]
    assert main([*argv, "-v"]) == 0
    first = capsys.readouterr()
    assert first.out == ""  # no data asked for: nothing on stdout
    err = first.err
    assert "warning:" in err and "decoded as sRGB" in err and f"wrote {out}" in err
    # -v: the stage timings and what was cached or recomputed
    assert "reflectance field (float32): 0 of 12 photos cached, 12 to decode" in err, err
    assert "ffls relight: reflectance field: " in err and "ffls relight: done in " in err
    assert main([*argv, "-v"]) == 0
    assert "12 of 12 photos cached, 0 to decode" in capsys.readouterr().err
    assert main([*argv, "-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.out == "" and quiet.err == "", quiet.err  # -q: nothing but errors
    assert main(argv) == 0
    plain = capsys.readouterr().err
    assert "photos cached" not in plain and "done in" not in plain  # only with -v
    assert "decoded as sRGB" in plain and f"wrote {out}" in plain


def test_errors_still_show_with_q(tmp_path):
    proc = ffls("relight", tmp_path / "nowhere", "--envmap", "procedural:sun", "-o",
                tmp_path / "o.exr", "-q")
    assert proc.returncode == 1 and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1 and "error:" in proc.stderr, proc.stderr


def test_calibrate_camera_json_is_the_only_thing_on_stdout(tmp_path, capsys):
    # No board in the photos: the command stops with one error line, stdout stays empty.
    boards = tmp_path / "boards"
    write_png(boards / "blank.png", np.full((48, 64), 128, np.uint8))
    rc = main(["calibrate-camera", str(boards), "--pattern", "9x6", "--square", "25mm",
               "--json"])
    captured = capsys.readouterr()
    assert rc == 1 and captured.out == "" and "error:" in captured.err


@pytest.mark.parametrize("argv", [
    ["--layout", "handheld", "20", "{out}"],  # the finding: nargs="+" swallowed OUT
    ["{out}", "--layout", "handheld", "20"],
    ["--layout", "grid", "{out}"],
])
def test_synth_out_before_or_after_the_layout(argv, tmp_path, monkeypatch, capsys):
    import ffls.synth as synth

    seen = {}

    def fake_render(out, config, progress=None):  # the parsing is under test, not Mitsuba
        seen["out"], seen["layout"] = Path(out), (config.layout, config.count)
        return Path(out)

    monkeypatch.setattr(synth, "render_capture", fake_render)
    out = tmp_path / "stage"
    args = [a.format(out=out) for a in argv]
    assert main(["synth", *args]) == 0, capsys.readouterr().err
    assert seen["out"] == out
    assert seen["layout"] == (("grid", None) if "grid" in argv else ("handheld", 20))
    assert capsys.readouterr().out == ""


def test_synth_without_out_is_a_usage_error(capsys):
    assert main(["synth", "--layout", "handheld", "20"]) == 2
    assert "OUT is missing" in capsys.readouterr().err


def test_lights_sphere_pixels_below_a_hundred_is_a_usage_error(tmp_path, capsys):
    assert main(["lights", str(tmp_path), "--sphere-pixels", "10"]) == 2
    err = capsys.readouterr().err
    assert "--sphere-pixels must be at least 100" in err and "Traceback" not in err


@pytest.mark.slow
def test_a_folder_named_with_accents_emoji_and_quotes_goes_through_init_lights_relight(tmp_path):
    scene = Scene()
    root = tmp_path / NAME
    truth = write_sphere_capture(root, scene, spread_lights(12), encoding="png8", ss=3)
    (root / "ffls.toml").unlink()  # `ffls init` writes it
    init = ffls("init", root, "--radius", str(scene.radius))
    assert init.returncode == 0, init.stderr
    assert init.stdout == "" and "calibrate-camera" in init.stderr
    text = (root / "ffls.toml").read_text(encoding="utf-8")
    manifest = tomllib.loads(text)
    assert manifest["capture"]["name"] == NAME  # escaped by TOML, read back exactly
    # PNGs carry no focal length: the user adds fx, fy as the file says
    f = float(scene.K[0, 0])
    (root / "ffls.toml").write_text(text.replace("cx = ", f"fx = {f}\nfy = {f}\ncx = ", 1),
                                    encoding="utf-8")
    lights = ffls("lights", root, "--jobs", "1", "--no-calibrate", "--no-figures")  # quick
    assert lights.returncode == 0, lights.stderr
    assert lights.stdout == ""
    data = json.loads((root / "lights.json").read_text(encoding="utf-8"))
    got = {e["image"]: e for e in data["lights"]}
    errors = [angle_between_deg(got[t["image"]]["direction"], t["direction_stage"])
              for t in truth["lights"] if got[t["image"]]["status"] == "ok"]
    assert len(errors) == 12 and max(errors) < 1.5, errors  # degrees
    out = root / "relit 😀.exr"
    relight = ffls("relight", root, "--envmap", "procedural:overcast", "-o", out)
    assert relight.returncode == 0, relight.stderr
    assert relight.stdout == "" and f"wrote {out}" in relight.stderr
    pixels = read_image(out).pixels
    assert pixels.shape == (scene.height, scene.width, 3) and np.isfinite(pixels).all()
    assert pixels.max() > 0


def test_q_silences_init(tmp_path, capsys):
    """The finding: -q was ignored by init, calibrate-camera and response (they printed)."""
    root = tmp_path / "cap"
    write_png(root / "images" / "a.png", np.zeros((24, 32, 3), np.uint8))
    assert main(["init", str(root), "--radius", "0.03", "-q"]) == 0
    quiet = capsys.readouterr()
    assert quiet.out == "" and quiet.err == "" and (root / "ffls.toml").is_file()
    assert main(["init", str(root), "--radius", "0.03", "--force"]) == 0
    said = capsys.readouterr()
    assert said.out == "" and "wrote" in said.err  # a message: stderr


def test_q_silences_calibrate_camera_but_not_its_json(capsys):
    boards = ROOT.parent / "shared" / "data" / "checkerboard_opencv"
    if not boards.is_dir():
        pytest.skip(f"{boards} is absent (the real chessboard photos)")
    argv = ["calibrate-camera", str(boards), "--pattern", "9x6", "--square", "25mm"]
    assert main([*argv, "-q", "--json"]) == 0
    quiet = capsys.readouterr()
    assert quiet.err == "" and json.loads(quiet.out)["camera"]["fx"] > 0  # only the data
