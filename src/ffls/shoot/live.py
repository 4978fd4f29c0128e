"""Live coverage while shooting: each new photo's light direction at once, and where to hold the
light next (the centre of the largest empty cap of the hemisphere, `ffls.lights.coverage`).

The paper's section 4 warns that a free-moving light leaves parts of the hemisphere
under-sampled; `LiveCoverage` tells the photographer while there is still time to fill them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ffls.errors import CaptureError, ManifestError

# Photos the live sphere calibration reads (of those so far, evenly spread): 12 keeps the pause
# at a re-detection under ~10 s at 320×240 (`ffls lights` reads 24 once, at the end).
LIVE_CALIBRATION_PHOTOS = 12


# Fewer photos than this are not calibrated: from 3 the fit can move a centre enough to cost 5°.
LIVE_CALIBRATION_MIN = 8


@dataclass
class CoverageUpdate:
    """What the photographer is told after a photo.

    Attributes
    ----------
    photo : str — the photo, relative to the capture.
    status : str — ``"ok"``, ``"rejected"``, ``"waiting"`` (spheres not known yet) or ``"off"``
        (no usable manifest).
    message : str — one line for the terminal.
    accepted, rejected : int — photos so far.
    gap_center : (3,) float or None — centre of the largest empty cap, stage frame.
    gap_deg : float or None — its angular radius, degrees.
    azimuth_deg, elevation_deg : float or None — where to hold the light next: azimuth from the
        camera's side of the object (0°), positive towards the camera's right; elevation above
        the stage plane.
    uncovered : float or None — share of the hemisphere farther than 15° from every light.
    """

    photo: str
    status: str
    message: str
    accepted: int = 0
    rejected: int = 0
    gap_center: np.ndarray | None = None
    gap_deg: float | None = None
    azimuth_deg: float | None = None
    elevation_deg: float | None = None
    uncovered: float | None = None
    direction: np.ndarray | None = field(default=None, repr=False)


def where_next(directions_stage: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """The centre of the largest empty cap and where that is for the photographer.

    Returns
    -------
    (center (3,) stage frame, cap radius in degrees, azimuth in degrees in (−180, 180] from the
    camera's side towards the camera's right, elevation in degrees above the stage plane).
    """
    from ffls.conventions import angles_from_direction
    from ffls.lights.coverage import largest_empty_cap

    center, angle = largest_empty_cap(directions_stage, domain="upper")
    theta, phi = angles_from_direction(center)
    return center, float(angle), float(phi), float(90.0 - theta)


def describe_direction(azimuth_deg: float, elevation_deg: float) -> str:
    """Words for a light position: ``"azimuth +40° (camera's right), elevation 30°"``."""
    a = (azimuth_deg + 180.0) % 360.0 - 180.0
    if abs(a) < 15:
        side = "beside the camera"
    elif abs(a) > 165:
        side = "behind the object, facing the camera"
    elif a > 0:
        side = "camera's right" if a < 105 else "camera's right, behind the object"
    else:
        side = "camera's left" if a > -105 else "camera's left, behind the object"
    return f"azimuth {a:+.0f}° ({side}), elevation {elevation_deg:.0f}°"


class LiveCoverage:
    """Light directions and coverage, refreshed photo by photo during a shoot.

    Parameters
    ----------
    root : the capture folder (its ``ffls.toml`` must load, with the sphere radius).
    spheres_after : photos needed before the spheres are detected (default: 3 with
        ``[spheres] circles`` hints, 8 without); they are detected again at 2×, 4× … that
        number (up to 48), as the brighter percentile image improves the silhouettes.
    write_files : refresh ``lights.json`` and ``lights.png`` in the capture after each photo.
    gap_done_deg : when the largest empty cap is narrower than this, coverage is complete.
    """

    def __init__(self, root: str | os.PathLike[str], spheres_after: int | None = None,
                 write_files: bool = True, gap_done_deg: float = 12.0) -> None:
        self.root = Path(root)
        self.spheres_after = spheres_after
        self.write_files = write_files
        self.gap_done_deg = gap_done_deg
        self.spheres: Any = None
        self.capture: Any = None
        self.entries: dict[str, Any] = {}
        self._detected_at = 0
        self._next_detection = 0
        self._problem: str | None = None

    # -- helpers --------------------------------------------------------------------------

    def _load(self) -> Any:
        from ffls.capture.manifest import load_capture

        try:
            self.capture = load_capture(self.root)
            self._problem = None
        except ManifestError as exc:
            self.capture = None
            self._problem = str(exc)
        return self.capture

    def _threshold(self) -> int:
        if self.spheres_after is not None:
            return max(1, self.spheres_after)
        return 3 if self.capture is not None and self.capture.spheres.circles else 8

    def _detect(self) -> bool:
        from ffls.lights.driver import params_for_capture, prepare_spheres
        from ffls.lights.model import fit_pixels

        cap = self.capture
        n = len(cap.images)
        params = params_for_capture(cap, calibration_photos=LIVE_CALIBRATION_PHOTOS,
                                    calibrate=n >= LIVE_CALIBRATION_MIN)
        try:
            # Detected, then calibrated from the shading of the photos so far as `ffls lights`
            # does: on a 20-photo 320×240 JPEG shoot the live directions' median error falls
            # from 0.77° to 0.28° (max 1.43° → 0.49°); without calibration the silhouettes
            # alone leave each centre a few millimetres off.
            self.spheres = prepare_spheres(cap, params, use_cache=False)
        except (CaptureError, ValueError) as exc:
            self._problem = f"spheres not found yet ({getattr(exc, 'problem', exc)})"
            self._next_detection = n + max(2, n // 2)
            return False
        self._params = params
        self._pixels = fit_pixels(self.spheres, self._params)
        self._detected_at = n
        self._next_detection = min(2 * n, 48) if n < 48 else 10**9
        self.entries.clear()  # every photo again, with the new spheres
        return True

    def _estimate(self, path: Path) -> Any:
        from ffls.lights.driver import estimate_photo_light

        return estimate_photo_light(path, self.capture, self.spheres, self._params,
                                    self._pixels)

    def lights_data(self) -> Any:
        """The `ffls.lights.lightsfile.LightsData` of the photos so far (capture order)."""
        from ffls.lights.lightsfile import LightsData, SphereRecord

        order = [self.capture.relative_name(p) for p in self.capture.images]
        entries = [self.entries[n] for n in order if n in self.entries]
        records = [SphereRecord(s.center, s.radius, s.edge_residual_px,
                                {"circle_px": [float(x) for x in s.circle_px]})
                   for s in self.spheres.spheres]
        return LightsData(stage=self.spheres.stage, entries=entries, spheres=records,
                          extra={"live": True})

    def _write(self) -> None:
        """Refresh ``lights.json`` and ``lights.png`` (the picture `ffls lights` draws)."""
        from ffls.lights.figures import draw_lights_disc
        from ffls.lights.lightsfile import write_lights_json

        data = self.lights_data()
        coverage = draw_lights_disc(data, self.root / "lights.png",
                                    title=f"{len(data.entries)} photos so far (live)")
        data.extra["coverage"] = {
            "largest_empty_cap_deg": coverage["largest_empty_cap_deg"],
            "largest_empty_cap_center": coverage["largest_empty_cap_center"],
            "uncovered_fraction_15deg": coverage["uncovered_fraction"],
        }
        write_lights_json(self.root / "lights.json", data)

    # -- the one public step ----------------------------------------------------------------

    def add(self, photo: str | os.PathLike[str]) -> CoverageUpdate:
        """Estimate the light of a new photo and refresh the coverage.

        Never raises for a bad photo or a capture that is not ready: the update says why.
        """
        from ffls.lights.coverage import uncovered_fraction

        path = Path(photo)
        cap = self._load()
        name = path.name if cap is None else cap.relative_name(path)
        if cap is None:
            return CoverageUpdate(name, "off", f"live coverage off: {self._problem}")
        n = len(cap.images)
        if self.spheres is None or n >= self._next_detection:
            if n < self._threshold() and self.spheres is None:
                return CoverageUpdate(name, "waiting", f"{n} photo(s); the spheres are found "
                                      f"after {self._threshold()}")
            if not self._detect() and self.spheres is None:
                return CoverageUpdate(name, "waiting", self._problem or "waiting")
        for p in cap.images:  # this photo, and any that came before the spheres were known
            key = cap.relative_name(p)
            if key not in self.entries:
                self.entries[key] = self._estimate(p)
        entry = self.entries.get(name) or self._estimate(path)
        self.entries[name] = entry
        data = self.lights_data()
        dirs = np.array([e.direction for e in data.entries if e.ok], dtype=np.float64)
        accepted = len(dirs)
        rejected = len(data.entries) - accepted
        if accepted == 0:
            if self.write_files:
                self._write()
            return CoverageUpdate(name, entry.status, f"{name}: {entry.reason}; no usable "
                                  "light yet", 0, rejected)
        center, gap, az, el = where_next(dirs)
        unc = uncovered_fraction(dirs, 15.0)
        if self.write_files:
            self._write()
        if entry.ok:
            from ffls.conventions import angles_from_direction

            theta, phi = angles_from_direction(entry.direction)
            head = f"{name}: light at {describe_direction(float(phi), 90.0 - float(theta))}"
        else:
            head = f"{name}: rejected ({entry.reason})"
        if gap < self.gap_done_deg:
            tail = f"coverage complete: no gap wider than {gap:.0f}°"
        else:
            tail = (f"next: {describe_direction(az, el)} — largest gap {gap:.0f}°, "
                    f"{100 * unc:.0f}% of the hemisphere > 15° from any light")
        return CoverageUpdate(name, entry.status, f"{head}; {tail}", accepted, rejected, center,
                              gap, az, el, unc, entry.direction)
