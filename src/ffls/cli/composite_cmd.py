"""``ffls composite OBJECT_CAPTURE --surface SURFACE_CAPTURE --background BG --envmap MAP -o OUT``:
the captured object put into another scene by differential rendering (paper section 7)."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from ffls.cli import common

EXAMPLE = ("ffls composite out/stage --surface out/surface --background out/stage/target/room/"
           "background.exr --envmap out/stage/target/room/envmap.exr -o room.exr")


def register(sub: argparse._SubParsersAction) -> None:
    p = common.add_subcommand(
        sub, "composite", help="put the captured object into another scene (differential "
                               "rendering)", example=EXAMPLE,
        description=(
            "Relight the object capture and the surface-only capture (same camera, same stage) "
            "under the light map seen from the object's place in a target scene, and add them "
            "into the target's background image by differential rendering (Debevec 1998): "
            "inside the object's matte the relit object, outside it background + (object − "
            "surface), so the object's shadow and bounced light land on the background. The "
            "matte comes from the two captures' photos unless --matte is given. Writes OUT "
            "(linear .exr), a display .png and a .json record (what it was made from, read "
            "by ffls report --composite) beside it."),
    )
    p.add_argument("capture", metavar="OBJECT_CAPTURE", help="capture of the object on the "
                   "surface (folder with ffls.toml)")
    p.add_argument("--surface", required=True, metavar="SURFACE_CAPTURE",
                   help="capture of the same surface without the object (same camera)")
    p.add_argument("--background", required=True, metavar="BG",
                   help="the target scene from the capture's camera, linear (.exr/.hdr/.pfm, "
                        "or 8/16-bit with --response)")
    p.add_argument("--envmap", required=True, metavar="MAP",
                   help="light map at the object's place in the target scene, in the object "
                        "capture's stage frame (any layout ffls relight reads)")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="output .exr (a display .png is written beside it)")
    p.add_argument("--lights", default=None, metavar="FILE",
                   help="the object capture's lights (default: OBJECT_CAPTURE/lights.json)")
    p.add_argument("--surface-lights", default=None, metavar="FILE",
                   help="the surface capture's lights (default: SURFACE_CAPTURE/lights.json)")
    p.add_argument("--matte", default=None, metavar="FILE",
                   help="the object's matte (white = object), instead of the automatic one")
    p.add_argument("--local-mask", default=None, metavar="FILE",
                   help="where the background shows the surface itself (white): the "
                        "object − surface difference is applied only there (default: "
                        "everywhere outside the matte)")
    p.add_argument("--mask-spheres", action="store_true",
                   help="leave the calibration spheres (their circles in the object capture's "
                        "lights.json, grown by 3 px) out of the difference: they are in the "
                        "captures, not in the target scene")
    p.add_argument("--save-matte", default=None, metavar="FILE",
                   help="also write the matte used (.exr or .png)")
    p.add_argument("--response", default="auto", metavar="RESPONSE",
                   help="how an 8/16-bit background maps to linear: linear, srgb, or a "
                        "response file, as ffls.toml's response (default: auto)")
    p.add_argument("--filter", choices=("voronoi", "linear"), default="voronoi",
                   help="how the map is shared among the photos (as ffls relight) "
                        "(default: voronoi)")
    p.add_argument("--hard-light", choices=("off", "carve"), default="off",
                   help="carve: a small bright source of the map (a sun smaller than one "
                        "capture cell) is split off and its cast shadow on the table placed "
                        "by shadow carving between the captured directions "
                        "(ffls.composite.hardlight) (default: off)")
    p.add_argument("--no-cache", action="store_true",
                   help="build the reflectance fields in memory, without the captures' cache")
    common.add_map_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ffls.relight.field import interrupts_as_keyboard

    with interrupts_as_keyboard():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from ffls.capture.manifest import load_capture
    from ffls.composite.pipeline import composite_captures
    from ffls.display import auto_exposure_ev
    from ffls.errors import UsageError
    from ffls.relight.envmap import load_envmap
    from ffls.relight.output import write_image

    out = Path(args.output)
    if out.suffix.lower() != ".exr":
        raise UsageError(f"-o must be an .exr file (a .png is written beside it), got "
                         f"'{out.suffix or out.name}'", out)
    if args.save_matte and Path(args.save_matte).suffix.lower() not in (".exr", ".png"):
        raise UsageError("--save-matte must be an .exr or .png file", args.save_matte)
    obj = load_capture(args.capture)
    surf = load_capture(args.surface)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = load_envmap(args.envmap, args.layout, args.rotate, args.exposure)
        res = composite_captures(
            obj, surf, args.background, env, object_lights=args.lights,
            surface_lights=args.surface_lights, matte=args.matte, local_mask=args.local_mask,
            response=args.response, domain="full" if args.full_sphere else "upper",
            use_irradiance=not args.no_irradiance, method=args.filter,
            cache=not args.no_cache, jobs=common.jobs(args), mask_spheres=args.mask_spheres,
            progress=common.progress(args, "field"), hard_light=args.hard_light)
    for w in caught:
        common.warn(args, str(w.message))
    write_image(out, res.image)
    png = out.with_suffix(".png")
    write_image(png, res.image, exposure_ev=auto_exposure_ev(res.image))
    if args.save_matte:
        import numpy as np

        m = np.repeat(res.matte[..., None], 3, axis=-1)
        if args.save_matte.lower().endswith(".png"):
            from ffls.imaging.codec import write_png

            write_png(args.save_matte, np.round(m * 255).astype(np.uint8))
        else:
            write_image(args.save_matte, m)
    from ffls.files import write_json_atomic
    from ffls.report.composite import record_dict, synth_truth_beside

    truth = synth_truth_beside(args.background)
    matte = args.matte or args.save_matte
    write_json_atomic(out.with_suffix(".json"), record_dict(
        str(obj.root), str(surf.root), str(Path(args.background).resolve()),
        str(args.envmap if str(args.envmap).startswith("procedural:")
            else Path(args.envmap).resolve()),
        None if truth is None else str(truth.resolve()),
        None if matte is None else str(Path(matte).resolve())))
    common.say(args, f"ffls composite: wrote {out}, {png.name} and "
                     f"{out.with_suffix('.json').name}")
    return 0
