"""Leave-one-out prediction of RTI photos, and photometric-stereo normals (issue 11).

Each photo is predicted from the others at its own light direction, in linear radiance, and
compared with it: relative RMSE ‖p − I‖ / ‖I‖ over the image (every `--step`-th pixel in both
directions, RGB).  Three figures per method:

* ``scaled`` — after the best single scale per photo (a hand-held light's intensity per photo is
  not known): ‖s p − I‖ / ‖I‖ with s = ⟨p, I⟩ / ⟨p, p⟩;
* ``+intensity, scaled`` — the same, the other photos first divided by their relative
  intensities estimated **from those other photos only** (`ffls.rti.bases.estimate_intensities`,
  jointly with the idw fit, on the 71 others; nothing of the left-out photo is used but its
  ``.lp`` direction and, for the scale, the photo itself);
* ``+intensity, unscaled`` — no best scale: the prediction times the left-out photo's estimated
  intensity, all intensities estimated from all photos, its own included (the RTI tools' light
  intensity correction, what ``--estimate-intensity`` does).

Usage::

    python benchmarks/rti.py                       # both data sets, every method
    python benchmarks/rti.py --only icon --step 2

Data: ``../shared/data/rti_icon_handheld`` and ``../shared/data/diligent_ball`` (the latter made
an RTI capture in a temporary folder by `ffls.rti.diligent`); a missing folder is skipped.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ffls.conventions import angle_between_deg, rti_stage_frame, stage_to_rti
from ffls.imaging.linear import load_radiance
from ffls.lights.lightsfile import read_lights
from ffls.relight.smooth import basis_terms
from ffls.relight.weights import direction_weights
from ffls.rti.bases import estimate_intensities, robust_fit
from ffls.rti.kriging import level_kriging_weights, photo_levels

DATA = Path(os.environ.get("FFLS_SHARED_DATA", Path(__file__).resolve().parents[1] / ".." /
                           "shared" / "data"))
LINEAR = ("voronoi", "linear", "idw", "rbf", "ptm", "hsh", "kriging")
ROBUST = ("robust-ptm", "robust-hsh")
LABEL = {"voronoi": "box (nearest photo)", "linear": "linear (3 photos)",
         "idw": "idw (6 nearest, 1/angle³)", "rbf": "smooth basis (Gaussian RBF 15°)",
         "kriging": "kriging (variogram = angle)", "ptm": "PTM (least squares)",
         "hsh": "HSH order 3 (least squares)",
         "robust-ptm": "PTM, robust per pixel", "robust-hsh": "HSH order 3, robust per pixel"}


def load_capture_arrays(root: Path, lp: Path, response: str, step: int,
                        mask: np.ndarray | None = None):
    """(N, P, 3) float64 radiance of the (sub-sampled, masked) pixels and (N, 3) stage dirs."""
    data = read_lights(lp, stage=rti_stage_frame())
    dirs = np.array([e.direction for e in data.entries])
    images = []
    for e in data.entries:
        img = load_radiance(root / e.image, response).radiance
        sel = img[::step, ::step] if mask is None else img[mask]
        images.append(sel.reshape(-1, 3))
    return np.asarray(images, dtype=np.float64), dirs


def loo_intensities(grey: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N, N) row i: the intensities of the photos other than i estimated without photo i."""
    n = len(dirs)
    out = np.full((n, n), np.nan)
    for i in range(n):
        others = np.r_[0:i, i + 1:n]
        out[i, others] = estimate_intensities(grey[others], dirs[others], "idw")
    return out


def loo_predictions(x: np.ndarray, dirs: np.ndarray, method: str,
                    intensities: np.ndarray | None = None) -> np.ndarray:
    """(N, P, 3) each photo predicted from the others at its direction.

    `intensities`: (N, N) — row i divides the photos other than i (`loo_intensities`), or
    (N,) shared by every i.
    """
    n = len(dirs)
    out = np.empty_like(x)
    for i in range(n):
        others = np.r_[0:i, i + 1:n]
        xo = x[others]
        if intensities is not None:
            s = intensities[i] if intensities.ndim == 2 else intensities
            xo = xo / s[others, None, None]
        if method == "kriging":  # its levels, like everything else, from the others only
            levels = photo_levels(xo.mean(axis=2), dirs[others])
            w = level_kriging_weights(dirs[others], levels, dirs[i:i + 1])[0]
            out[i] = np.tensordot(w, xo, axes=1)
        elif method in LINEAR:
            w = direction_weights(dirs[others], dirs[i:i + 1], method)[0]
            out[i] = np.tensordot(w, xo, axes=1)
        else:
            basis = method.split("-", 1)[1]
            terms = basis_terms(basis, dirs[others])
            q = basis_terms(basis, dirs[i:i + 1])[0]
            for c in range(3):
                out[i, :, c] = q @ robust_fit(terms, xo[:, :, c])
    return out


def rel_errors(pred: np.ndarray, truth: np.ndarray, scale: bool) -> np.ndarray:
    """(N,) relative RMSE per photo, after the best single scale when `scale`."""
    p = pred.reshape(len(pred), -1)
    t = truth.reshape(len(truth), -1)
    s = np.einsum("ip,ip->i", p, t) / np.maximum(np.einsum("ip,ip->i", p, p), 1e-300) \
        if scale else np.ones(len(p))
    return np.linalg.norm(s[:, None] * p - t, axis=1) / np.linalg.norm(t, axis=1)


def table(name: str, x: np.ndarray, dirs: np.ndarray, methods: list[str], scaled: bool) -> None:
    grey = x.mean(axis=2)
    s = estimate_intensities(grey, dirs, "idw")
    s_loo = loo_intensities(grey, dirs) if scaled else None
    print(f"\n{name}: {len(dirs)} photos, {x.shape[1]} pixels; relative intensities "
          f"{s.min():.2f}–{s.max():.2f}")
    if scaled:
        print("| method | scaled | +intensity, scaled | (mean) | unscaled | +intensity, unscaled "
              "| s |")
        print("|---|---|---|---|---|---|---|")
    else:
        print("| method | unscaled (median) | mean | s |")
        print("|---|---|---|---|")
    for m in methods:
        t0 = time.perf_counter()
        if scaled:
            p0 = loo_predictions(x, dirs, m)
            p1 = loo_predictions(x, dirs, m, s_loo)
            p2 = loo_predictions(x, dirs, m, s)
            e1 = rel_errors(p1, x, True)
            cols = [np.median(rel_errors(p0, x, True)), np.median(e1), np.mean(e1),
                    np.median(rel_errors(p0, x, False)),
                    np.median(rel_errors(p2 * s[:, None, None], x, False))]
        else:
            e = rel_errors(loo_predictions(x, dirs, m), x, False)
            cols = [np.median(e), np.mean(e)]
        dt = time.perf_counter() - t0
        print(f"| {LABEL[m]} | " + " | ".join(f"{c:.4f}" for c in cols) + f" | {dt:.0f} |",
              flush=True)


def normals_figure(ball: Path) -> None:
    from ffls.relight.combine import Lights
    from ffls.relight.field import field_from_images
    from ffls.rti.diligent import write_rti_capture
    from ffls.rti.maps import normal_maps

    with tempfile.TemporaryDirectory() as tmp:
        cap = write_rti_capture(ball, Path(tmp) / "ball")
        data = read_lights(cap.lp, stage=rti_stage_frame())
        names = [e.image for e in data.entries]
        imgs = [load_radiance(cap.root / n, "linear").radiance for n in names]
        field = field_from_images(imgs, names)
        lights = Lights(names, np.array([e.direction for e in data.entries]))
        t0 = time.perf_counter()
        maps = normal_maps(field, lights, cap.mask)
        err = angle_between_deg(maps.normals[cap.mask], cap.normals[cap.mask])
        plain = np.linalg.lstsq(stage_to_rti(lights.directions),
                                np.stack([im[cap.mask].mean(-1) for im in imgs]),
                                rcond=None)[0].T
        err_ls = angle_between_deg(plain, cap.normals[cap.mask])
    print(f"\ndiligent_ball normals vs Normal_gt.png ({cap.mask.sum()} mask pixels): robust "
          f"mean {err.mean():.2f}°, median {np.median(err):.2f}° "
          f"({time.perf_counter() - t0:.1f} s); plain least squares mean {err_ls.mean():.2f}°")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=("icon", "ball", "normals"), default=None)
    ap.add_argument("--step", type=int, default=2, help="pixel step of the icon (default: 2)")
    ap.add_argument("--methods", default=",".join(LINEAR + ROBUST))
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    icon = DATA / "rti_icon_handheld"
    ball = DATA / "diligent_ball"
    if args.only in (None, "icon"):
        if icon.is_dir():
            x, dirs = load_capture_arrays(icon, icon / "dirs.lp", "srgb", args.step)
            table("rti_icon_handheld", x, dirs, methods, scaled=True)
        else:
            print(f"skipped: {icon} not found", file=sys.stderr)
    if args.only in (None, "ball"):
        if ball.is_dir():
            from ffls.rti.diligent import write_rti_capture

            with tempfile.TemporaryDirectory() as tmp:
                cap = write_rti_capture(ball, Path(tmp) / "ball")
                x, dirs = load_capture_arrays(cap.root, cap.lp, "linear", 1, cap.mask)
            table("diligent_ball (inside mask.png, intensities known)", x, dirs, methods,
                  scaled=False)
        else:
            print(f"skipped: {ball} not found", file=sys.stderr)
    if args.only in (None, "normals"):
        if ball.is_dir():
            normals_figure(ball)
        else:
            print(f"skipped: {ball} not found", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
