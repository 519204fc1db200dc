"""A perspective camera that frames a set of points, shared by the numpy and Blender backends.

Everything is in SMPL's frame (metres, Y up, bodies face +Z, left = +X). A view is a named
direction or `(azimuth_deg, elevation_deg)`: azimuth turns from the bodies' front (+Z) towards
their left (+X), elevation raises the camera above the horizontal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Named views: (azimuth_deg, elevation_deg).
VIEWS: dict[str, tuple[float, float]] = {
    "three_quarter": (35.0, 14.0),  # front three-quarter, slightly above (the default)
    "front": (0.0, 8.0),
    "side": (90.0, 8.0),  # from the +X (left) side: a facing pair is seen in profile
    "back": (180.0, 8.0),
    "top": (0.0, 70.0),
}
DEFAULT_VIEW = "three_quarter"
FOV_Y_DEG = 30.0
MARGIN = 0.08  # fraction of the half-frame kept free on every side


@dataclass(frozen=True)
class Camera:
    """A pinhole camera. eye: (3,) position. right, up, forward: (3,) orthonormal axes (forward
    points into the scene). fov_y: vertical field of view in radians. width, height: pixels."""

    eye: np.ndarray
    right: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    fov_y: float
    width: int
    height: int

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.height / np.tan(0.5 * self.fov_y)

    def to_camera(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) world points to camera coordinates (x right, y up, z depth)."""
        d = np.asarray(p, dtype=np.float64) - self.eye
        return np.stack([d @ self.right, d @ self.up, d @ self.forward], axis=-1)

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points to pixel coordinates (..., 2) (x right, y down; pixel centres at
        .5) and depth (...,)."""
        c = self.to_camera(p)
        z = c[..., 2]
        zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
        f = self.focal
        xy = np.stack(
            [0.5 * self.width + f * c[..., 0] / zs, 0.5 * self.height - f * c[..., 1] / zs], axis=-1
        )
        return xy, z


def view_angles(view) -> tuple[float, float]:
    """A view name or (azimuth_deg, elevation_deg) as a pair of floats."""
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(
                f"unknown view {view!r}: use one of {sorted(VIEWS)} or (azimuth_deg, elevation_deg)"
            )
        return VIEWS[view]
    try:
        az, el = (float(x) for x in view)
    except (TypeError, ValueError):
        raise ValueError(
            f"view must be a name or (azimuth_deg, elevation_deg), got {view!r}"
        ) from None
    if not -89.0 <= el <= 89.0:
        raise ValueError(f"view elevation must lie in [-89, 89] degrees, got {el}")
    return az, el


def view_direction(view) -> np.ndarray:
    """Unit vector from the target towards the camera, (3,)."""
    az, el = np.radians(view_angles(view))
    return np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])


def frame_points(
    points: np.ndarray,
    width: int,
    height: int,
    view=DEFAULT_VIEW,
    fov_y_deg: float = FOV_Y_DEG,
    margin: float = MARGIN,
) -> Camera:
    """The camera looking along `view` that fits all `points` (N, 3) in the frame with `margin`
    free on each side, centred on their projection."""
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise ValueError("nothing to frame: no points")
    back = view_direction(view)  # target -> eye
    forward = -back
    right = np.cross(forward, (0.0, 1.0, 0.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_y = np.tan(0.5 * np.radians(fov_y_deg)) * (1.0 - margin)
    tan_x = tan_y * width / height
    target = 0.5 * (p.min(0) + p.max(0))

    def fit(target):
        d = p - target
        x, y, along = d @ right, d @ up, d @ back
        dist = max(
            float(np.max(along + np.abs(x) / tan_x)), float(np.max(along + np.abs(y) / tan_y)), 1e-3
        )
        depth = dist - along
        u, v = x / depth / tan_x, y / depth / tan_y  # -1..1 when inside the framed area
        return dist, 0.5 * (u.min() + u.max()), 0.5 * (v.min() + v.max()), float(np.median(depth))

    for _ in range(4):  # fit the distance, then re-centre on the projected extent
        dist, du, dv, mid = fit(target)
        if abs(du) < 1e-3 and abs(dv) < 1e-3:
            break
        target = target + right * du * tan_x * mid + up * dv * tan_y * mid
    dist = fit(target)[0]
    return Camera(
        target + back * dist,
        right,
        up,
        forward,
        float(np.radians(fov_y_deg)),
        int(width),
        int(height),
    )
