"""The spheres' depths behind the stage tilt, on the generalisation grid's captures.

The stage's plane (`ffls.lights.spheres.frame_centers`) needs each sphere's distance from the
camera to a millimetre or two: on issue 10's stage A (four spheres 0.45 m apart, camera 28° up)
it tilts ~0.06° per millimetre by which the front pair's depth errors differ from the back
pair's.  For each capture folder this prints the plane's tilt (degrees, against
``truth.json``) through four sets of depths along the calibrated lines of sight:

* **shading** — the shading's depth and eq. (1)'s, by their inverse variance (the plane before
  stop 14; `frame_centers` without ``limb_depth``);
* **plain edges** — the silhouettes of all photos at once (`ffls.lights.limb.
  silhouette_depth`) on the plain half-level edges;
* **corrected** — the same on blur-corrected edges (`ffls.lights.silhouette.blur_shift`);
* **plane** — what ``lights.json`` holds: both kinds, weighed by their disagreement;

and the mean depth error of the plain and the corrected silhouettes (mm, + = too far), with
their spread over the capture's spheres.

Run the grid first (it writes ``bench-lights.json`` into each capture folder), e.g.

    PYTHONPATH=src .venv/bin/python benchmarks/generalisation.py --out /tmp/ffls-gen --photos 12
    PYTHONPATH=src .venv/bin/python benchmarks/stage_depths.py /tmp/ffls-gen/*-32-12*
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ffls.imaging.linear import load_radiance
from ffls.lights.calibration import light_towards
from ffls.lights.lightsfile import entry_from_dict
from ffls.lights.limb import photo_edges, silhouette_depth
from ffls.lights.spheres import Sphere, frame_centers


def plane_normal(points: np.ndarray) -> np.ndarray:
    return np.linalg.svd(points - points.mean(axis=0))[2][2]


def tilt_deg(points: np.ndarray, truth: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(plane_normal(points)
                                                            @ plane_normal(truth)))))))


def capture_row(folder: Path) -> str | None:
    truth = json.loads((folder / "truth.json").read_text())
    lights = json.loads((folder / "bench-lights.json").read_text())
    records = lights.get("spheres", [])
    if len(records) < 3 or any(s.get("edge_residual_px") is None for s in records):
        return None  # no plane of three spheres, or glossy spheres (no silhouette depths)
    response = "srgb" if 'response = "srgb"' in (folder / "ffls.toml").read_text() else "linear"
    images = [load_radiance(p, response).radiance for p in sorted((folder / "images").iterdir())]
    K = np.asarray(truth["K"], dtype=np.float64)
    spheres = [Sphere.from_dict(s) for s in records]
    true_all = np.array([t["center_camera"] for t in truth["spheres"]], dtype=np.float64)
    true_c = true_all[[int(np.argmin(np.linalg.norm(true_all - s.center, axis=1)))
                       for s in spheres]]
    z_true = np.linalg.norm(true_c, axis=1)
    rms = (lights.get("calibration") or {}).get("relative_rms")
    entries = [entry_from_dict(e) for e in lights["lights"]]
    depths: dict[bool, list[float]] = {False: [], True: []}
    for s in spheres:
        for corrected in (False, True):
            towards = [light_towards(e, s.center) for e in entries]
            edges, limb = photo_edges(images, towards, s.center, s.radius, K,
                                      blur_corrected=corrected)
            fit = silhouette_depth(edges, limb, s.center, s.radius, K)
            depths[corrected].append(np.nan if fit is None else fit[0])
    sight = np.array([s.center / np.linalg.norm(s.center) for s in spheres])
    shading = frame_centers([replace(s, limb_depth=None) for s in spheres], rms)
    plane = np.asarray(lights["stage"]["axes"], dtype=np.float64)[2]
    true_n = np.asarray(truth["stage"]["axes"], dtype=np.float64)[2]
    cells = [f"{tilt_deg(shading, true_c):8.3f}"]
    errors = []
    for corrected in (False, True):
        z = np.array(depths[corrected])
        ok = bool(np.all(np.isfinite(z)))
        cells.append(f"{tilt_deg(sight * z[:, None], true_c):8.3f}" if ok else "       —")
        errors.append(1e3 * (z - z_true))
    cells.append(f"{np.degrees(np.arccos(min(1.0, abs(float(plane @ true_n))))):8.3f}")
    for e in errors:
        cells.append(f"{np.nanmean(e):+6.1f} ±{np.nanstd(e):4.1f}")
    return f"{folder.name[:52]:<52} " + " ".join(cells)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path, help="capture folders of the grid")
    args = ap.parse_args()
    print(f"{'capture':<52} {'shading':>8} {'plain':>8} {'correct':>8} {'plane':>8} "
          f"{'plain mm':>11} {'corrected mm':>12}")
    print("-" * 116)
    for folder in args.folders:
        if (folder / "bench-lights.json").is_file():
            row = capture_row(folder)
            if row:
                print(row, flush=True)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
