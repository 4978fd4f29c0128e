"""Kill and resume: nothing lost, nothing half-written (issue 5 item 5).

`ffls lights` and `ffls relight` are started as a user starts them, killed mid-run — SIGINT to
the process group (Ctrl-C in a terminal) or SIGKILL (``kill -9``, the OOM killer) — once their
per-photo cache holds some but not all photos, and run again.  The rerun must resume from the
cache (the photos finished before the kill are not redone) and give a result byte-identical to an
uninterrupted run.  While they run, every file under its final name must parse at every moment;
and a writer killed in the middle of writing must leave the previous file, never a partial one.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ffls.files import is_temporary
from ffls.imaging import codec as io

TIMEOUT = 600


def start(*args: str | Path) -> subprocess.Popen:
    """Start the CLI in its own session, so a signal reaches it and its workers like Ctrl-C."""
    return subprocess.Popen(
        [sys.executable, "-m", "ffls.cli.main", *map(str, args)], stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def run(*args: str | Path) -> subprocess.CompletedProcess:
    proc = start(*args)
    out, err = proc.communicate(timeout=TIMEOUT)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def kill_when(proc: subprocess.Popen, ready, sig: int, watch=lambda: [],
              timeout: float = TIMEOUT) -> str:
    """Poll until ``ready()`` is true, then signal the whole process group; return its stderr.

    While polling, every existing file ``watch()`` lists must parse (JSON) or decode (images): a
    file under its final name is never half-written.
    """
    t0 = time.monotonic()
    while not ready():
        if proc.poll() is not None:
            pytest.fail(f"the run finished before it could be killed:\n{proc.stderr.read()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("timed out waiting for the run to make progress")
        for f in watch():
            check_complete(f)
        time.sleep(0.01)
    os.killpg(proc.pid, sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
    return err


def check_complete(path: Path) -> None:
    """A file that exists under its final name is complete (valid JSON / a decodable image)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return
    if path.suffix == ".json":
        json.loads(data)
    elif data:
        io.read_image(path)


def cache_files(folder: Path, pattern: str) -> list[Path]:
    """Finished files matching `pattern` — never the atomic writer's temporaries
    (``.NAME.PID-XXXX.tmp.json`` also matches ``*.json``, and is empty while being written)."""
    if not folder.exists():
        return []
    return sorted(p for p in folder.glob(pattern) if not is_temporary(p))


def temporaries(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if is_temporary(p))


# --------------------------------------------------------------------------------------------
# The atomic writes themselves
# --------------------------------------------------------------------------------------------

# The writer takes SIGINT as an interactive Python does (KeyboardInterrupt), whatever it
# inherits: a suite started in the background of a non-interactive shell ignores SIGINT, and
# so would a writer it starts.
WRITER = """
import signal, sys, numpy as np
signal.signal(signal.SIGINT, signal.default_int_handler)
from ffls.imaging import codec as io
path = sys.argv[1]
k = 0
while True:
    k += 1
    io.write_exr(path, np.full((1500, 1500, 3), float(k), np.float32))
    print(k, flush=True)
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_a_writer_killed_mid_write_leaves_the_previous_file(tmp_path, sig):
    target = tmp_path / "big.exr"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    # wait for two complete versions, then kill at some moment inside the third write
    assert proc.stdout.readline().strip() == "1"
    assert proc.stdout.readline().strip() == "2"
    time.sleep(0.05)
    os.killpg(proc.pid, sig)
    proc.wait(timeout=60)
    pixels = io.read_image(target).pixels
    assert np.all(pixels == pixels[0, 0, 0]) and pixels[0, 0, 0] >= 2  # one whole version
    # a temporary file may be left beside it (never under the final name); it is dot-named
    for extra in set(tmp_path.iterdir()) - {target}:
        assert extra.name.startswith(".big.") and is_temporary(extra)


def test_the_next_run_removes_only_the_temporaries_of_dead_writers(tmp_path):
    from ffls.files import STALE_AFTER_S, atomic_path, remove_stale_temporaries

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    dead = int(gone.stdout)  # a process that has exited
    (tmp_path / "photos").mkdir()
    dead_tmp = tmp_path / "photos" / f".abc.{dead}-k2j3kd9x.tmp.json"
    dead_tmp.write_text("")
    old_tmp = tmp_path / ".field.q8xw2m1z.tmp.json"  # no writer id, an hour old
    old_tmp.write_text("")
    os.utime(old_tmp, (time.time() - 2 * STALE_AFTER_S,) * 2)
    young_tmp = tmp_path / ".young.q8xw2m1z.tmp.json"  # no writer id, young: maybe in use
    young_tmp.write_text("")
    finished = tmp_path / "photos" / "abc.json"
    finished.write_text("{}")
    with atomic_path(tmp_path / "live.json") as live:  # a write in progress (this process)
        live.write_text("{")
        assert remove_stale_temporaries(tmp_path) == 2
        assert live.exists() and young_tmp.exists() and finished.exists()
    assert not dead_tmp.exists() and not old_tmp.exists()
    assert (tmp_path / "live.json").read_text() == "{"


# --------------------------------------------------------------------------------------------
# ffls relight: the reflectance-field cache
# --------------------------------------------------------------------------------------------

N_PHOTOS = 100


@pytest.fixture(scope="module")
def relight_capture(tmp_path_factory) -> Path:
    """100 smooth 640×480 JPEG photos (sRGB) and a lights.json: slow enough to decode that the
    field build can be interrupted, and nothing that needs a renderer."""
    from ffls.conventions import direction_from_angles, stage_frame_from_spheres
    from ffls.lights.lightsfile import LightEntry, LightsData, write_lights_json

    root = tmp_path_factory.mktemp("relight-capture")
    (root / "images").mkdir()
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:480, 0:640] / 480.0
    stage = stage_frame_from_spheres([[-0.3, 0.1, 1.5], [0.3, 0.1, 1.5], [0.0, 0.1, 1.8]])
    entries = []
    golden = np.pi * (3 - np.sqrt(5))
    for k in range(N_PHOTOS):
        a, b, c = rng.random(3)
        img = 0.5 + 0.4 * np.sin(6 * a * xx + 4 * b * yy + 6.28 * c)
        rgb = np.stack([img, img * (0.6 + 0.4 * a), img * (0.6 + 0.4 * b)], axis=-1)
        io.write_jpeg(root / "images" / f"{k:04d}.jpg", np.round(rgb * 255).astype(np.uint8), 90)
        theta = np.degrees(np.arccos(1 - (k + 0.5) / N_PHOTOS))
        d = direction_from_angles(theta, np.degrees(k * golden))
        entries.append(LightEntry(f"images/{k:04d}.jpg", direction=d,
                                  direction_camera=stage.directions_to_camera(d),
                                  irradiance=1.0 + 0.5 * a))
    entries[11].status, entries[11].reason, entries[11].direction = "rejected", "test", None
    write_lights_json(root / "lights.json", LightsData(stage, entries))
    (root / "ffls.toml").write_text(
        "[camera]\nfx = 700.0\nfy = 700.0\ncx = 319.5\ncy = 239.5\nresponse = \"srgb\"\n"
        "[spheres]\nradius = 0.03\n[images]\nglob = \"images/*.jpg\"\n")
    return root


def _relight(cap: Path, out: Path, *extra: str):
    return ("relight", cap, "--envmap", "procedural:artificial", "--envmap",
            "procedural:windows", "-o", out, "--jobs", "1", *extra)


@pytest.fixture(scope="module")
def relight_reference(relight_capture, tmp_path_factory) -> dict[str, bytes]:
    ref = tmp_path_factory.mktemp("relight-ref")
    cap = ref / "cap"
    shutil.copytree(relight_capture, cap)
    proc = run(*_relight(cap, ref / "out"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {p.name: p.read_bytes() for p in sorted((ref / "out").iterdir())}


def field_records(field_dir: Path) -> dict:
    """``records.json`` of the field cache: photo name → (size, mtime, scale) it was built from."""
    files = cache_files(field_dir, "*/records.json")
    if not files:
        return {}
    raw = json.loads(files[0].read_text())  # must parse at every moment (atomic writes)
    return raw.get("done", {}) if isinstance(raw, dict) else {}


def field_done(field_dir: Path) -> int:
    return len(field_records(field_dir))


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_relight_killed_mid_field_resumes_to_identical_images(relight_capture,
                                                              relight_reference, tmp_path, sig):
    cap = tmp_path / "cap"
    shutil.copytree(relight_capture, cap)
    out = tmp_path / "out"
    field_dir = cap / ".ffls-cache" / "field"

    proc = start(*_relight(cap, out))
    err = kill_when(proc, lambda: field_done(field_dir) >= 10, sig,
                    watch=lambda: cache_files(field_dir, "*/records.json")
                    + [out / "artificial.exr", out / "windows.exr"])
    if sig == signal.SIGINT:
        assert proc.returncode == 130, (proc.returncode, err)
        assert "interrupted" in err and "Traceback" not in err, err
    kept = field_records(field_dir)
    assert 10 <= len(kept) < N_PHOTOS, len(kept)
    assert not out.exists() or not any(out.iterdir())  # killed before writing any image
    proc = run(*_relight(cap, out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    # resumed: every photo recorded before the kill keeps its record (it was not rebuilt)
    after = field_records(field_dir)
    assert len(after) == N_PHOTOS and all(after[n] == r for n, r in kept.items())
    assert temporaries(cap / ".ffls-cache") == []  # the killed run's leftovers are gone
    got = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
    assert got.keys() == relight_reference.keys()
    for name, data in relight_reference.items():
        assert got[name] == data, f"{name} differs after resuming"


# --------------------------------------------------------------------------------------------
# ffls lights: the per-photo light cache
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lights_capture(tmp_path_factory) -> Path:
    from ffls.synth import SynthConfig, render_capture

    # the same capture as tests/test_cli.py renders: synth reuses it within a session
    folder = tmp_path_factory.getbasetemp() / "synth" / "cli-capture"
    config = SynthConfig(light="area", layout="handheld", count=24, width=160, height=120,
                         spp=16, encoding="png8", variant="scalar_rgb", threads=2)
    return render_capture(folder, config)


def _fresh(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".ffls-cache", "lights.json",
                                                            "report.html"))
    return dst


@pytest.fixture(scope="module")
def lights_reference(lights_capture, tmp_path_factory) -> bytes:
    cap = _fresh(lights_capture, tmp_path_factory.mktemp("lights-ref") / "cap")
    proc = run("lights", cap, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return (cap / "lights.json").read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_lights_killed_mid_run_resumes_to_an_identical_lights_json(lights_capture,
                                                                   lights_reference, tmp_path,
                                                                   sig):
    cap = _fresh(lights_capture, tmp_path / "cap")
    photos_dir = cap / ".ffls-cache" / "lights" / "photos"
    proc = start("lights", cap, "--jobs", "2")
    err = kill_when(proc, lambda: len(cache_files(photos_dir, "*.json")) >= 3, sig,
                    watch=lambda: [cap / "lights.json"])
    if sig == signal.SIGINT:
        assert proc.returncode == 130, (proc.returncode, err)
        assert "Traceback" not in err, err
    cached = {p: p.stat().st_mtime_ns for p in cache_files(photos_dir, "*.json")}
    assert 3 <= len(cached) < 24, len(cached)
    for p in cached:
        json.loads(p.read_text())  # every cached result is whole
    assert not (cap / "lights.json").exists()  # killed before it was written
    proc = run("lights", cap, "--jobs", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (cap / "lights.json").read_bytes() == lights_reference
    # resumed: the results finished before the kill were reused, not recomputed
    for p, mtime in cached.items():
        assert p.stat().st_mtime_ns == mtime, f"{p.name} was recomputed"
    assert temporaries(cap / ".ffls-cache") == []  # the killed run's leftovers are gone
