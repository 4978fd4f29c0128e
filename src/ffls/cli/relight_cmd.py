"""``ffls relight CAPTURE --envmap FILE -o OUT``: the object under an environment map."""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

from ffls.cli import common

EXAMPLE = ("ffls relight out/stage --envmap ../shared/data/envmaps/probes/uffizi.hdr "
           "-o uffizi.exr --figures figs/")
LDR = (".png", ".jpg", ".jpeg")
FILTERS = ("voronoi", "linear", "idw", "rbf", "ptm", "hsh", "kriging", "robust-ptm",
           "robust-hsh")
DEFAULT_DIRECTION = "kriging"
# Filters that give one light's image but no weights for a whole map.
DIRECTION_ONLY = ("kriging", "robust-ptm", "robust-hsh")
IMAGE_SUFFIXES = (".exr", ".hdr", ".pic", ".pfm", *LDR)


def register(sub: argparse._SubParsersAction) -> None:
    from ffls.display import TONEMAPS

    p = common.add_subcommand(
        sub, "relight", help="relight the captured object with environment maps",
        example=EXAMPLE,
        description=(
            "Relight a capture (paper section 6): each photo's weight is the map integrated "
            "over its light direction's angular Voronoi cell on the sphere (exact texel solid "
            "angles), divided by the photo's irradiance from lights.json; the photos are "
            "summed in linear radiance. .exr/.hdr/.pfm outputs are absolute (no "
            "normalisation); .png/.jpg get exposure, tone mapping and sRGB."),
    )
    p.add_argument("capture", metavar="CAPTURE",
                   help="capture folder (with ffls.toml, or photos and an .lp file)")
    p.add_argument("--envmap", action="append", default=None, metavar="FILE",
                   help="light map: a file (lat-long .hdr/.exr/.pfm, angular probe, mirror "
                        "ball, cube cross), a folder of six faces px nx py ny pz nz, or "
                        "procedural:NAME; repeat for several maps (then -o is a folder)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output file (.exr, .hdr, .pfm, .png, .jpg; .mp4/.gif with "
                        "--turntable), or a folder when several maps are given")
    p.add_argument("--lights", default=None, metavar="FILE",
                   help="lights.json or .lp to use (default: CAPTURE/lights.json, or the "
                        "manifest's [lights] file); an .lp makes a folder without ffls.toml a "
                        "capture (RTI stage frame: stage = (-y, x, z) of the .lp vector)")
    p.add_argument("--lp-intensity", action="store_true",
                   help="keep the .lp vectors' lengths as each photo's relative intensity")
    p.add_argument("--estimate-intensity", action="store_true",
                   help="with --direction: estimate each photo's relative intensity from the "
                        "photos (a hand-held lamp's light intensity correction) when the "
                        "lights file gives none")
    p.add_argument("--direction", action="append", default=None, metavar="X,Y,Z",
                   help="render under one distant light of unit irradiance from this "
                        "stage-frame direction instead of a map (x towards the camera / image-"
                        "down, z up; write --direction=-1,0,1 when X is negative); repeat for "
                        "several (then -o is a folder)")
    p.add_argument("--light-size", type=float, default=0.0, metavar="DEG",
                   help="with --direction: a disc light of constant radiance of this angular "
                        "radius (default: 0, a point light)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="keep caches here instead of CAPTURE/.ffls-cache (read-only captures)")
    p.add_argument("--filter", choices=FILTERS, default=None,
                   help="how light is shared among the photos: voronoi (the paper: every "
                        "direction to its nearest photo's cell), linear (between the three "
                        "photos around each direction, by spherical barycentric coordinates), "
                        "idw (inverse-distance blend of the 6 nearest), rbf (Gaussian radial "
                        "basis), ptm or hsh (least-squares polynomial texture map / order-3 "
                        "hemispherical harmonics fitted to all photos) — all linear in the "
                        "photos; with --direction also kriging (ordinary kriging on the sphere "
                        "of light directions, variogram = angle) and robust-ptm / robust-hsh "
                        "(per-pixel fits "
                        "that ignore shadows and highlights) (default: voronoi for maps, "
                        f"{DEFAULT_DIRECTION} for --direction, the best measured; "
                        "docs/benchmarks.md)")
    p.add_argument("--tonemap", choices=TONEMAPS, default="none",
                   help="tone mapping of .png/.jpg/.mp4 outputs (default: none)")
    p.add_argument("--auto-exposure", action="store_true",
                   help="for .png/.jpg/.mp4 outputs, pick the display exposure that puts the "
                        "99th-percentile luminance of the lit pixels at 0.8 (the .exr stays "
                        "absolute)")
    p.add_argument("--half", action="store_true", help="write .exr as half floats")
    p.add_argument("--format", choices=("exr", "hdr", "pfm", "png", "jpg"), default="exr",
                   help="file type of each output when -o is a folder (default: exr)")
    p.add_argument("--turntable", type=int, default=None, metavar="N",
                   help="turn the map through 360° in N steps and write an animation "
                        "(-o .mp4 or .gif)")
    p.add_argument("--fps", type=float, default=12.0, help="turntable frame rate (default: 12)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="write the paper's figures 6–8 for each map (hemisphere disc, Voronoi "
                        "cells with light directions, resampled light map) into DIR")
    p.add_argument("--field-dtype", choices=("auto", "float32", "float16"), default="auto",
                   help="reflectance-field cache type (default: float32 when it fits in "
                        "memory)")
    p.add_argument("--no-cache", action="store_true",
                   help="build the reflectance field in memory, without the capture's cache")
    common.add_map_options(p)
    p.set_defaults(func=run)


def _outputs(args: argparse.Namespace, envs, stems: list[str] | None = None) -> list[Path]:
    from ffls.errors import UsageError

    out = Path(args.output)
    count = len(envs) if stems is None else len(stems)
    if count == 1 and not (out.is_dir() or args.output.endswith(("/", "\\"))):
        return [out]
    if out.suffix and not out.is_dir():
        raise UsageError(f"with {count} maps or directions -o must be a folder, got a file "
                         "name", out)
    names: list[str] = []
    for stem in stems or [Path(str(e.source).split(":", 1)[-1]).stem or "map" for e in envs]:
        name, k = stem, 2
        while name in names:
            name, k = f"{stem}-{k}", k + 1
        names.append(name)
    suffix = ".mp4" if args.turntable else f".{args.format}"
    return [out / f"{n}{suffix}" for n in names]


def run(args: argparse.Namespace) -> int:
    from ffls.relight.field import interrupts_as_keyboard

    with interrupts_as_keyboard():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from ffls import display
    from ffls.errors import UsageError
    from ffls.relight import combine as rl
    from ffls.relight import figures as relight_figures
    from ffls.relight import output as relight_output
    from ffls.relight.envmap import load_envmap
    from ffls.relight.field import build_field
    from ffls.rti.lp_capture import capture_lights, open_capture

    if bool(args.envmap) == bool(args.direction):
        raise UsageError("give either --envmap FILE (repeatable) or --direction X,Y,Z")
    if args.light_size and not (args.direction and 0 < args.light_size < 90):
        raise UsageError("--light-size DEG needs --direction and 0 < DEG < 90")
    capture = open_capture(args.capture, args.lights, args.cache)
    lp_lights = capture_lights(capture, args.lights, args.lp_intensity)
    if args.direction:
        return _run_directions(args, capture, lp_lights)
    if args.filter is None:
        args.filter = "voronoi"
    if args.filter in DIRECTION_ONLY:
        why = ("fits every pixel on its own" if args.filter.startswith("robust-")
               else "serves --direction only")
        raise UsageError(f"--filter {args.filter} {why}; maps take "
                         f"{', '.join(f for f in FILTERS if f not in DIRECTION_ONLY)}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        envs = [load_envmap(m, args.layout, args.rotate, args.exposure) for m in args.envmap]
    for w in caught:  # stderr: stdout carries only data
        common.warn(args, str(w.message))
    outputs = _outputs(args, envs)
    for o in outputs:
        if args.turntable and o.suffix.lower() not in (".mp4", ".gif"):
            raise UsageError("--turntable writes an animation: -o must end in .mp4 or .gif", o)
        if not args.turntable and o.suffix.lower() in (".mp4", ".gif"):
            raise UsageError("an .mp4/.gif output needs --turntable N", o)
        if not args.turntable and o.suffix.lower() not in IMAGE_SUFFIXES:
            raise UsageError(f"unsupported output type '{o.suffix}' (use .exr, .hdr, .pfm, "
                             ".png or .jpg)", o)
    lights = rl.load_lights(capture, lp_lights if lp_lights is not None else args.lights)
    with common.stage(args, "reflectance field"):
        field = build_field(capture, dtype=args.field_dtype, cache=not args.no_cache,
                            jobs=common.jobs(args), progress=common.progress(args, "field"))
    domain = "full" if args.full_sphere else "upper"
    use_irr = not args.no_irradiance
    if use_irr and lights.irradiance is None:
        # Once, on stderr (stdout carries only data); relight_capture is told not to repeat it.
        warnings.warn(rl.irradiance_warning(lights), stacklevel=1)
        use_irr = False
    for env, out in zip(envs, outputs, strict=True):
        t_map = time.perf_counter()
        if args.turntable:
            rotations = relight_output.turntable_rotations(args.turntable)
            frames = []
            ev = None
            bar = common.progress(args, "turntable")
            # Batches of frames: each batch is one pass over the field (N × K weights).
            batch = 12
            for b0 in range(0, len(rotations), batch):
                res = rl.relight_capture(capture, lights, env, rotations[b0:b0 + batch], domain,
                                         use_irr, field=field, method=args.filter)
                for img in res.images:
                    if ev is None:
                        ev = display.auto_exposure_ev(img) if args.auto_exposure else 0.0
                    frames.append(display.to_display(img, ev, args.tonemap))
                bar(min(b0 + batch, len(rotations)), len(rotations))
            relight_output.write_animation(out, frames, args.fps)
        else:
            res = rl.relight_capture(capture, lights, env, None, domain, use_irr, field=field,
                                     method=args.filter)
            img = res.images[0]
            ev = display.auto_exposure_ev(img) if (args.auto_exposure and
                                              out.suffix.lower() in LDR) else 0.0
            relight_output.write_image(out, img, exposure_ev=ev, operator=args.tonemap,
                                       half=args.half)
        if args.figures:
            folder = Path(args.figures)
            if len(envs) > 1:
                folder = folder / out.stem
            relight_figures.write_figures(folder, env, lights.directions, domain=domain,
                                          method=args.filter)
        common.detail(args, f"relight {env.source}: {time.perf_counter() - t_map:.2f} s")
        common.say(args, f"ffls relight: wrote {out}")
    return 0


def _run_directions(args: argparse.Namespace, capture, lp_lights) -> int:
    """``--direction``: single lights of unit irradiance (`ffls.rti.single`)."""
    from ffls import display
    from ffls.errors import UsageError
    from ffls.relight import combine as rl
    from ffls.relight import output as relight_output
    from ffls.relight.field import build_field
    from ffls.rti.single import parse_direction, render_directions

    if args.turntable or args.figures:
        raise UsageError("--turntable and --figures go with --envmap, not --direction")
    directions = [parse_direction(t) for t in args.direction]
    stems = ["dir_" + "_".join(f"{c:+.3f}" for c in d) for d in directions]
    outputs = _outputs(args, [], stems)
    for o in outputs:
        if o.suffix.lower() not in IMAGE_SUFFIXES:
            raise UsageError(f"unsupported output type '{o.suffix}' (use .exr, .hdr, .pfm, "
                             ".png or .jpg)", o)
    lights = rl.load_lights(capture, lp_lights if lp_lights is not None else args.lights)
    field = build_field(capture, dtype=args.field_dtype, cache=not args.no_cache,
                        jobs=common.jobs(args), progress=common.progress(args, "field"))
    if args.estimate_intensity and lights.irradiance is None:
        from ffls.rti.bases import field_intensities

        lights.irradiance = field_intensities(field, lights)
    images = render_directions(field, lights, directions, args.filter or DEFAULT_DIRECTION,
                               args.light_size, not args.no_irradiance)
    for img, out in zip(images, outputs, strict=True):
        ev = display.auto_exposure_ev(img) if (args.auto_exposure and out.suffix.lower() in LDR) \
            else 0.0
        relight_output.write_image(out, img, exposure_ev=ev, operator=args.tonemap,
                                   half=args.half)
        common.say(args, f"ffls relight: wrote {out}")
    return 0
