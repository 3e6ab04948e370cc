"""Pinhole and orthographic cameras, and the view sets used by features, training and evaluation.

A camera only makes rays (and projects points back); the renderer decides what the rays hit.
Image convention everywhere: row-major, row 0 at the top, column 0 at the left, pixel centres
at half-integer offsets. Camera space is OpenGL's (x right, y up, looking down -z), so `pose()`
can be handed to pyrender unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Ten fixed (elevation, azimuth) pairs in degrees. Azimuth 0 looks at the object's front
# (+Z, the canonical facing), 90 at its +X side; elevation 90 looks straight down.
EVAL_ANGLES = (
    (0.0, 0.0),  # front
    (0.0, 90.0),  # +X side
    (0.0, 180.0),  # back
    (0.0, 270.0),  # -X side
    (30.0, 45.0),
    (30.0, 135.0),
    (30.0, 225.0),
    (30.0, 315.0),
    (90.0, 0.0),  # top
    (-30.0, 0.0),  # front, from below
)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass(eq=False)
class Camera:
    """A look-at camera. `fov_deg` is the vertical field of view (perspective);
    `ortho_extent` is the full width of the view in world units (orthographic)."""

    position: np.ndarray
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    width: int = 256
    height: int = 256
    fov_deg: float = 40.0
    orthographic: bool = False
    ortho_extent: float = 1.2

    def __post_init__(self):
        self.position = np.asarray(self.position, np.float64).reshape(3)
        self.target = np.broadcast_to(np.asarray(self.target, np.float64), (3,)).copy()
        self.up = np.asarray(self.up, np.float64).reshape(3)
        self.width, self.height = int(self.width), int(self.height)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"fov_deg must lie in (0, 180), got {self.fov_deg}")
        if self.ortho_extent <= 0:
            raise ValueError(f"ortho_extent must be positive, got {self.ortho_extent}")
        if np.linalg.norm(self.target - self.position) < 1e-12:
            raise ValueError("camera position and target coincide")
        if np.linalg.norm(self.up) < 1e-12:
            raise ValueError("camera up vector is zero")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors in world space.

        When the view looks along the up vector (straight down or up), a fallback up is used:
        looking down, image-up becomes -Z, so the object's front (+Z) is at the image bottom.
        """
        forward = _unit(self.target - self.position)
        up = _unit(self.up)
        right = np.cross(forward, up)
        if np.linalg.norm(right) < 1e-6:
            alt = np.array([0.0, 0.0, -1.0 if forward @ up < 0 else 1.0])
            if abs(alt @ forward) > 0.99:
                alt = np.array([1.0, 0.0, 0.0])
            right = np.cross(forward, alt)
        right = _unit(right)
        return right, np.cross(right, forward), forward

    def pose(self) -> np.ndarray:
        """4x4 camera-to-world matrix in OpenGL convention (camera looks down its -Z)."""
        right, up, forward = self.basis()
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, -forward, self.position
        return m

    def _half_extents(self) -> tuple[float, float]:
        """Half width and half height of the image plane: at unit distance (perspective)
        or in world units (orthographic)."""
        aspect = self.width / self.height
        if self.orthographic:
            hw = 0.5 * self.ortho_extent
            return hw, hw / aspect
        hh = np.tan(np.radians(self.fov_deg) / 2)
        return hh * aspect, hh

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """(origins (H*W, 3), unit directions (H*W, 3)), row-major, row 0 at the top."""
        right, up, forward = self.basis()
        hw, hh = self._half_extents()
        x = ((np.arange(self.width) + 0.5) / self.width * 2 - 1) * hw
        y = (1 - (np.arange(self.height) + 0.5) / self.height * 2) * hh
        xx, yy = np.meshgrid(x, y)
        offsets = xx.reshape(-1, 1) * right + yy.reshape(-1, 1) * up
        n = self.width * self.height
        if self.orthographic:
            origins = self.position + offsets
            directions = np.broadcast_to(forward, (n, 3)).copy()
        else:
            origins = np.broadcast_to(self.position, (n, 3)).copy()
            directions = _unit(forward + offsets)
        return origins, directions

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> (pixel coordinates (N, 2) as (column, row), continuous, with
        pixel centres at +0.5; depth (N,) along the view axis). Inverse of `rays`."""
        right, up, forward = self.basis()
        rel = np.asarray(points, np.float64).reshape(-1, 3) - self.position
        depth = rel @ forward
        x, y = rel @ right, rel @ up
        if not self.orthographic:
            with np.errstate(divide="ignore", invalid="ignore"):
                x, y = x / depth, y / depth
        hw, hh = self._half_extents()
        col = (x / hw + 1) / 2 * self.width
        row = (1 - y / hh) / 2 * self.height
        return np.stack([col, row], axis=1), depth


def look_from(elevation_deg: float, azimuth_deg: float, radius: float, **kwargs) -> Camera:
    """Camera on a sphere around the origin. Azimuth 0 sits on +Z, 90 on +X; elevation 90 on +Y."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    position = radius * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    return Camera(position=position, **kwargs)


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (golden-angle spiral, poles excluded)."""
    if n <= 0:
        raise ValueError(f"need at least one view, got n={n}")
    i = np.arange(n) + 0.5
    y = 1 - 2 * i / n
    r = np.sqrt(1 - y**2)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def fibonacci_views(
    n: int = 16, radius: float = 2.2, size: int = 256, seed: int = 0, fov_deg: float = 40.0
) -> list[Camera]:
    """n perspective views evenly covering the sphere, all looking at the origin.

    `seed` rotates the spiral about the up axis (Y), so different seeds see different azimuths
    while every seed keeps the same even spread of elevations.
    """
    angle = np.random.default_rng(seed).uniform(0, 2 * np.pi)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    dirs = fibonacci_directions(n) @ rot.T
    return [Camera(position=radius * d, width=size, height=size, fov_deg=fov_deg) for d in dirs]


def random_views(
    n: int,
    seed: int,
    size: int = 256,
    radius_range: tuple[float, float] = (1.8, 2.6),
    jitter: float = 0.05,
    fov_deg: float = 40.0,
) -> list[Camera]:
    """n training views: direction uniform on the sphere, radius uniform in `radius_range`,
    look-at point jittered uniformly by up to `jitter` per axis. Same seed, same views."""
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    lo, hi = radius_range
    if not 0 < lo <= hi:
        raise ValueError(f"radius_range must satisfy 0 < lo <= hi, got {radius_range}")
    rng = np.random.default_rng(seed)
    dirs = _unit(rng.normal(size=(n, 3)))
    radii = rng.uniform(lo, hi, size=n)
    targets = rng.uniform(-jitter, jitter, size=(n, 3))
    return [
        Camera(position=t + r * d, target=t, width=size, height=size, fov_deg=fov_deg)
        for d, r, t in zip(dirs, radii, targets)
    ]


def eval_views(size: int = 256, radius: float = 2.2, fov_deg: float = 40.0) -> list[Camera]:
    """The 10 fixed evaluation views (`EVAL_ANGLES`): front, back, both sides, four raised
    diagonals, top and a low front view."""
    return [
        look_from(el, az, radius, width=size, height=size, fov_deg=fov_deg) for el, az in EVAL_ANGLES
    ]
