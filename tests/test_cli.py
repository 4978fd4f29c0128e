"""CLI manners across commands (issue 5 items 4–5).

* every subcommand's ``--help`` ends with a worked example;
* exit codes: 0 done, 1 bad input, 2 usage;
* errors are one line on stderr naming the file and the problem, never a traceback unless
  ``--debug``;
* progress bars only on a terminal, and never with ``-q``;
* bad input — a corrupt or truncated photo, one of another size, a greyscale or 16-bit one among
  8-bit ones, a missing file, an unknown or missing manifest key, an env map with NaN, photos all
  dark, spheres that cannot be found — gives a clear message, and where the run can go on (a bad
  photo among good ones) it does, with the reason in ``lights.json`` and in the report.

Commands run as subprocesses (``python -m ffls.cli.main``), exactly as a user runs them; the
small virtual capture is rendered once per session by `ffls.synth` (scalar variant, 24 photos
of 160×120, 8-bit sRGB like a camera's JPEGs).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ffls.imaging import codec as io

ROOT = Path(__file__).resolve().parents[1]


def ffls(*args: str, cwd: Path | None = None, timeout: float = 600,
         env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the CLI as a user would (stdin closed, stdout/stderr pipes — not a terminal)."""
    return subprocess.run(
        [sys.executable, "-m", "ffls.cli.main", *map(str, args)], cwd=cwd, capture_output=True,
        text=True, timeout=timeout, stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
    )


def assert_one_line_error(proc: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    """Exit `code`, no traceback, exactly one ``error:`` line naming every needle."""
    err = proc.stderr
    assert proc.returncode == code, (proc.returncode, err[-2000:])
    assert "Traceback" not in err, err[-3000:]
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def subcommand_names() -> set[str]:
    from ffls.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return set(sub.choices)


def need_command(name: str) -> None:
    if name not in subcommand_names():
        pytest.skip(f"`ffls {name}` is not written yet")


# --------------------------------------------------------------------------------------------
# Help, usage and exit codes
# --------------------------------------------------------------------------------------------


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _walk(child, path + (name,))


def test_every_subcommand_help_ends_with_an_example():
    from ffls.cli.main import build_parser

    seen = []
    for path, parser in _walk(build_parser(), ()):
        if not path:
            continue
        text = parser.format_help()
        seen.append(" ".join(path))
        tail = text.rstrip().splitlines()
        example = [i for i, ln in enumerate(tail) if ln.strip().startswith("Example")]
        assert example, f"ffls {' '.join(path)} --help has no example"
        after = " ".join(tail[example[-1]:])
        assert "ffls " in after, f"ffls {' '.join(path)}: the example does not run ffls"
        # the global options work after the command too
        assert "--debug" in text and "--quiet" in text, " ".join(path)
    assert {"report", "demo"} <= set(seen)


def test_help_and_version_exit_zero_on_stdout():
    proc = ffls("report", "--help")
    assert proc.returncode == 0 and "Example:" in proc.stdout and proc.stderr == ""
    proc = ffls("--version")
    assert proc.returncode == 0 and proc.stdout.startswith("ffls ")


@pytest.mark.parametrize("argv", [
    (),                                   # no command
    ("no-such-command",),
    ("report",),                          # missing CAPTURE
    ("report", "x", "--no-such-option"),
    ("demo", "out", "--count", "0"),
    ("demo", "out", "--size", "12by3"),
    ("--jobs", "0", "report", "x"),
])
def test_usage_errors_exit_2(argv, tmp_path):
    proc = ffls(*argv, cwd=tmp_path)
    assert proc.returncode == 2, (argv, proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert not list(tmp_path.iterdir())  # nothing written


def test_global_options_work_before_and_after_the_command(tmp_path):
    from ffls.cli.main import build_parser

    p = build_parser()
    a = p.parse_args(["report", "cap", "-q", "--jobs", "3", "--debug"])
    assert a.quiet and a.jobs == 3 and a.debug
    b = p.parse_args(["-q", "--jobs", "2", "report", "cap"])
    assert b.quiet and b.jobs == 2 and not b.debug
    c = p.parse_args(["report", "cap"])
    assert not c.quiet and c.jobs is None and not c.debug


def test_a_usage_error_raised_by_a_command_exits_2(tmp_path):
    cap = bare_capture(tmp_path / "cap")
    proc = ffls("report", cap, "--subset", "-1")
    assert_one_line_error(proc, 2, "--subset")


def test_an_internal_error_is_one_line_and_debug_shows_the_traceback(tmp_path, monkeypatch,
                                                                     capsys):
    import ffls.report as report_pkg
    from ffls.cli.main import main

    cap = bare_capture(tmp_path / "cap")

    def boom(*a, **k):
        raise RuntimeError("simulated bug\nsecond line")

    monkeypatch.setattr(report_pkg, "build_report", boom)
    assert main(["report", str(cap), "-q"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error" in err and "simulated bug" in err
    assert "Traceback" not in err
    with pytest.raises(RuntimeError):
        main(["report", str(cap), "--debug"])


def test_repeated_warnings_collapse_to_one_line_each(tmp_path, monkeypatch, capsys):
    import warnings

    import ffls.report as report_pkg
    from ffls.cli.main import main

    cap = bare_capture(tmp_path / "cap")

    def warns(inputs, out=None, **kw):
        for k in range(5):
            warnings.warn(f"/x/{k}.png: 8-bit photo without a response curve", stacklevel=1)
        warnings.warn("/x/map.png: environment map decoded as sRGB", stacklevel=1)
        return Path(out or cap / "report.html")

    monkeypatch.setattr(report_pkg, "build_report", warns)
    assert main(["report", str(cap), "--no-relight"]) == 0
    captured = capsys.readouterr()
    assert captured.out == ""  # stdout: data only
    err = [ln for ln in captured.err.splitlines() if "warning:" in ln]
    assert err == [
        "ffls report: warning: /x/0.png: 8-bit photo without a response curve",
        "ffls report: warning: /x/map.png: environment map decoded as sRGB",
        "ffls report: warning: 4 more like that (8-bit photo without a response curve)",
    ], err
    # -q: nothing but errors
    assert main(["report", str(cap), "--no-relight", "-q"]) == 0
    assert capsys.readouterr().err == ""


# --------------------------------------------------------------------------------------------
# Bad input that stops a run: one line naming the file
# --------------------------------------------------------------------------------------------

MANIFEST = """\
[camera]
fx = 200.0
fy = 200.0
cx = 15.5
cy = 11.5
response = "srgb"

[spheres]
radius = 0.03

[images]
glob = "images/*.png"
"""


def bare_capture(root: Path, manifest: str = MANIFEST, n: int = 3) -> Path:
    (root / "images").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for k in range(n):
        io.write_png(root / "images" / f"{k:04d}.png",
                     (rng.random((24, 32, 3)) * 60).astype(np.uint8))
    (root / "ffls.toml").write_text(manifest)
    return root


@pytest.mark.parametrize("edit, needle", [
    (lambda t: t.replace("radius = 0.03", "radius = 0.03\ncolour = \"white\""),
     "unknown key 'colour'"),
    (lambda t: t.replace("fx = 200.0\n", ""), "missing required key 'fx'"),
    (lambda t: t + "\n[lenses]\nzoom = 2\n", "unknown section [lenses]"),
    (lambda t: t.replace("fy = 200.0", "fy = = 2"), "not valid TOML"),
    (lambda t: t.replace("images/*.png", "raw/*.cr2"), "matches no files"),
])
@pytest.mark.parametrize("command", ["report", "relight"])
def test_manifest_errors_name_the_key_and_the_file(tmp_path, edit, needle, command):
    cap = bare_capture(tmp_path / "cap", edit(MANIFEST))
    args = ["report", cap] if command == "report" else [
        "relight", cap, "--envmap", "procedural:overcast", "-o", tmp_path / "o.exr"]
    proc = ffls(*args)
    assert_one_line_error(proc, 1, needle, str(cap / "ffls.toml"))
    assert not (tmp_path / "o.exr").exists()


def test_a_missing_capture_folder_names_it(tmp_path):
    missing = tmp_path / "nowhere"
    proc = ffls("report", missing)
    assert_one_line_error(proc, 1, str(missing), "file not found")


def test_a_missing_envmap_file_names_it(tmp_path):
    cap = bare_capture(tmp_path / "cap")
    missing = tmp_path / "uffizi.hdr"
    proc = ffls("relight", cap, "--envmap", missing, "-o", tmp_path / "o.exr")
    assert_one_line_error(proc, 1, str(missing))


def test_an_envmap_with_nan_names_it(tmp_path):
    cap = bare_capture(tmp_path / "cap")
    pixels = np.ones((32, 64, 3), np.float32)
    pixels[3, 7, 1] = np.nan
    bad = tmp_path / "bad.exr"
    io.write_exr(bad, pixels)
    proc = ffls("relight", cap, "--envmap", bad, "-o", tmp_path / "o.exr")
    assert_one_line_error(proc, 1, str(bad), "NaN")
    assert not (tmp_path / "o.exr").exists()
    need_command("envmap")
    proc = ffls("envmap", "info", bad)
    assert_one_line_error(proc, 1, str(bad), "NaN")


def test_a_missing_lights_file_says_what_to_run(tmp_path):
    cap = bare_capture(tmp_path / "cap")
    proc = ffls("relight", cap, "--envmap", "procedural:overcast", "-o", tmp_path / "o.exr")
    line = assert_one_line_error(proc, 1, "lights.json")
    assert "ffls lights" in line


# --------------------------------------------------------------------------------------------
# Progress bars: only on a terminal, never with -q
# --------------------------------------------------------------------------------------------


def _run_in_terminal(argv: list[str], cwd: Path) -> tuple[int, str]:
    """Run the CLI with stdin/stdout/stderr on an 80×24 pseudo-terminal; (code, text shown)."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "ffls.cli.main", *argv], cwd=cwd,
                            stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    out = bytearray()
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        out.extend(data)
    os.close(master)
    return proc.wait(timeout=600), out.decode("utf-8", "replace")


def test_progress_bars_only_on_a_terminal_and_never_with_q(tmp_path):
    cap = bare_capture(tmp_path / "cap", n=6)
    code, shown = _run_in_terminal(["report", str(cap), "--no-relight"], tmp_path)
    assert code == 0 and "report:" in shown and "|" in shown, shown[-2000:]  # a tqdm bar
    code, shown = _run_in_terminal(["report", str(cap), "--no-relight", "-q"], tmp_path)
    assert code == 0 and "|" not in shown and "\r" not in shown.replace("\r\n", ""), shown
    proc = ffls("report", cap, "--no-relight")  # pipes: not a terminal
    assert proc.returncode == 0 and proc.stdout == "", proc.stdout  # stdout: data only
    assert proc.stderr.strip() == f"ffls report: wrote {cap / 'report.html'}"


# --------------------------------------------------------------------------------------------
# A real (virtual) capture with bad photos among good ones
# --------------------------------------------------------------------------------------------


def render_small(tmp_path_factory, name: str = "cli-capture", count: int = 24,
                 encoding: str = "png8") -> Path:
    """A small synth capture, rendered once per session (synth reuses what it rendered)."""
    from ffls.synth import SynthConfig, render_capture

    folder = tmp_path_factory.getbasetemp() / "synth" / name
    config = SynthConfig(light="area", layout="handheld", count=count, width=160, height=120,
                         spp=16, encoding=encoding, variant="scalar_rgb", threads=2)
    return render_capture(folder, config)


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory) -> Path:
    return render_small(tmp_path_factory)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".ffls-cache", "lights.json"))
    return dst


def _entry(lights: dict, image: str) -> dict:
    return next(e for e in lights["lights"] if e["image"] == image)


BAD_PHOTOS = {
    # name: (what is wrong, words one of which the reason must contain)
    "images/0003.png": ("truncated", ("corrupt", "truncated", "cannot read", "cannot decode")),
    "images/0005.png": ("another size", ("size", "80×60", "80x60")),
    "images/0007.png": ("greyscale", ("grey", "gray", "channel", "colour", "color", "monochrome")),
    "images/0009.png": ("16-bit", ("16-bit", "bit depth", "bits", "uint16", "8-bit")),
}


@pytest.fixture(scope="module")
def bad_photo_run(small_capture, tmp_path_factory):
    """`ffls lights` on the capture with four bad photos among twenty good ones."""
    if "lights" not in subcommand_names():
        pytest.skip("`ffls lights` is not written yet")
    cap = _copy(small_capture, tmp_path_factory.mktemp("bad") / "cap")
    img = cap / "images"
    good = io.read_image(img / "0005.png").pixels
    (img / "0003.png").write_bytes((img / "0003.png").read_bytes()[:900])  # a copy that stopped
    io.write_png(img / "0005.png", good[::2, ::2])
    io.write_png(img / "0007.png", good.mean(axis=2).astype(np.uint8))
    io.write_png(img / "0009.png", good.astype(np.uint16) * 257)
    proc = ffls("lights", cap)
    return cap, proc


@pytest.mark.slow
def test_lights_goes_on_past_bad_photos(bad_photo_run):
    cap, proc = bad_photo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "error:" not in proc.stderr
    lights = json.loads((cap / "lights.json").read_text())
    assert len(lights["lights"]) == 24
    good = [e for e in lights["lights"] if e["image"] not in BAD_PHOTOS]
    assert sum(e["status"] == "ok" for e in good) >= 17  # the run went on
    assert "photos lit: the" not in proc.stderr  # four of 24 rejected is no alarm


def test_most_photos_rejected_is_one_warning_that_blames_the_spheres():
    from ffls.cli.lights_cmd import few_lit_warning

    assert few_lit_warning(12, 24, 4) is None and few_lit_warning(20, 24, 4) is None
    text = few_lit_warning(1, 24, 4)
    assert text is not None and "only 1 of 24" in text and "spheres.png" in text
    assert "\n" not in text and few_lit_warning(0, 0, 0) is None


@pytest.mark.slow
@pytest.mark.parametrize("name", [
    pytest.param(name, id=what) for name, (what, _) in sorted(BAD_PHOTOS.items())
])
def test_a_bad_photo_is_rejected_with_its_reason(bad_photo_run, name):
    cap, proc = bad_photo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    e = _entry(json.loads((cap / "lights.json").read_text()), name)
    assert e["status"] == "rejected", (BAD_PHOTOS[name][0], e["status"], e["reason"])
    reason = e["reason"] or ""
    assert any(w in reason.lower() for w in BAD_PHOTOS[name][1]), reason
    assert "\n" not in reason


@pytest.mark.slow
def test_the_report_goes_on_and_lists_every_rejected_photo(bad_photo_run, tmp_path):
    import html as html_lib

    cap, proc = bad_photo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    lights = json.loads((cap / "lights.json").read_text())
    rejected = [e for e in lights["lights"] if e["status"] == "rejected"]
    assert rejected
    out = tmp_path / "report.html"
    proc = ffls("report", cap, "-o", out, "--envmap", "procedural:overcast", "--subset", "8")
    assert proc.returncode == 0, proc.stderr[-3000:]
    html = out.read_text()
    for e in rejected:  # every rejected photo is listed with its reason
        row = f'<td class="l">{e["image"]}</td><td class="l">{html_lib.escape(e["reason"])}</td>'
        assert row in html, e
    assert '<section id="gallery">' in html and '<section id="subset">' in html


@pytest.mark.slow
def test_relight_goes_on_without_the_rejected_photos(bad_photo_run, tmp_path):
    cap, proc = bad_photo_run
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = ffls("relight", cap, "--envmap", "procedural:overcast", "-o", tmp_path / "o.exr")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert io.read_image(tmp_path / "o.exr").shape == (120, 160)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["all dark", "no spheres"])
def test_a_capture_without_usable_spheres_is_a_clear_error(small_capture, tmp_path, kind):
    need_command("lights")
    cap = _copy(small_capture, tmp_path / "cap")
    rng = np.random.default_rng(1)
    for p in sorted((cap / "images").glob("*.png")):
        if kind == "all dark":  # the lamp never fired: sensor noise only
            pix = rng.integers(0, 3, size=(120, 160, 3)).astype(np.uint8)
        else:  # a blank wall, lit unevenly: no circles anywhere
            ramp = np.linspace(40, 200, 160)[None, :, None] * np.ones((120, 1, 3))
            pix = (ramp + rng.normal(0, 2, ramp.shape)).clip(0, 255).astype(np.uint8)
        io.write_png(p, pix)
    proc = ffls("lights", cap)
    line = assert_one_line_error(proc, 1)
    assert str(cap) in line and ("sphere" in line or "dark" in line), line
    if kind == "all dark":
        assert "dark" in line, line
    assert not (cap / "lights.json").exists()
