"""Glossy highlights at the true sphere centres: the quadric's vertex against the fitted lobe.

For every photo of each capture (a `ffls synth` glossy stage with its ``truth.json``) and every
glossy sphere, the highlight is centred on the sphere placed at its true centre
(`ffls.lights.glossy.highlight_candidates`), once with the quadric's vertex alone and once with
the microfacet lobe fitted to its pixels (`ffls.lights.highlight_lobe`); prints, per capture,
the median, 90th percentile and largest angle between the reflected ray and the true light,
and the same binned by how squarely the highlight faces the camera (cos θ_v).  Only the
highlight's centring is measured here: no detection, no centre fit, no combination.

    PYTHONPATH=src python benchmarks/glossy_highlights.py /tmp/ffls-gen/glossy-spheres-*-32-24
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ffls import api
from ffls.conventions import angle_between_deg
from ffls.display import luminance
from ffls.lights.glossy import glossy_pixels, highlight_candidates

BINS = ((0.0, 0.45), (0.45, 0.6), (0.6, 0.75), (0.75, 0.9), (0.9, 1.01))


def capture_errors(folder: Path) -> dict[bool, list[tuple[float, float]]]:
    """{lobe: [(cos θ_v, error in degrees), …]} over every photo and glossy sphere."""
    truth = json.loads((folder / "truth.json").read_text())
    K = np.array(truth["K"])
    out: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    for light in truth["lights"]:
        image = api.read_image(folder / "images" / Path(light["image"]).name)
        lum = luminance(image).astype(np.float64)
        toward = np.array(light["direction_camera"])
        for s in truth["spheres"]:
            if s.get("kind") != "glossy":
                continue
            c, R = np.array(s["center_camera"]), float(s["radius"])
            sp = glossy_pixels(c, R, K, None, lum.shape)
            y = lum[sp.rows, sp.cols]
            sat = np.zeros(len(y), bool)
            for lobe in (False, True):
                found = highlight_candidates(y, sat, sp, c, R, K, None, lobe=lobe)
                if found:
                    h = found[0]
                    out[lobe].append((float(h.normal @ h.view),
                                      float(angle_between_deg(h.direction, toward))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("captures", nargs="+", type=Path)
    args = ap.parse_args()
    print(f"{'capture':58s} {'method':7s} {'n':>4s} {'median':>7s} {'p90':>7s} {'max':>7s}   "
          + "  ".join(f"cos {lo:.2f}-{min(hi, 1):.2f}" for lo, hi in BINS))
    for folder in args.captures:
        errors = capture_errors(folder)
        for lobe in (False, True):
            rows = np.array(errors[lobe]).reshape(-1, 2)
            if not len(rows):
                continue
            e = rows[:, 1]
            bins = []
            for lo, hi in BINS:
                b = (rows[:, 0] >= lo) & (rows[:, 0] < hi)
                bins.append(f"{np.sqrt(np.mean(e[b] ** 2)):6.3f} ({b.sum():2d})" if b.any()
                            else " " * 11)
            print(f"{folder.name[:58]:58s} {'lobe' if lobe else 'quadric':7s} {len(e):4d} "
                  f"{np.median(e):7.3f} {np.percentile(e, 90):7.3f} {np.max(e):7.3f}   "
                  + "  ".join(f"{x:>13s}" for x in bins))
    print("\nerrors in degrees; the bins give the RMS error (and count) by cos θ_v")


if __name__ == "__main__":
    main()
