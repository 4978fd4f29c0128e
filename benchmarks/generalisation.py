"""Light directions on virtual stages ffls was never tuned on (issue 10, item 4).

Each row renders one varied stage with `ffls.synth` (Mitsuba 3; `ffls.synth.stage.StageSpec`:
another camera elevation or lens, 1–6 spheres of another size, some in front of the object,
glossy spheres, decoys — round parts of the object the size of a sphere —, a grey floor, room
light, 8-bit JPEG) and runs the real pipeline on the photos alone: ``ffls lights CAPTURE`` as a
user would (no circle hints, no sphere count; ``ffls.toml`` holds what ``ffls synth`` writes: the
true intrinsics, the spheres' radius and albedo — but for the mixed row, whose ``[spheres] kinds``
needs circle hints: those are written as a user clicks them, `write_hints`).  It then compares
``lights.json`` with ``truth.json``:

* **max / median** — angle between the estimated and the true ``direction_camera`` (camera
  frame, so independent of the estimated stage frame) over the accepted photos, degrees;
* **tilt** — angle between the estimated and the true stage normal (``stage.axes[2]``); only a
  target for rows with ≥ 3 (coplanar) spheres, where the plane is measured rather than assumed;
* **rejected** — photos ``ffls lights`` rejected, with how many of them really have a shadowed
  sphere (truth ``sphere_shadowed_fraction`` > 0.02);
* **decoys kept / missed** — estimated spheres that are not a real sphere (their image centre
  within a radius of a decoy's, or on nothing known), and true spheres no estimated sphere
  matches that way (among those the camera sees ≥ 90 % of: truth ``visible_fraction``);
* **E spread** — standard deviation / mean of estimated ÷ true irradiance (glossy-only rows
  give no irradiance).

Targets (issue 10): directional max ≤ 0.25° direct, ≤ 0.5° with interreflections; 8-bit, area
light at 2 m and hand-held point light ≤ 0.75°; glossy ≤ 0.5°; E spread ≤ 3 %; no decoy kept, no
sphere missed; tilt ≤ 0.2° with ≥ 3 spheres.  A row passes when all of its targets hold and
``ffls lights`` ran to the end.

Run: ``PYTHONPATH=src .venv/bin/python benchmarks/generalisation.py --out /tmp/ffls-gen``
(renders are cached in ``--out``: the first run renders ~350 small photos, a few minutes on two
cores; ``--only TEXT`` runs the rows whose name contains TEXT; ``--direct-only`` renders them
without interreflections, a diagnostic of what the misses come from; ``--depths`` prints each
sphere's depth error from its silhouette, after the shading calibration and from all photos'
silhouettes (`ffls.lights.limb`), a diagnostic of the stage tilt; ``--seeds N`` runs every
row with N seeds — other hand-held light positions and path-tracing noise — and prints each
seed's table and the stage tilt across them: one seed's tilt is one draw, the seeds show how
far it moves).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

ISSUE_A = dict(elevation_deg=28.0, spheres=4, placement="front", radius=0.0175,
               decoys=("yellow-top",))
ISSUE_B = dict(elevation_deg=45.0, focal_mm=24.0, spheres=5, radius=0.015,
               decoys=("yellow-top", "white-ball"), ambient=0.01)


@dataclass(frozen=True)
class Row:
    """One stage of the grid: `ffls.synth` options and the row's direction target (degrees)."""

    name: str
    target: float
    light: str = "directional"
    layout: str = "fibonacci"
    direct_only: bool = False
    encoding: str = "exr"
    lamp: str = "even"
    floor_albedo: float = 0.04
    stage: dict[str, Any] = field(default_factory=dict)
    # Circle hints and their kinds in ffls.toml, as a user clicks them (a mixed set of matte
    # and glossy spheres needs them: `[spheres] kinds`): each circle up to 2 px off, its
    # radius up to 1 px (`write_hints`).
    hints: bool = False


ROWS = [
    Row("directional, direct only", 0.25, direct_only=True),
    Row("directional, interreflections", 0.5),
    Row("directional, 8-bit JPEG", 0.75, encoding="jpg"),
    Row("area 10 cm at 2 m", 0.75, light="area"),
    Row("hand-held point 1.4-2.5 m", 0.75, light="point", layout="handheld", lamp="constant"),
    Row("glossy spheres (2 chrome, 2 black)", 0.5,
        stage=dict(finishes=("chrome", "black", "black", "chrome"))),
    # Added at stop 16: glossy spheres found without hints under lights that are not distant;
    # both failed there (the centres' fit assumed distant lights), pass at 12 photos from
    # stop 17 (docs/benchmarks.md).
    Row("glossy spheres, hand-held point 1.4-2.5 m", 0.5, light="point", layout="handheld",
        lamp="constant", stage=dict(finishes=("chrome", "black", "black", "chrome"))),
    Row("glossy spheres, area 10 cm at 2 m", 0.5, light="area",
        stage=dict(finishes=("chrome", "black", "black", "chrome"))),
    # Added at stop 18: a mixed set (the issue's `kinds`), whose rays combine by their
    # uncertainty; the only row with hints, as the contract asks for mixed sets.
    Row("mixed: 2 matte, 2 glossy, circles and kinds hinted", 0.5, hints=True,
        stage=dict(finishes=("chrome", "matte", "black", "matte"))),
    Row("decoys: yellow top, white ball 0.7R on the floor", 0.5,
        stage=dict(decoys=("yellow-top", "white-ball"))),
    Row("decoy: white ball on the post (above the table)", 0.5, stage=dict(decoys=("white-top",))),
    Row("decoy: red ball on the floor", 0.5, stage=dict(decoys=("red-ball",))),
    Row("camera 28°", 0.5, stage=dict(elevation_deg=28.0)),
    Row("camera 45°", 0.5, stage=dict(elevation_deg=45.0)),
    Row("wide lens 24 mm (camera 0.6 m)", 0.5, stage=dict(focal_mm=24.0)),
    Row("1 sphere", 0.5, stage=dict(spheres=1)),
    Row("3 spheres", 0.5, stage=dict(spheres=3)),
    Row("5 spheres", 0.5, stage=dict(spheres=5)),
    Row("6 spheres", 0.5, stage=dict(spheres=6)),
    Row("2 of 4 spheres in front of the object", 0.5, stage=dict(placement="front")),
    Row("spheres of 3 cm radius", 0.5, stage=dict(radius=0.03)),
    Row("floor albedo 0.3", 0.5, floor_albedo=0.3),
    Row("ambient room light", 0.5, stage=dict(ambient=0.01)),
    Row("issue stage A: 28°, 4×3.5 cm, 2 in front, yellow top; hand-held point", 0.75,
        light="point", layout="handheld", lamp="constant", stage=ISSUE_A),
    Row("issue stage A, area 10 cm at 2 m", 0.75, light="area", stage=ISSUE_A),
    Row("issue stage B: 45°, 24 mm, 5×3 cm, white ball, room light, JPEG", 0.75,
        encoding="jpg", stage=ISSUE_B),
]
E_SPREAD_TARGET = 0.03
TILT_TARGET = 0.2
SHADOWED = 0.02


def slug(name: str) -> str:
    keep = "".join(c if c.isalnum() else "-" for c in name.lower())
    return "-".join(p for p in keep.split("-") if p)[:60]


def render(row: Row, args: argparse.Namespace) -> Path:
    """Render (or reuse) the row's capture under ``args.out``."""
    from ffls.synth import SynthConfig, render_capture
    from ffls.synth.stage import make_stage

    # The light's kind joins the name: slugs are cut at 60 characters, and a long row's name
    # with " (direct only)" would otherwise share the folder of the row with interreflections.
    direct = "-direct" if row.direct_only and "direct" not in slug(row.name) else ""
    seed = f"-s{args.seed}" if args.seed else ""  # seed 0 keeps the folders it always had
    folder = (args.out / f"{slug(row.name)}{direct}-{args.width}x{args.height}-{args.spp}"
              f"-{args.photos}{seed}")
    cfg = SynthConfig(light=row.light, layout=row.layout, count=args.photos, distance=2.0,
                      lamp=row.lamp, width=args.width, height=args.height, spp=args.spp,
                      seed=args.seed, direct_only=row.direct_only, encoding=row.encoding,
                      floor_albedo=row.floor_albedo, stage=make_stage(**row.stage),
                      threads=args.jobs)
    t = time.perf_counter()
    render_capture(folder, cfg)
    took = time.perf_counter() - t
    if took > 5:
        print(f"  rendered {folder.name} in {took:.0f} s", file=sys.stderr)
    if row.hints:
        write_hints(folder, args.seed)
    return folder


def write_hints(folder: Path, seed: int) -> None:
    """``[spheres] circles`` and ``kinds`` in the capture's ffls.toml from truth.json, each
    circle's centre moved up to 2 px and its radius up to 1 px (seeded), as a user's clicks
    are; written again on every run (a cached render keeps its manifest otherwise)."""
    from ffls.lights.silhouette import outline_circle

    truth = json.loads((folder / "truth.json").read_text())
    K = np.asarray(truth["K"], dtype=float)
    rng = np.random.default_rng(1000 + seed)
    circles, kinds = [], []
    for sph in truth["spheres"]:
        u, v, r = outline_circle(np.asarray(sph["center_camera"]), float(sph["radius"]), K)
        du, dv = rng.uniform(-2.0, 2.0, 2)
        circles.append(f"[{u + du:.1f}, {v + dv:.1f}, {r + rng.uniform(-1.0, 1.0):.1f}]")
        kinds.append(f'"{sph["kind"]}"')
    path = folder / "ffls.toml"
    lines = [ln for ln in path.read_text().splitlines()
             if ln.split("=")[0].strip() not in ("circles", "kinds", "kind")]
    at = lines.index("[spheres]") + 1
    lines[at:at] = [f"circles = [{', '.join(circles)}]", f"kinds = [{', '.join(kinds)}]"]
    path.write_text("\n".join(lines) + "\n")


def run_lights(folder: Path, jobs: int) -> tuple[dict | None, str, float]:
    """``ffls lights`` on the capture, as a user runs it; (lights.json or None, error, seconds)."""
    out = folder / "bench-lights.json"
    out.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "ffls.cli.main", "lights", str(folder), "-o", str(out),
           "--no-figures", "--no-cache", "--jobs", str(jobs)]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=os.environ.copy())
    took = time.perf_counter() - t
    if proc.returncode != 0 or not out.is_file():
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        return None, lines[-1].strip() if lines else f"exit {proc.returncode}", took
    return json.loads(out.read_text()), "", took


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    p = np.atleast_2d(points) @ K.T
    return p[:, :2] / p[:, 2:3]


def match_spheres(est: list[dict], truth: dict) -> tuple[int, int, list[str]]:
    """(decoys kept, true spheres missed, kinds of the decoys kept).

    An estimated sphere is matched to the nearest true sphere or decoy in the image (projected
    centres); it counts when within that object's image radius."""
    K = np.array(truth["K"])
    objs = [("sphere", np.array(s["center_camera"]), s["radius"]) for s in truth["spheres"]]
    objs += [(d["kind"], np.array(d["center_camera"]), d["radius"]) for d in truth["decoys"]]
    centres = _project(np.array([o[1] for o in objs]), K)
    radii = np.array([K[0, 0] * r / np.linalg.norm(c) for _, c, r in objs])
    hit = np.zeros(len(objs), dtype=bool)
    kept: list[str] = []
    for s in est:
        uv = _project(np.array(s["center"]), K)[0]
        d = np.linalg.norm(centres - uv, axis=1) / radii
        k = int(np.argmin(d))
        if d[k] < 1.0:
            hit[k] = True
            if objs[k][0] != "sphere":
                kept.append(objs[k][0])
        else:
            kept.append("elsewhere")
    # A sphere the object or a decoy hides from the camera is not the detector's miss.
    seen = np.array([(s.get("visible_fraction") or 1.0) >= 0.9 for s in truth["spheres"]])
    missed = int(np.sum(~hit[:len(truth["spheres"])] & seen))
    return len(kept), missed, kept


def score(row: Row, folder: Path, jobs: int) -> dict[str, Any]:
    truth = json.loads((folder / "truth.json").read_text())
    lights, error, took = run_lights(folder, jobs)
    r: dict[str, Any] = {"row": row, "photos": len(truth["lights"]), "seconds": took,
                         "error": error, "spheres_true": len(truth["spheres"])}
    if lights is None:
        return r
    by_image = {t["image"]: t for t in truth["lights"]}
    errs, ratios, rejected, rejected_shadowed = [], [], 0, 0
    for e in lights["lights"]:
        t = by_image[e["image"]]
        if e.get("status") != "ok":
            rejected += 1
            frac = [f for f in (t.get("sphere_shadowed_fraction") or []) if f is not None]
            rejected_shadowed += bool(frac and max(frac) > SHADOWED)
            continue
        d = np.asarray(e["direction_camera"], dtype=float)
        g = np.asarray(t["direction_camera"], dtype=float)
        errs.append(float(np.degrees(np.arccos(np.clip(d @ g / np.linalg.norm(d), -1, 1)))))
        if e.get("irradiance") is not None:
            ratios.append(float(e["irradiance"]) / float(t["irradiance"]))
    est_z = np.asarray(lights["stage"]["axes"], dtype=float)[2]
    true_z = np.asarray(truth["stage"]["axes"], dtype=float)[2]
    tilt = float(np.degrees(np.arccos(np.clip(est_z @ true_z, -1.0, 1.0))))
    kept, missed, kinds = match_spheres(lights.get("spheres", []), truth)
    ratios = np.array(ratios)
    r.update(errors=np.array(errs), tilt=tilt, rejected=rejected,
             rejected_shadowed=rejected_shadowed, kept=kept, kept_kinds=kinds, missed=missed,
             spheres_found=len(lights.get("spheres", [])), depths=depth_errors(lights, truth),
             candidates=len(lights.get("candidates", []) or []),
             spread=float(ratios.std() / ratios.mean()) if len(ratios) > 1 else None)
    return r


def depth_errors(lights: dict, truth: dict
                 ) -> list[tuple[float, float | None, float, float | None]]:
    """Per estimated sphere: (image radius px, silhouette depth error mm, calibrated depth
    error mm, all-photos silhouette depth error mm or None), depths as distances from the
    camera against the nearest true sphere's.

    A diagnostic of the stage tilt: on issue stage A (camera 28° up, a front and a back pair of
    spheres 0.45 m apart) the plane tilts by ~0.06° for each millimetre by which the front
    pair's depth errors differ from the back pair's."""
    true_c = np.array([t["center_camera"] for t in truth["spheres"]], dtype=float)
    out = []
    for s in lights.get("spheres", []):
        c = np.asarray(s["center"], dtype=float)
        z_true = float(np.linalg.norm(true_c[np.argmin(np.linalg.norm(true_c - c, axis=1))]))
        sil = s.get("silhouette_center")
        dz_sil = None if sil is None else 1e3 * (float(np.linalg.norm(sil)) - z_true)
        limb = s.get("limb_depth")
        dz_limb = None if not limb else 1e3 * (float(limb[0]) - z_true)
        out.append((float(s["circle_px"][2]), dz_sil, 1e3 * (float(np.linalg.norm(c)) - z_true),
                    dz_limb))
    return out


def print_depths(results: list[dict[str, Any]]) -> None:
    print("\nDepth errors of the sphere centres (mm, + = too far): silhouette (eq. 1) → "
          "calibrated (shading) / all photos' silhouettes (`ffls.lights.limb`)")
    for r in results:
        if not r.get("depths"):
            continue
        cells = [f"{rad:.1f} px: " + ("—" if sil is None else f"{sil:+.1f}") + f" → {cal:+.1f}"
                 + ("" if limb is None else f" / {limb:+.1f}")
                 for rad, sil, cal, limb in r["depths"]]
        print(f"  {r['row'].name[:60]:<60}  " + " | ".join(cells))


def verdict(r: dict[str, Any]) -> tuple[bool, list[str]]:
    """Whether the row meets its targets, and which it misses."""
    row: Row = r["row"]
    if r["error"]:
        return False, ["ffls lights failed"]
    fails = []
    errs = r["errors"]
    if not len(errs):
        fails.append("no photo accepted")
    elif errs.max() > row.target:
        fails.append(f"max > {row.target:g}°")
    if r["spread"] is not None and r["spread"] > E_SPREAD_TARGET:
        fails.append("E spread > 3 %")
    if r["kept"]:
        fails.append("decoy kept")
    if r["missed"]:
        fails.append("sphere missed")
    if r["spheres_true"] >= 3 and r["tilt"] > TILT_TARGET:
        fails.append(f"tilt > {TILT_TARGET:g}°")
    return not fails, fails


def print_table(results: list[dict[str, Any]]) -> None:
    head = (f"{'stage':<66}{'max':>7}{'median':>8}{'target':>8}{'tilt':>9}{'rej':>8}"
            f"{'decoys':>8}{'missed':>7}{'E spread':>9}{'s':>5}  verdict")
    print(head)
    print("-" * len(head))
    for r in results:
        row: Row = r["row"]
        if r["error"]:
            print(f"{row.name:<66}{'':>7}{'':>8}{row.target:>8.2f}  ffls lights failed: "
                  f"{r['error'][:120]}")
            continue
        errs = r["errors"]
        mx = f"{errs.max():7.3f}" if len(errs) else f"{'—':>7}"
        md = f"{np.median(errs):8.3f}" if len(errs) else f"{'—':>8}"
        tilt = f"{r['tilt']:9.3f}" if r["spheres_true"] >= 3 else f"({r['tilt']:5.1f})"
        rej = f"{r['rejected']}/{r['photos']}"
        spread = f"{100 * r['spread']:8.2f}%" if r["spread"] is not None else f"{'—':>9}"
        ok, fails = verdict(r)
        print(f"{row.name:<66}{mx}{md}{row.target:>8.2f}{tilt:>9}{rej:>8}{r['kept']:>8}"
              f"{r['missed']:>7}{spread}{r['seconds']:5.0f}  "
              f"{'PASS' if ok else 'FAIL: ' + ', '.join(fails)}")


def report(results: list[dict[str, Any]], args: argparse.Namespace) -> None:
    """The table of one seed's rows, its notes, and ``--json``."""
    print("\nErrors of direction_camera (degrees) over the accepted photos; tilt = stage normal "
          "(in parentheses: < 3 spheres, not a target); rej = rejected photos; decoys = decoys "
          "kept as spheres; missed = real spheres not found")
    print_table(results)
    if args.depths:
        print_depths(results)
    notes = []
    for r in results:
        if r.get("kept_kinds"):
            notes.append(f"  {r['row'].name}: kept {', '.join(r['kept_kinds'])} "
                         f"({r['spheres_found']} spheres found, {r['spheres_true']} real)")
        if r.get("rejected"):
            notes.append(f"  {r['row'].name}: {r['rejected_shadowed']} of {r['rejected']} "
                         "rejected photos have a shadowed sphere in the truth")
    if notes:
        print("\n" + "\n".join(notes))
    passed = sum(verdict(r)[0] for r in results)
    print(f"\n{passed} of {len(results)} stages meet every target")
    if args.json:
        path = args.json if not args.seed else args.json.with_suffix(f".s{args.seed}.json")
        path.write_text(json.dumps([{
            "stage": r["row"].name, "target": r["row"].target, "error": r["error"],
            "max": float(r["errors"].max()) if len(r.get("errors", [])) else None,
            "median": float(np.median(r["errors"])) if len(r.get("errors", [])) else None,
            "tilt": r.get("tilt"), "rejected": r.get("rejected"), "kept": r.get("kept"),
            "missed": r.get("missed"), "spread": r.get("spread"), "seconds": r["seconds"],
        } for r in results], indent=1))


def print_seeds(rows: list[Row], by_seed: dict[int, list[dict[str, Any]]]) -> None:
    """Each row's stage tilt and largest direction error for every seed, and how many of the
    seeds meet all of the row's targets."""
    seeds = list(by_seed)
    print("\nAcross seeds: stage tilt (degrees; — fewer than 3 spheres) and the largest error "
          "per seed; pass = seeds meeting every target")
    head = f"{'stage':<66}" + "".join(f"{'tilt s' + str(k):>10}" for k in seeds)
    head += f"{'worst max':>11}{'pass':>7}"
    print(head)
    print("-" * len(head))
    for i, row in enumerate(rows):
        cells, worst, passed = "", 0.0, 0
        for k in seeds:
            r = by_seed[k][i]
            tilt = r.get("tilt")
            cells += (f"{tilt:>10.3f}" if tilt is not None and r.get("spheres_true", 0) >= 3
                      else f"{'—':>10}")
            if len(r.get("errors", [])):
                worst = max(worst, float(np.max(r["errors"])))
            passed += int(verdict(r)[0])
        print(f"{row.name:<66}{cells}{worst:>11.3f}{passed:>4}/{len(seeds)}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True,
                    help="folder where the virtual captures are rendered and cached")
    ap.add_argument("--width", type=int, default=400)
    ap.add_argument("--height", type=int, default=300)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--photos", type=int, default=16, help="photos per stage (default: 16)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=1,
                    help="run every row with this many seeds from --seed on (other light "
                         "positions and path-tracing noise), and print the stage tilt of each")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", nargs="*", default=None, metavar="TEXT",
                    help="run only the rows whose name contains one of the TEXTs")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--depths", action="store_true",
                    help="also print each sphere's depth error: silhouette, calibrated and all "
                         "photos' silhouettes (a diagnostic of the stage tilt)")
    ap.add_argument("--direct-only", action="store_true",
                    help="a diagnostic, not the grid: render the rows without interreflections "
                         "(the light the sphere model lacks but for the floor's bounce)")
    args = ap.parse_args(argv)
    rows = [r for r in ROWS if not args.only or any(s in r.name for s in args.only)]
    if args.direct_only:
        rows = [replace(r, name=f"{r.name} (direct only)", direct_only=True) for r in rows]
    seeds = list(range(args.seed, args.seed + max(1, args.seeds)))
    print(f"Generalisation: {len(rows)} stages, {args.photos} photos each, "
          f"{args.width}×{args.height} px, {args.spp} spp, seed{'s' if len(seeds) > 1 else ''} "
          f"{', '.join(map(str, seeds))}", file=sys.stderr)
    by_seed = {}
    for seed in seeds:
        run_args = argparse.Namespace(**{**vars(args), "seed": seed})
        results = []
        for row in rows:
            folder = render(row, run_args)
            results.append(score(row, folder, args.jobs))
            r = results[-1]
            print(f"  {row.name} (seed {seed}): {r['error'] or 'done'} ({r['seconds']:.0f} s)",
                  file=sys.stderr)
        by_seed[seed] = results
        if len(seeds) > 1:
            print(f"\n=== seed {seed}")
        report(results, run_args)
    if len(seeds) > 1:
        print_seeds(rows, by_seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
