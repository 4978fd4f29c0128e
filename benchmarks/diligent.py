"""Light directions on real photos: the DiLiGenT "ball" (Shi et al., CVPR 2016).

96 real photos (16-bit PNG, 612 × 512) of a glossy white ball on dark cloth, each under one of
96 calibrated lights (``light_directions.txt``: x right, y up, z towards the camera — camera
(x, −y, −z) in ffls's frame).  The camera is near-orthographic and its intrinsics are not given,
so the capture is built as users of such data do: fx = fy = 1e5 px, the principal point at the
image centre, one sphere (its radius in capture units is arbitrary: with so long a lens its
distance follows, R fx / r_px), no stage plane, no circle hint (ffls finds the ball).  The photos
are copied into a temporary capture folder (not ``mask.png`` nor ``Normal_gt.png``).

Run three ways against the file's directions, in the camera frame:

* ``matte`` — the ball as a matte sphere with a moving highlight (the robust Lambertian model,
  the capture's own poor-fit threshold);
* ``glossy`` — ``[spheres] kind = "glossy"``: the camera ray reflected at the highlight;
* ``paper`` — the paper's recipe (eq. 2 by linear least squares, one ray per pixel), a baseline.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/diligent.py`` (``--jpeg 92`` stores the photos as
8-bit sRGB JPEG first, ``--no-jpeg-luma`` reads those in colour; ``--data`` another copy,
``--step 4`` a quarter of the photos).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "diligent_ball"
FOCAL = 1e5  # pixels: near-orthographic


def build_capture(data: Path, folder: Path, kind: str = "matte", step: int = 1,
                  jpeg: int | None = None) -> list[int]:
    """Write a capture folder of the ball's photos (every `step`-th); return their indices.

    `jpeg` stores each photo as 8-bit sRGB JPEG of that quality instead of the 16-bit linear
    PNG (what a camera's JPEG of the same scene would hold, but its own tone curve)."""
    import cv2

    names = (data / "filenames.txt").read_text().split()
    picked = list(range(0, len(names), step))
    (folder / "images").mkdir(parents=True, exist_ok=True)
    for i in picked:
        if jpeg is None:
            shutil.copy(data / names[i], folder / "images" / names[i])
            continue
        from ffls.display import linear_to_srgb

        linear = cv2.imread(str(data / names[i]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 65535
        codes = np.round(np.clip(linear_to_srgb(linear), 0, 1) * 255).astype(np.uint8)
        cv2.imwrite(str(folder / "images" / (Path(names[i]).stem + ".jpg")), codes,
                    [cv2.IMWRITE_JPEG_QUALITY, int(jpeg)])  # BGR in, BGR out
    h, w = cv2.imread(str(data / names[0]), cv2.IMREAD_UNCHANGED).shape[:2]
    kind_line = "" if kind == "matte" else f'kind = "{kind}"\n'
    response, glob = ("linear", "images/*.png") if jpeg is None else ("srgb", "images/*.jpg")
    (folder / "ffls.toml").write_text(
        f"[camera]\nfx = {FOCAL}\nfy = {FOCAL}\ncx = {(w - 1) / 2}\ncy = {(h - 1) / 2}\n"
        f'response = "{response}"\n'
        f"[spheres]\nradius = 1.0\n{kind_line}"
        f'[images]\nglob = "{glob}"\n')
    return picked


def truth_camera(data: Path) -> np.ndarray:
    """(96, 3) the file's light directions in ffls's camera frame (x, −y, −z), unit."""
    d = np.loadtxt(data / "light_directions.txt") * np.array([1.0, -1.0, -1.0])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def run(data: Path, kind: str, step: int = 1, jobs: int = 2, cell_samples: int | None = None,
        jpeg: int | None = None, jpeg_luma: bool = True) -> dict:
    """Estimate the lights of the ball one way; errors (degrees) against the file."""
    from ffls.capture.manifest import load_capture
    from ffls.lights.driver import estimate_capture_lights, params_for_capture, prepare_spheres

    with tempfile.TemporaryDirectory(prefix="ffls-diligent-") as tmp:
        folder = Path(tmp)
        picked = build_capture(data, folder, "glossy" if kind == "glossy" else "matte", step,
                               jpeg)
        cap = load_capture(folder)
        over = {}
        if kind == "paper":
            over = dict(paper=True, footprint="center", calibrate=False, bounce=False,
                        ambient=False)
        if cell_samples is not None:
            over["cell_samples"] = cell_samples
        over["jpeg_luma"] = jpeg_luma
        params = params_for_capture(cap, **over)
        t0 = time.perf_counter()
        spheres = prepare_spheres(cap, params, use_cache=False)
        lights = estimate_capture_lights(cap, spheres, params, jobs=jobs, use_cache=False)
        seconds = time.perf_counter() - t0
    truth = truth_camera(data)[picked]
    ok = np.array([e.ok for e in lights.entries])
    err = np.full(len(picked), np.nan)
    for j, e in enumerate(lights.entries):
        if e.ok:
            err[j] = np.degrees(np.arccos(np.clip(np.dot(e.direction_camera, truth[j]), -1, 1)))
    return {"kind": kind, "photos": len(picked), "accepted": int(ok.sum()),
            "median": float(np.nanmedian(err)) if ok.any() else float("nan"),
            "max": float(np.nanmax(err)) if ok.any() else float("nan"),
            "circle": [round(float(x), 2) for x in spheres.spheres[0].circle_px],
            "seconds": seconds,
            "reading": (lights.extra.get("photo_reading") or {}).get("mode"),
            "reasons": sorted({e.reason for e in lights.entries if not e.ok})[:3]}


TARGETS = {"matte": "every photo; median ≤ 1.2°, max ≤ 2.5°", "glossy": "median ≤ 1°",
           "paper": "(baseline)"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--step", type=int, default=1, help="use every STEP-th photo")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--kinds", nargs="*", default=["matte", "glossy", "paper"])
    ap.add_argument("--cell-samples", type=int, default=None,
                    help="LightsParams.cell_samples (default: ffls lights' own)")
    ap.add_argument("--jpeg", type=int, default=None, metavar="Q",
                    help="store the photos as 8-bit sRGB JPEG of quality Q (the luma reading's "
                         "real-data check)")
    ap.add_argument("--no-jpeg-luma", action="store_true",
                    help="read JPEG photos in colour (ffls lights --no-jpeg-luma)")
    args = ap.parse_args(argv)
    if not (args.data / "light_directions.txt").is_file():
        print(f"{args.data}: DiLiGenT ball not found (see ../shared/data/README.md)",
              file=sys.stderr)
        return 2
    print("| sphere model | photos accepted | median | max | target | circle (u, v, r px) | "
          "photos read | time |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in args.kinds:
        r = run(args.data, kind, args.step, args.jobs, args.cell_samples, args.jpeg,
                not args.no_jpeg_luma)
        print(f"| {kind} | {r['accepted']} / {r['photos']} | {r['median']:.2f}° | "
              f"{r['max']:.2f}° | {TARGETS[kind]} | {r['circle']} | {r['reading']} | "
              f"{r['seconds']:.0f} s |", flush=True)
        for reason in r["reasons"]:
            print(f"  rejected: {reason}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
