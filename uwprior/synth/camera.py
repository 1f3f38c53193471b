"""Pinhole cameras, poses and smooth trajectories for synthetic scenes.

Conventions
-----------
* World frame: metres, z **up**, x and y horizontal (the seabed lies near z = 0).
* Camera frame: OpenCV, x right, y down, z forward along the optical axis.
* A pose is the 4x4 **camera-to-world** matrix T (p_world = R p_cam + t), as in the
  ``poses.txt`` of the dataset folders (``tx ty tz qx qy qz qw`` per line, camera-to-world).
* Pixel (row i, column j) has its centre at image coordinates (u, v) = (j, i); a camera point
  (X, Y, Z) projects to u = fx X / Z + cx, v = fy Y / Z + cy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError


_CACHE: dict = {}


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics for an image of ``height`` x ``width`` pixels (focal lengths in pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, size: tuple[int, int], fov_deg: float) -> "Camera":
        """Square pixels, principal point at the centre, horizontal field of view ``fov_deg``."""
        h, w = int(size[0]), int(size[1])
        if h < 1 or w < 1:
            raise InputError(f"image size must be positive, got {size}")
        if not 1.0 <= fov_deg <= 170.0:
            raise InputError(f"field of view must be in [1, 170] degrees, got {fov_deg}")
        f = 0.5 * w / np.tan(np.radians(fov_deg) / 2.0)
        return cls(width=w, height=h, fx=float(f), fy=float(f), cx=(w - 1) / 2.0, cy=(h - 1) / 2.0)

    @property
    def K(self) -> np.ndarray:
        """3x3 float64 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], np.float64)

    @property
    def fov_deg(self) -> float:
        """Horizontal field of view in degrees."""
        return float(np.degrees(2 * np.arctan(0.5 * self.width / self.fx)))

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}

    def rays(self) -> np.ndarray:
        """float32 HxWx3 ray directions (x, y, 1) in the camera frame (z component 1, not unit).
        Cached per camera (treat as read-only)."""
        key = ("rays", self)
        if key not in _CACHE:
            if len(_CACHE) > 64:
                _CACHE.clear()
            arr = self._rays()
            arr.flags.writeable = False
            _CACHE[key] = arr
        return _CACHE[key]

    def _rays(self) -> np.ndarray:
        j = (np.arange(self.width, dtype=np.float32) - np.float32(self.cx)) / np.float32(self.fx)
        i = (np.arange(self.height, dtype=np.float32) - np.float32(self.cy)) / np.float32(self.fy)
        out = np.empty((self.height, self.width, 3), np.float32)
        out[..., 0] = j[None, :]
        out[..., 1] = i[:, None]
        out[..., 2] = 1.0
        return out

    def range_per_z(self) -> np.ndarray:
        """float32 HxW |(x, y, 1)|: multiply a z-depth map by it to get the range along each ray.
        Cached per camera (treat as read-only)."""
        key = ("range", self)
        if key not in _CACHE:
            r = self.rays()
            arr = np.sqrt((r * r).sum(axis=2)).astype(np.float32)
            arr.flags.writeable = False
            _CACHE[key] = arr
        return _CACHE[key]

    def scaled(self, sy: float, sx: float) -> "Camera":
        """The same camera after resizing the image by factors (sy, sx) (pixel centres kept)."""
        return Camera(width=int(round(self.width * sx)), height=int(round(self.height * sy)),
                      fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                      cy=(self.cy + 0.5) * sy - 0.5)


def rotation(yaw_deg: float, tilt_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation for a camera with heading ``yaw`` (about world z, 0 = looking
    along +x), pitched down by ``tilt`` (0 = horizontal, 90 = looking straight down) and rolled
    by ``roll`` about its optical axis. Returns 3x3 float64."""
    # camera axes at yaw = tilt = roll = 0: z_cam -> +x_world, x_cam -> -y_world, y_cam -> -z_world
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    y, p, r = np.radians([yaw_deg, tilt_deg, roll_deg])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1.0]])
    # pitch down = rotate about the camera's x axis (right): forward turns towards +y_cam (down)
    rx = np.array([[1.0, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
    rr = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1.0]])
    return rz @ base @ rx @ rr


def pose(position, yaw_deg: float, tilt_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """4x4 float64 camera-to-world matrix from a position (m) and yaw/tilt/roll (degrees)."""
    T = np.eye(4)
    T[:3, :3] = rotation(yaw_deg, tilt_deg, roll_deg)
    T[:3, 3] = np.asarray(position, np.float64).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (qx, qy, qz, qw) with qw >= 0."""
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4])
    else:
        k = int(np.argmax(np.diag(R)))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[k, k] - R[i, i] - R[j, j])
        q = np.empty(4)
        q[k] = s / 4
        q[i] = (R[i, k] + R[k, i]) / s
        q[j] = (R[j, k] + R[k, j]) / s
        q[3] = (R[j, i] - R[i, j]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def quat_to_matrix(q) -> np.ndarray:
    """Unit quaternion (qx, qy, qz, qw) -> 3x3 rotation."""
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def pose_line(T: np.ndarray) -> str:
    """``tx ty tz qx qy qz qw`` for a camera-to-world pose (the poses.txt format)."""
    q = matrix_to_quat(T[:3, :3])
    return " ".join(f"{v:.9g}" for v in (*T[:3, 3], *q))


def read_poses(path) -> np.ndarray:
    """Read a poses.txt (``tx ty tz qx qy qz qw`` per line, camera-to-world) -> (N, 4, 4)."""
    rows = np.loadtxt(str(path), ndmin=2)
    if rows.shape[1] != 7:
        raise InputError(f"{path}: expected 7 numbers per line (tx ty tz qx qy qz qw)")
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    for k, r in enumerate(rows):
        out[k, :3, :3] = quat_to_matrix(r[3:])
        out[k, :3, 3] = r[:3]
    return out


def smooth_path(rng: np.random.Generator, n: int, *, start, heading_deg: float,
                speed_m: float = 0.15, wander: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal path of ``n`` points ``speed_m`` apart that meanders smoothly.

    The heading drifts as a sum of two random sinusoids of the distance travelled (amplitude
    ``wander`` x 20 degrees), as an AUV's track does. Returns (positions (n, 2), headings (n,) deg).
    """
    s = np.arange(n) * speed_m
    amp = wander * np.radians(20.0) * rng.uniform(0.3, 1.0, 2)
    wl = rng.uniform(4.0, 15.0, 2)
    ph = rng.uniform(0, 2 * np.pi, 2)
    head = np.radians(heading_deg) + (amp[:, None] * np.sin(2 * np.pi * s[None] / wl[:, None] + ph[:, None])).sum(0)
    step = np.stack([np.cos(head), np.sin(head)], 1) * speed_m
    xy = np.asarray(start, np.float64)[None, :2] + np.concatenate([[[0.0, 0.0]], np.cumsum(step[:-1], 0)])
    return xy, np.degrees(head)
