"""``ffls lights CAPTURE``: the light direction of every photo from the diffuse spheres."""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

from ffls.cli import common

EXAMPLE = "ffls lights out/stage --lp out/stage/lights.lp"


def register(sub: argparse._SubParsersAction) -> None:
    p = common.add_subcommand(
        sub, "lights", help="estimate each photo's light direction from the white spheres",
        example=EXAMPLE,
        description=textwrap.fill(
            "Find the spheres (a high percentile over the photos, Hough circles, or the "
            "[spheres] circles hints), fit their centres from the silhouettes (the paper's "
            "eq. 1) and refine them from the shading, then fit each photo's light to all "
            "spheres at once (eq. 2 with pixel footprints, ambient, floor bounce and the "
            "light's distance; figure 5). Writes CAPTURE/lights.json (docs/capture-format.md), "
            "lights.png (the hemisphere of lights and its coverage) and spheres.png (the "
            "spheres outlined and numbered). Photos whose spheres are shadowed, occluded, "
            "saturated or unreadable are kept as rejected with the reason. Per-photo results "
            "are cached: an interrupted run resumes.", width=90),
    )
    p.add_argument("capture", metavar="CAPTURE", help="capture folder (holding ffls.toml)")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="lights file to write (default: CAPTURE/lights.json)")
    p.add_argument("--lp", metavar="FILE",
                   help="also write the RTI light-position file (.lp; camera-aligned frame)")
    p.add_argument("--figures", metavar="DIR",
                   help="folder for lights.png and spheres.png (default: beside the output)")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("--spheres", type=int, metavar="N",
                   help="keep at most the N best detected spheres (default: [spheres] count, "
                        "else all that pass the evidence)")
    p.add_argument("--min-spheres", type=int, metavar="N",
                   help="fewest good spheres for a photo to be kept (default: 2, or 1 with a "
                        "single sphere)")
    p.add_argument("--albedo", type=float, metavar="RHO",
                   help="the spheres' diffuse reflectance, for absolute irradiance (default: "
                        "[spheres] albedo, else 1)")
    p.add_argument("--footprint", default="box4", metavar="NAME",
                   help="pixel footprint model: box4 (4×4 sub-rays), center (one ray, as the "
                        "paper) or gauss<σ>x<n> (default: box4)")
    p.add_argument("--sphere-pixels", type=int, metavar="N", default=1000,
                   help="at most N pixels of each large sphere (64 px radius and more, one ray "
                        "a pixel) in the fits: more costs time and lowers the noise, e.g. "
                        "6000 on a 12-MP shoot of a noisy or soft camera (default: 1000)")
    p.add_argument("--cell-samples", type=int, metavar="N", default=5,
                   help="each of those pixels is read as the mean of N × N image samples over "
                        "its lattice cell, so that the fits see most of the photo; 1 reads the "
                        "pixel alone (default: 5)")
    p.add_argument("--no-jpeg-luma", action="store_true",
                   help="read JPEG photos in colour for the fits, never by their luma alone "
                        "(by default the luma is used when the capture's spheres show it equals "
                        "their luminance; it decodes five times faster; lights.json "
                        "photo_reading says which)")
    p.add_argument("--distant", action="store_true",
                   help="treat every light as distant (no position fit)")
    p.add_argument("--emitter", choices=("lambertian", "isotropic"), default="lambertian",
                   help="a near light's emission: a panel or diffuser aimed at the scene "
                        "(lambertian, the paper's light) or a bare bulb (isotropic) "
                        "(default: lambertian)")
    p.add_argument("--no-bounce", action="store_true", help="no floor-bounce term")
    p.add_argument("--no-ambient", action="store_true", help="no constant (ambient) term")
    p.add_argument("--no-calibrate", action="store_true",
                   help="sphere centres from the silhouettes only (no shading refinement)")
    p.add_argument("--no-cache", action="store_true", help="ignore and do not write caches")
    p.add_argument("--spheres-from", metavar="CAPTURE", default=None,
                   help="use the spheres found (and calibrated) in another capture of the same "
                        "stage and camera, e.g. the object capture for its surface-only "
                        "capture: both lights.json then share one stage frame (ffls composite)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ffls.capture.manifest import load_capture
    from ffls.errors import UsageError
    from ffls.lights.driver import estimate_capture_lights, params_for_capture, prepare_spheres
    from ffls.lights.footprint import footprint_from_name
    from ffls.lights.lightsfile import write_lights_json, write_lp

    try:
        footprint_from_name(args.footprint)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.albedo is not None and not args.albedo > 0:
        raise UsageError("--albedo must be positive")
    if args.sphere_pixels < 100:
        raise UsageError("--sphere-pixels must be at least 100")
    if args.cell_samples < 1:
        raise UsageError("--cell-samples must be at least 1")
    capture = load_capture(args.capture)
    overrides = {
        "footprint": args.footprint, "near": not args.distant, "bounce": not args.no_bounce,
        "ambient": not args.no_ambient, "calibrate": not args.no_calibrate,
        "emitter": args.emitter, "one_ray_pixels": args.sphere_pixels,
        "cell_samples": args.cell_samples, "jpeg_luma": not args.no_jpeg_luma,
    }
    if args.min_spheres is not None:
        overrides["min_spheres"] = args.min_spheres
    if args.albedo is not None:
        overrides["sphere_albedo"] = args.albedo
        overrides["floor_kappa"] = True
    params = params_for_capture(capture, **overrides)
    use_cache = not args.no_cache
    sphere_capture = capture
    if args.spheres_from:
        sphere_capture = load_capture(args.spheres_from)
        if sphere_capture.camera.K.tolist() != capture.camera.K.tolist():
            raise UsageError("--spheres-from: that capture's camera intrinsics differ; the "
                             "spheres can only be shared by captures from the same camera",
                             sphere_capture.manifest_path)
    with common.stage(args, "spheres (detection and calibration)"):
        spheres = prepare_spheres(sphere_capture, params, common.progress(args, "spheres"),
                                  use_cache=use_cache,
                                  count=args.spheres if args.spheres is not None
                                  else sphere_capture.spheres.count, jobs=common.jobs(args))
    with common.stage(args, "light directions"):
        data = estimate_capture_lights(capture, spheres, params, jobs=common.jobs(args),
                                       progress=common.progress(args, "lights"),
                                       use_cache=use_cache)
    out = Path(args.output) if args.output else capture.lights_path
    coverage = None
    if not args.no_figures:
        from ffls.lights.figures import draw_lights_disc, draw_spheres_overview

        fig_dir = Path(args.figures) if args.figures else out.parent
        fig_dir.mkdir(parents=True, exist_ok=True)
        coverage = draw_lights_disc(data, fig_dir / "lights.png",
                                    title=f"{capture.name or capture.root.name}: light "
                                          "directions")
        image = spheres.percentile
        if image is not None:
            draw_spheres_overview(image, spheres, fig_dir / "spheres.png")
    if coverage is None:
        from ffls.lights.coverage import largest_empty_cap, uncovered_fraction

        _, dirs, _ = data.accepted()
        center, cap = largest_empty_cap(dirs)
        coverage = {"largest_empty_cap_deg": cap,
                    "largest_empty_cap_center": [float(x) for x in center],
                    "uncovered_fraction": uncovered_fraction(dirs)}
    data.extra["coverage"] = {
        "largest_empty_cap_deg": coverage["largest_empty_cap_deg"],
        "largest_empty_cap_center": coverage["largest_empty_cap_center"],
        "uncovered_fraction_15deg": coverage["uncovered_fraction"],
    }
    write_lights_json(out, data)
    if args.lp:
        write_lp(args.lp, data)
    ok = sum(e.ok for e in data.entries)
    rejected = [e for e in data.entries if not e.ok]
    edges = ", ".join(f"{s.edge_residual_px:.2f}" for s in spheres.spheres)
    common.say(args, f"{len(spheres.spheres)} spheres (edge residual px: {edges}); "
                     f"{ok} of {len(data.entries)} photos lit, {len(rejected)} rejected; "
                     f"largest empty cap {coverage['largest_empty_cap_deg']:.1f}°, "
                     f"{100 * coverage['uncovered_fraction']:.1f} % of the hemisphere > 15° "
                     f"from any light → {out}")
    for c in spheres.candidates:
        if c.get("reason") and c.get("center_camera") is not None:
            u, v, r = c["circle_px"]
            common.say(args, f"  not a sphere at ({u:.0f}, {v:.0f}) r {r:.0f} px: {c['reason']}")
    for e in rejected[:10]:
        common.say(args, f"  rejected {e.image}: {e.reason}")
    if len(rejected) > 10:
        common.say(args, f"  … and {len(rejected) - 10} more (see {out.name})")
    warning = few_lit_warning(ok, len(data.entries), len(spheres.spheres))
    if warning:
        common.warn(args, warning)
    return 0


def few_lit_warning(lit: int, photos: int, spheres: int) -> str | None:
    """A warning when most photos were rejected, else None.

    Photos rejected one by one are normal (a light behind the object, a blurred frame);
    most of a capture rejected says the spheres are wrong, not the photos: on a glossy capture
    whose spheres were found at their reflections' rings, 23 of 24 photos were rejected and the
    one kept was 8° off.  Each rejection's reason alone does not say so."""
    if photos == 0 or 2 * lit >= photos:
        return None
    return (f"only {lit} of {photos} photos lit: the {spheres} sphere(s) found are likely wrong "
            "(look at spheres.png; [spheres] circles hints in ffls.toml fix them), and the "
            "lights of the photos kept are not to be trusted")
