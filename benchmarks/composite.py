"""Compositing against a renderer — the paper's figure 10 as numbers.

On the virtual light stage (`ffls.synth`) an object capture (the object on a grey table) and a
surface-only capture (``--no-object``, other lights, fewer photos) are composited by
``ffls composite`` into the background of each target scene (``--target``: ``sunset``, a low sun
casting a long shadow; ``room``, a ceiling panel and a window) under the light map rendered at
the object's place, and compared with Mitsuba's render of that scene with the object in it.

Figures (relative RMSE ``‖a − b‖₂ / ‖b‖₂`` over RGB):

* **relight** — the object capture relit under the target map against Mitsuba's render of the
  stage under that map's upper hemisphere (``truth.json`` ``envmaps``): the relighting error of
  the object alone under the same map (the issue's yardstick);
* **composite** — the composite against the target truth, whole image, and the ratio to
  *relight*;
* **changed** — the same over the pixels where the truth differs from the background by more
  than 5 % (RGB sums): the object, its shadow, its bounced light;
* **matte** — the automatic matte thresholded at 0.5 against the truth silhouette (``truth/
  silhouette.exr`` > 0.5): the fraction of its boundary pixels within 1 px of the true boundary.

With the true lights (``truth.json``) and with the lights ``ffls lights`` estimates from the
spheres; the automatic matte, and (for reference) the perfect matte (the truth silhouette).

``--hard-light carve`` rows relight the map's small bright source (the sunset's sun) by shadow
carving (`ffls.composite.hardlight`); a map without one (the room) composites as with ``off``.

Run: ``.venv/bin/python benchmarks/composite.py`` (renders cached in ``--out``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

THRESHOLD = 0.05


def rel_rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def changed_mask(truth: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Pixels where the truth's RGB sum differs from the background's by more than 5 %."""
    t, b = truth.sum(axis=-1), background.sum(axis=-1)
    return np.abs(t - b) > THRESHOLD * np.maximum(b, 1e-12)


def boundary_fraction(estimate: np.ndarray, want: np.ndarray, px: float = 1.0) -> float:
    """Fraction of `estimate`'s boundary pixels within `px` of `want`'s boundary."""
    from scipy import ndimage

    def edge(m):
        return m & ~ndimage.binary_erosion(m, border_value=0)

    dist = ndimage.distance_transform_edt(~edge(want))
    e = edge(estimate)
    return float(np.mean(dist[e] <= px)) if e.any() else 0.0


def attribution(image: np.ndarray, want: np.ndarray, changed: np.ndarray,
                classes: dict[str, np.ndarray]) -> dict[str, tuple[float, float, float, int]]:
    """Where a composite's changed-pixel error is: each class's own relative RMSE over its
    changed pixels, its share of their squared error, and the changed figure were that
    class replaced by the truth."""
    err = ((image - want) ** 2).sum(-1)
    out = {}
    for name, m in classes.items():
        sel = m & changed
        fixed = np.where(m[..., None], want, image)
        out[name] = (rel_rmse(image[sel], want[sel]) if sel.any() else 0.0,
                     float(err[sel].sum() / max(err[changed].sum(), 1e-300)),
                     rel_rmse(fixed[changed], want[changed]), int(sel.sum()))
    return out


def write_true_lights(root: Path) -> Path:
    """``true-lights.json`` in a synth capture: its truth's directions, irradiance and stage."""
    from ffls.conventions import StageFrame
    from ffls.lights.lightsfile import LightEntry, LightsData, SphereRecord, write_lights_json

    t = json.loads((root / "truth.json").read_text())
    entries = [LightEntry(image=e["image"], direction=np.array(e["direction_stage"]),
                          irradiance=float(e["irradiance"])) for e in t["lights"]]
    out = root / "true-lights.json"
    spheres = [SphereRecord(np.array(sp["center_camera"]), float(t["sphere_radius"]))
               for sp in t["spheres"]]
    write_lights_json(out, LightsData(stage=StageFrame.from_dict(t["stage"]), entries=entries,
                                      spheres=spheres))
    return out


def estimate_lights(obj_root: Path, surf_root: Path) -> tuple[Path, Path]:
    """``estimated-lights.json`` of both captures by `ffls.lights` (what ``ffls lights`` runs),
    the surface capture's with the object capture's fitted spheres (the spheres stay put, so
    the stage is calibrated once and both captures share its frame)."""
    from ffls.capture.manifest import load_capture
    from ffls.lights.driver import estimate_capture_lights, params_for_capture, prepare_spheres
    from ffls.lights.lightsfile import write_lights_json

    obj, surf = load_capture(obj_root), load_capture(surf_root)
    params = params_for_capture(obj)
    spheres = prepare_spheres(obj, params, count=4)
    outs = (obj_root / "estimated-lights.json", surf_root / "estimated-lights.json")
    for cap, out in zip((obj, surf), outs, strict=True):
        write_lights_json(out, estimate_capture_lights(cap, spheres, params, jobs=2))
    return outs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/ffls-composite"))
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--count", type=int, default=200, help="object photos (fibonacci)")
    ap.add_argument("--surface-count", type=int, default=120, help="surface photos")
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--target-spp", type=int, default=256)
    ap.add_argument("--floor-albedo", type=float, default=0.35)
    ap.add_argument("--targets", nargs="+", default=["sunset", "room"])
    ap.add_argument("--filters", nargs="+", default=["voronoi", "linear"])
    ap.add_argument("--surface-lights", choices=("same", "other"), default="other",
                    help="surface capture under the object capture's lights, or under "
                         "--surface-count other ones")
    ap.add_argument("--masks", nargs="+", choices=("none", "spheres"),
                    default=["none", "spheres"],
                    help="local masks: none, or the spheres left out of the difference "
                         "(ffls composite --mask-spheres)")
    ap.add_argument("--mattes", nargs="+", choices=("auto", "perfect"),
                    default=["auto", "perfect"],
                    help="the automatic matte, and/or the truth silhouette for reference")
    ap.add_argument("--hard-light", nargs="+", choices=("off", "carve"), default=["off", "carve"],
                    help="ffls composite --hard-light: off, or the map's small bright source "
                         "relit by shadow carving (ffls.composite.hardlight)")
    ap.add_argument("--no-estimated", action="store_true", help="skip ffls lights")
    args = ap.parse_args(argv)

    from ffls.capture.manifest import load_capture
    from ffls.composite.pipeline import composite_captures
    from ffls.errors import FflsError
    from ffls.imaging.codec import read_exr
    from ffls.relight.combine import load_lights, relight_capture
    from ffls.relight.envmap import load_envmap
    from ffls.synth.config import SynthConfig
    from ffls.synth.render import render_capture

    width, height = (int(v) for v in args.size.split("x"))
    obj_dir, surf_dir = args.out / "object", args.out / "surface"
    t0 = time.perf_counter()
    base = SynthConfig(light="directional", layout="fibonacci", count=args.count, width=width,
                       height=height, spp=args.spp, seed=1, floor_albedo=args.floor_albedo,
                       targets=tuple(args.targets), target_spp=args.target_spp)
    render_capture(obj_dir, base)
    maps = tuple(str(obj_dir / "target" / t / "envmap.exr") for t in args.targets)
    render_capture(obj_dir, base.replace(envmaps=maps, envmap_spp=args.target_spp))
    if args.surface_lights == "same":
        surf_dir = args.out / "surface-same"
        render_capture(surf_dir, base.replace(seed=3, with_object=False, targets=()))
    else:
        render_capture(surf_dir, base.replace(count=args.surface_count, seed=2,
                                              with_object=False, targets=()))
    print(f"renders ready in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    truth = json.loads((obj_dir / "truth.json").read_text())
    env_truth = {Path(e["source"]).parent.name: e["image"] for e in truth["envmaps"]}
    obj, surf = load_capture(obj_dir), load_capture(surf_dir)
    silhouette = read_exr(obj_dir / "truth" / "silhouette.exr").mean(axis=-1)

    sources = {"true": (write_true_lights(obj_dir), write_true_lights(surf_dir))}
    if not args.no_estimated:
        sources["ffls lights"] = estimate_lights(obj_dir, surf_dir)
    print(f"# {width}×{height}, object N = {args.count}, surface N = {args.surface_count}, "
          f"spp {args.spp}, target spp {args.target_spp}, table albedo {args.floor_albedo}, "
          f"surface lights {args.surface_lights}, "
          "directional lights, interreflections, box filter")
    print("| scene | lights | filter | hard light | matte | local mask | relight | composite "
          "| ratio | changed (px) | matte boundary ≤ 1 px | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    attributed = []
    for t in args.targets:
        folder = obj_dir / "target" / t
        bg, want = read_exr(folder / "background.exr"), read_exr(folder / "truth.exr")
        env = load_envmap(folder / "envmap.exr")
        changed = changed_mask(want, bg)
        stage_truth = read_exr(obj_dir / env_truth[t])
        for name, (olights, slights) in sources.items():
            for filt in args.filters:
                relit = relight_capture(obj, load_lights(obj, olights), env,
                                        method=filt).images[0]
                relight_err = rel_rmse(relit, stage_truth)
                mattes = [m for m in (("auto", None), ("perfect", silhouette))
                           if m[0] in args.mattes]
                for hard, (matte_name, matte), mask in itertools.product(
                        args.hard_light, mattes, args.masks):
                    t1 = time.perf_counter()
                    try:
                        res = composite_captures(obj, surf, bg, env, olights, slights,
                                                 matte=matte, method=filt,
                                                 mask_spheres=mask == "spheres",
                                                 hard_light=hard)
                    except FflsError as exc:
                        print(f"| {t} | {name} | {filt} | {hard} | {matte_name} | {mask} | "
                              f"{100 * relight_err:.2f} % | refused: {exc} |", flush=True)
                        continue
                    took = time.perf_counter() - t1
                    err = rel_rmse(res.image, want)
                    ch = rel_rmse(res.image[changed], want[changed])
                    bnd = (f"{100 * boundary_fraction(res.matte > 0.5, silhouette > 0.5):.1f} %"
                           if matte is None else "—")
                    if hard != "off" and res.hard_light is None:
                        hard = "carve (no hard light)"
                    elif hard != "off" and res.hard_light.highlight is not None:
                        inside = res.matte > 0.5
                        hl = res.hard_light
                        classes = {"object": inside, "table": ~inside,
                                   "highlights": inside & hl.highlight,
                                   "shadow edges": inside & hl.shadow_edge,
                                   "rest of object": inside & ~hl.highlight & ~hl.shadow_edge}
                        attributed.append((f"{t} | {name} | {filt} | {matte_name} | {mask}",
                                           100 * ch,
                                           attribution(res.image, want, changed, classes)))
                    print(f"| {t} | {name} | {filt} | {hard} | {matte_name} | {mask} "
                          f"| {100 * relight_err:.2f} % "
                          f"| {100 * err:.2f} % | {err / relight_err:.2f}× "
                          f"| {100 * ch:.2f} % ({int(changed.sum())}) | {bnd} | {took:.0f} |",
                          flush=True)
    if attributed:
        print("\nWhere the carve rows' changed-pixel error is (object: inside the matte > 0.5; "
              "per class: changed px, own relative RMSE, share of the squared error, the changed "
              "figure with that class replaced by the truth):")
        names = list(attributed[0][2])
        print("| scene | lights | filter | matte | local mask | changed | "
              + " | ".join(names) + " |")
        print("|---|---|---|---|---|---|" + "---|" * len(names))
        for row, ch, att in attributed:
            cells = [f"{n} px, {100 * o:.1f} %, {100 * sh:.0f} %, → {100 * f:.2f} %"
                     for o, sh, f, n in att.values()]
            print(f"| {row} | {ch:.2f} % | " + " | ".join(cells) + " |", flush=True)
    print(f"total {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
