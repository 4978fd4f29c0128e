"""How the sampling of large spheres moves the light directions at 12 MP (issue 10, item 6).

`benchmarks/lights_speed.py` renders a capture at 400 × 300, upscales it ×10 to 4000 × 3000
JPEGs and times ``ffls lights``; there the 12-MP median came out 0.004–0.029° worse than at
400 × 300.  This runs the same 12-MP capture (and its 400 × 300 original) through the light
stage with one option of `ffls.lights.model.LightsParams` changed at a time and prints, per
variant: photos accepted, max / median angle to the true ``direction_camera``, the mean error
vector's component along the camera's optical axis (the radial bias that a wrong sphere depth
or rim gives: degrees, + away from the camera), and the calibrated depth error of the near
spheres (mm).  No timing: run `lights_speed.py` for that.

Run (after ``lights_speed.py --photos 500`` has made the captures):
``PYTHONPATH=src .venv/bin/python benchmarks/lights_sampling.py --photos 500``
(``--variants default,one_ray_pixels=6000`` a subset; ``--small`` the 400 × 300 capture too).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

VARIANTS = ("default", "one_ray_pixels=3000", "one_ray_pixels=6000", "min_cos_view=0.3",
            "min_cos_view=0.4", "calibrate_depth=False")


def run_variant(folder: Path, variant: str) -> dict:
    from ffls.capture.manifest import load_capture
    from ffls.lights.driver import estimate_capture_lights, params_for_capture, prepare_spheres

    capture = load_capture(folder)
    params = params_for_capture(capture)
    if variant != "default":
        key, value = variant.split("=", 1)
        params = replace(params, **{key: ast.literal_eval(value)})
    spheres = prepare_spheres(capture, params, use_cache=False)
    data = estimate_capture_lights(capture, spheres, params=params, jobs=2, use_cache=False)
    truth = json.loads((folder / "truth.json").read_text())
    true_dir = {t["image"]: np.asarray(t["direction_camera"]) for t in truth["lights"]}
    ok = [e for e in data.entries if e.ok]
    est = np.array([e.direction_camera for e in ok])
    ref = np.array([true_dir[e.image] for e in ok])
    err = np.degrees(np.arccos(np.clip(np.sum(est * ref, axis=1), -1.0, 1.0)))
    # Depth error of the spheres nearest the camera (calibrated centre against the truth).
    true_c = np.array([s["center_camera"] for s in truth["spheres"]])
    got_c = np.array([s.center for s in spheres.spheres])
    near = np.argsort(np.linalg.norm(true_c, axis=1))[:2]
    depth_mm = []
    for k in near:
        j = int(np.argmin(np.linalg.norm(got_c - true_c[k], axis=1)))
        depth_mm.append(1000 * (np.linalg.norm(got_c[j]) - np.linalg.norm(true_c[k])))
    return {"accepted": len(ok), "photos": len(data.entries), "max": float(err.max()),
            "median": float(np.median(err)),
            "z_bias": float(np.degrees(np.mean(est - ref, axis=0))[2]),
            "near_depth_mm": depth_mm}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", type=int, default=500)
    ap.add_argument("--out", type=Path, default=Path("/tmp/ffls-lights-speed"))
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--small", action="store_true", help="also the 400 × 300 capture")
    args = ap.parse_args(argv)
    base = args.out / f"directional-{args.photos}-400x300-{args.spp}"
    folders = [("4000×3000", Path(f"{base}-jpg-x10"))]
    if args.small:
        folders.append(("400×300", Path(f"{base}-jpg-x1")))
    for _, f in folders:
        if not (f / "truth.json").is_file():
            print(f"{f}: no capture (run benchmarks/lights_speed.py --photos {args.photos})",
                  file=sys.stderr)
            return 2
    print("| size | variant | accepted | max ° | median ° | z bias ° | near depths (mm) |")
    print("|---|---|---|---|---|---|---|")
    for size, folder in folders:
        for variant in args.variants.split(","):
            r = run_variant(folder, variant)
            depths = ", ".join(f"{d:+.1f}" for d in r["near_depth_mm"])
            print(f"| {size} | {variant} | {r['accepted']}/{r['photos']} | {r['max']:.3f} | "
                  f"{r['median']:.3f} | {r['z_bias']:+.3f} | {depths} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
