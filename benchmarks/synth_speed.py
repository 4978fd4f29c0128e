"""Per-photo cost of `ffls synth`: Mitsuba variants, and re-lighting one loaded scene through
``mi.traverse`` versus loading a fresh scene for every photo.

Usage:  .venv/bin/python benchmarks/synth_speed.py [--size 320x240] [--spp 64] [--photos 8]

Prints one table: median seconds per photo (after one warm-up photo per method, which pays
for scene loading and, in LLVM, kernel compilation) and the ratio to the fastest method.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from ffls.synth import layouts, scene
from ffls.synth import render as synth_render


def _time_methods(mi, kind: str, lights, width: int, height: int,
                  spp: int) -> tuple[list[float], list[float]]:
    """Seconds per photo of both methods, interleaved photo by photo (the machine is shared,
    so alternating keeps slow spells from favouring one method); the first photo is a
    warm-up for both and not counted."""
    placeholder = scene.make_light(kind, [0, 0, 1], 2.0, 1.5)
    loaded = mi.load_dict(scene.scene_dict(mi, width, height,
                                           scene.light_emitter_dict(mi, placeholder)))
    params = mi.traverse(loaded)
    reuse, reload = [], []
    for k, light in enumerate(lights):
        t0 = time.perf_counter()
        scene.update_light(mi, params, light)
        np.array(mi.render(loaded, seed=k, spp=spp))
        t1 = time.perf_counter()
        fresh = mi.load_dict(scene.scene_dict(mi, width, height,
                                              scene.light_emitter_dict(mi, light)))
        np.array(mi.render(fresh, seed=k, spp=spp))
        t2 = time.perf_counter()
        if k:
            reuse.append(t1 - t0)
            reload.append(t2 - t1)
    return reuse, reload


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--photos", type=int, default=8)
    args = ap.parse_args()
    width, height = (int(v) for v in args.size.lower().split("x"))
    lay = layouts.light_layout("fibonacci", count=args.photos + 1)
    variants = ["scalar_rgb"]
    if synth_render.probe_variant("llvm_ad_rgb")[0]:
        variants.append("llvm_ad_rgb")
    rows = []
    for variant in variants:
        mi = synth_render._mitsuba(variant, None)
        for kind in ("directional", "area"):
            lights = [scene.make_light(kind, d, r, 1.5)
                      for d, r in zip(lay.directions, lay.distances, strict=True)]
            reuse, reload = _time_methods(mi, kind, lights, width, height, args.spp)
            rows.append((variant, kind, "re-light loaded scene", statistics.median(reuse)))
            rows.append((variant, kind, "load scene per photo", statistics.median(reload)))
    best = min(r[3] for r in rows)
    print(f"ffls synth per-photo cost, {width}x{height}, {args.spp} spp, "
          f"median of {args.photos} photos")
    print(f"{'variant':<12} {'light':<12} {'method':<24} {'s/photo':>8} {'× fastest':>10}")
    for variant, kind, method, t in rows:
        print(f"{variant:<12} {kind:<12} {method:<24} {t:8.3f} {t / best:10.2f}")


if __name__ == "__main__":
    main()
