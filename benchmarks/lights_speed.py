"""Speed of ``ffls lights`` on 12-megapixel JPEGs against decoding them, and its accuracy there.

Issue 10, item 6.  The recipe: a virtual capture rendered by ``ffls synth`` at 400 × 300, each
photo stored as 8-bit sRGB, upscaled × 10 (bicubic, `cv2.INTER_CUBIC`) to 4000 × 3000 and
stored as JPEG quality 92 (the camera matrix scaled with it).  The decode baseline is
``cv2.imread`` of the same files on one core (``cv2.setNumThreads(1)``), divided by 2 — what two
cores need to decode them.  The run is the real command, ``ffls --jobs 2 lights CAPTURE
--no-cache`` in a fresh process (imports, detection, calibration, every photo, lights.json and
the figures), timed by the wall clock; the ratio of the two is the figure of merit (target
≤ 3).  Both are measured in the same run, the baseline first and again after, and the ratio uses
their mean (a slow spell of the shared machine then hits both).

Accuracy: the same renders at their own 400 × 300 (JPEG quality 92 too) through the same
command; max / median angle between the estimated and the true ``direction_camera`` (camera
frame, so the stage frame's error does not enter), and the stage tilt.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/lights_speed.py --photos 500``
(``--no-jpeg-luma`` reads the photos in colour, ``--no-small`` skips the 400 × 300 run)
(renders are cached in ``--out``; about 1.5 MB per 12-MP photo).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def ffls(*args: str, env: dict | None = None) -> float:
    """Run the CLI in a fresh process; return its wall time (s)."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "ffls.cli.main", *args], check=True, env=env)
    return time.perf_counter() - t


def render(out: Path, n: int, spp: int, light: str) -> Path:
    folder = out / f"{light}-{n}-400x300-{spp}"
    if not (folder / "truth.json").is_file():
        layout = ["fibonacci", str(n)] if light == "directional" else ["handheld", str(n)]
        ffls("-q", "synth", str(folder), "--light", light, "--layout", *layout,
             "--size", "400x300", "--spp", str(spp), "--format", "exr")
    return folder


def as_jpeg(exr: Path, scale: int) -> Path:
    """The capture as 8-bit sRGB JPEG quality 92, upscaled × `scale` (bicubic) (cached)."""
    import cv2

    from ffls.capture.manifest import load_capture
    from ffls.imaging.codec import read_exr
    from ffls.synth.render import encode_photo

    folder = exr.with_name(f"{exr.name}-jpg-x{scale}")
    done = folder / ".done"
    if done.is_file():
        return folder
    (folder / "images").mkdir(parents=True, exist_ok=True)
    cap = load_capture(exr)
    for p in cap.images:
        srgb = encode_photo(read_exr(p), "png8").astype(np.float32)  # 8-bit codes, RGB
        if scale != 1:
            h, w = srgb.shape[:2]
            srgb = cv2.resize(srgb, (w * scale, h * scale), interpolation=cv2.INTER_CUBIC)
        img = np.clip(np.round(srgb), 0, 255).astype(np.uint8)
        cv2.imwrite(str(folder / "images" / (p.stem + ".jpg")), img[..., ::-1],
                    [cv2.IMWRITE_JPEG_QUALITY, 92])
    truth = json.loads((exr / "truth.json").read_text())
    K = np.array(truth["K"], float)
    # Pixel centres at integers: u' = s (u + ½) − ½.
    K2 = K.copy()
    K2[0, 0] *= scale
    K2[1, 1] *= scale
    K2[0, 2] = scale * (K[0, 2] + 0.5) - 0.5
    K2[1, 2] = scale * (K[1, 2] + 0.5) - 0.5
    truth["K"] = K2.tolist()
    truth["width"], truth["height"] = truth["width"] * scale, truth["height"] * scale
    for light in truth["lights"]:
        light["image"] = light["image"].rsplit(".", 1)[0] + ".jpg"
    (folder / "truth.json").write_text(json.dumps(truth, indent=1))
    import tomllib

    from ffls.capture.manifest import format_manifest

    data = tomllib.loads((exr / "ffls.toml").read_text())
    data["camera"].update(fx=float(K2[0, 0]), fy=float(K2[1, 1]), cx=float(K2[0, 2]),
                          cy=float(K2[1, 2]), response="srgb")
    if "width" in data["camera"]:
        data["camera"]["width"] = truth["width"]
        data["camera"]["height"] = truth["height"]
    data["images"]["glob"] = "images/*.jpg"
    (folder / "ffls.toml").write_text(format_manifest(data))
    done.write_text("ok")
    return folder


def decode_baseline(folder: Path) -> float:
    """cv2.imread of every photo on one core (s), divided by 2."""
    import cv2

    cv2.setNumThreads(1)
    files = sorted((folder / "images").glob("*.jpg"))
    t = time.perf_counter()
    for f in files:
        cv2.imread(str(f))
    return (time.perf_counter() - t) / 2


def accuracy(folder: Path) -> dict:
    from ffls.conventions import angle_between_deg

    truth = json.loads((folder / "truth.json").read_text())
    data = json.loads((folder / "lights.json").read_text())
    by_name = {t["image"]: t for t in truth["lights"]}
    err = [float(angle_between_deg(e["direction_camera"], by_name[e["image"]]["direction_camera"]))
           for e in data["lights"] if e["status"] == "ok"]
    tilt = float(angle_between_deg(np.array(data["stage"]["axes"])[2],
                                   np.array(truth["stage"]["axes"])[2]))
    return {"accepted": len(err), "photos": len(data["lights"]),
            "max": max(err) if err else float("nan"),
            "median": float(np.median(err)) if err else float("nan"), "tilt": tilt,
            "spheres": len(data["spheres"]),
            "candidates_rejected": sum(1 for c in data.get("candidates", []) if c.get("reason"))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", type=int, default=500)
    ap.add_argument("--out", type=Path, default=Path("/tmp/ffls-lights-speed"))
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--light", default="directional", choices=("directional", "point", "area"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--sphere-pixels", type=int, default=1000,
                    help="ffls lights --sphere-pixels (the large spheres' pixel cap)")
    ap.add_argument("--no-jpeg-luma", action="store_true",
                    help="ffls lights --no-jpeg-luma: read the photos in colour")
    ap.add_argument("--no-small", action="store_true", help="skip the 400 × 300 run")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    exr = render(args.out, args.photos, args.spp, args.light)
    small = as_jpeg(exr, 1)
    big = as_jpeg(exr, 10)
    print(f"captures ready in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    env = dict(os.environ)
    base1 = decode_baseline(big)
    cap = ["--sphere-pixels", str(args.sphere_pixels)]
    if args.no_jpeg_luma:
        cap.append("--no-jpeg-luma")
    run = ffls("-q", "--jobs", str(args.jobs), "lights", str(big), "--no-cache", *cap, env=env)
    base2 = decode_baseline(big)
    base = 0.5 * (base1 + base2)
    run_small = float("nan")
    if not args.no_small:
        run_small = ffls("-q", "--jobs", str(args.jobs), "lights", str(small), "--no-cache",
                         *cap, env=env)
    a_big = accuracy(big)
    a_small = None if args.no_small else accuracy(small)
    reading = json.loads((big / "lights.json").read_text()).get("photo_reading") or {}
    print(f"\nffls lights --jobs {args.jobs} --sphere-pixels {args.sphere_pixels}"
          f"{' --no-jpeg-luma' if args.no_jpeg_luma else ''}, "
          f"{args.photos} photos ({args.light} light), "
          f"machine: {os.cpu_count()} cores (shared); 12-MP photos read as "
          f"{reading.get('mode', '?')}")
    print("| photos | size | decode baseline (s) | ffls lights (s) | ratio | accepted | "
          "max ° | median ° | tilt ° | spheres |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print(f"| {args.photos} | 4000×3000 JPEG q92 | {base:.1f} (runs {base1:.1f}, {base2:.1f}) | "
          f"{run:.1f} | **{run / base:.2f}** | {a_big['accepted']}/{a_big['photos']} | "
          f"{a_big['max']:.3f} | {a_big['median']:.3f} | {a_big['tilt']:.3f} | "
          f"{a_big['spheres']} |")
    if a_small is None:
        return 0
    print(f"| {args.photos} | 400×300 JPEG q92 | – | {run_small:.1f} | – | "
          f"{a_small['accepted']}/{a_small['photos']} | {a_small['max']:.3f} | "
          f"{a_small['median']:.3f} | {a_small['tilt']:.3f} | {a_small['spheres']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
