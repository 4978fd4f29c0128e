"""The table the object stands on, as the camera sees it, and sampling images at points.

Outside the object's matte every pixel shows the table, the plane z = −R of the stage frame
(R the spheres' radius: they stand on it).  `table_plane` intersects every pixel's ray with it;
`table_mask` says which pixels show it (not the object, not a calibration sphere).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ffls import conventions as cv


@dataclass
class Plane:
    """The table seen by the camera.

    Attributes
    ----------
    z : float — the table's height in the stage frame (capture units).
    points : (H, W, 3) float64 — the table point seen at each pixel, stage frame (NaN where the
        pixel's ray does not reach the table in front of the camera).
    K : (3, 3) camera matrix; stage : the stage frame; distortion : (5,) or None.
    """

    z: float
    points: NDArray[np.float64]
    K: NDArray[np.float64]
    stage: cv.StageFrame
    distortion: NDArray[np.float64] | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.points.shape[0]), int(self.points.shape[1])

    def points_at(self, pixels: NDArray[np.int64], offset: tuple[float, float] = (0.0, 0.0)
                  ) -> NDArray[np.float64]:
        """(M, 3) table points seen at flat pixel indices `pixels`, shifted by a sub-pixel
        `offset` (du, dv) in pixels (NaN where the ray misses the table)."""
        if offset == (0.0, 0.0):
            return self.points.reshape(-1, 3)[pixels]
        h, w = self.shape
        v, u = np.divmod(np.asarray(pixels, dtype=np.int64), w)
        uv = np.stack([u + offset[0], v + offset[1]], axis=1).astype(np.float64)
        d = self.stage.directions_to_stage(cv.pixels_to_rays(uv, self.K, self.distortion))
        c = self.stage.camera_center_stage
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.z - c[2]) / d[:, 2]
        pts = c[None] + t[:, None] * d
        pts[~(t > 0)] = np.nan
        return pts

    def to_pixels(self, points_stage: ArrayLike) -> NDArray[np.float64]:
        """(..., 3) stage points → (..., 2) image coordinates (u, v) in pixels."""
        p = np.asarray(points_stage, dtype=np.float64)
        cam = self.stage.points_to_camera(p.reshape(-1, 3))
        uv = cv.rays_to_pixels(cam, self.K, self.distortion)
        uv[cam[:, 2] <= 0] = np.nan
        return uv.reshape(p.shape[:-1] + (2,))


def table_plane(K: ArrayLike, stage: cv.StageFrame, size: tuple[int, int], z: float,
                distortion: ArrayLike | None = None) -> Plane:
    """The table plane z = `z` (stage frame) intersected with every pixel's ray.

    Parameters
    ----------
    size : (width, height) in pixels.
    """
    w, h = int(size[0]), int(size[1])
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = cv.pixels_to_rays(np.stack([uu.ravel(), vv.ravel()], axis=1), K, distortion)
    d = stage.directions_to_stage(rays)
    c = stage.camera_center_stage
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z - c[2]) / d[:, 2]
    pts = c[None] + t[:, None] * d
    pts[~(t > 0)] = np.nan
    return Plane(float(z), pts.reshape(h, w, 3), np.asarray(K, float), stage,
                 None if distortion is None else np.asarray(distortion, float))


def sample_nearest(image: NDArray, uv: NDArray, fill: float) -> NDArray:
    """`image` (H, W, ...) at the nearest pixel of (..., 2) coordinates; `fill` off the image."""
    h, w = image.shape[:2]
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v)
    iu = np.where(ok, np.rint(np.where(ok, u, 0)), -1).astype(np.int64)
    iv = np.where(ok, np.rint(np.where(ok, v, 0)), -1).astype(np.int64)
    ok &= (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    out = np.full(u.shape + image.shape[2:], fill, dtype=np.result_type(image, np.float32))
    out[ok] = image[iv[ok], iu[ok]]
    return out


def sample_floor(mask: NDArray[np.bool_], uv: NDArray) -> NDArray[np.bool_]:
    """Whether all four pixels around each (..., 2) point are set in `mask` (H, W): the point
    lies inside the set's pixel centres, not merely nearest to one (False off the image)."""
    h, w = mask.shape
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    iu = np.floor(np.where(ok, u, 0)).astype(np.int64)
    iv = np.floor(np.where(ok, v, 0)).astype(np.int64)
    return ok & mask[iv, iu] & mask[iv, iu + 1] & mask[iv + 1, iu] & mask[iv + 1, iu + 1]


def sample_bilinear(image: NDArray, uv: NDArray, fill: float) -> NDArray:
    """`image` (H, W) or (H, W, C) bilinearly at (..., 2) pixel coordinates; `fill` off it."""
    h, w = image.shape[:2]
    u, v = uv[..., 0], uv[..., 1]
    ok = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u0 = np.clip(np.floor(np.where(ok, u, 0)), 0, max(w - 2, 0)).astype(np.int64)
    v0 = np.clip(np.floor(np.where(ok, v, 0)), 0, max(h - 2, 0)).astype(np.int64)
    fu = np.where(ok, u, 0) - u0
    fv = np.where(ok, v, 0) - v0
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    if image.ndim == 3:
        fu, fv = fu[..., None], fv[..., None]
    out = ((1 - fu) * (1 - fv) * image[v0, u0] + fu * (1 - fv) * image[v0, u1]
           + (1 - fu) * fv * image[v1, u0] + fu * fv * image[v1, u1])
    okb = ok[..., None] if image.ndim == 3 else ok
    return np.where(okb, out, fill)


def ground_sample_distance(plane: Plane) -> float:
    """Median distance (capture units) between horizontally adjacent pixels' table points."""
    p = plane.points
    step = np.linalg.norm(p[:, 1:] - p[:, :-1], axis=-1)
    step = step[np.isfinite(step)]
    return float(np.median(step)) if step.size else 0.0


def table_mask(plane: Plane, matte: NDArray, circles: ArrayLike | None,
               grow_px: int = 2) -> NDArray[np.bool_]:
    """(H, W) bool — pixels that show the table: their ray reaches it, outside the object's
    matte (α > 0.02, grown by `grow_px`) and the calibration spheres' circles."""
    from scipy import ndimage

    from ffls.composite.differential import outside_circles

    h, w = plane.shape
    out = np.all(np.isfinite(plane.points), axis=-1)
    obj = np.asarray(matte) > 0.02
    if grow_px > 0:  # (iterations=0 would dilate until nothing changes)
        obj = ndimage.binary_dilation(obj, iterations=grow_px)
    out &= ~obj
    if circles is not None and len(circles):
        out &= outside_circles(circles, (w, h)) > 0.5
    return out
