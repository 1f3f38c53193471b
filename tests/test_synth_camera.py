"""Tests for uwprior.synth.camera: conventions, quaternions, poses.txt, paths."""

import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.synth.camera import (Camera, invert, matrix_to_quat, pose, pose_line, quat_to_matrix, read_poses,
                                  rotation, smooth_path)


def test_from_fov_and_rays():
    cam = Camera.from_fov((240, 320), 90.0)
    assert cam.fx == pytest.approx(160.0) and cam.cx == 159.5 and cam.cy == 119.5
    assert cam.fov_deg == pytest.approx(90.0)
    r = cam.rays()
    assert r.shape == (240, 320, 3) and np.all(r[..., 2] == 1)
    # the corner pixel centre projects back to itself
    X = r[0, 0] * 3.0
    assert cam.fx * X[0] / X[2] + cam.cx == pytest.approx(0.0, abs=1e-5)
    assert cam.range_per_z()[120, 160] == pytest.approx(1.0, abs=1e-4)
    with pytest.raises(InputError):
        Camera.from_fov((10, 10), 200.0)


def test_scaled_keeps_geometry():
    cam = Camera.from_fov((100, 200), 60.0)
    half = cam.scaled(0.5, 0.5)
    # the same 3-D point lands on corresponding pixel positions (pixel-centre convention)
    X = np.array([0.3, -0.2, 2.0])
    u, v = cam.fx * X[0] / X[2] + cam.cx, cam.fy * X[1] / X[2] + cam.cy
    u2, v2 = half.fx * X[0] / X[2] + half.cx, half.fy * X[1] / X[2] + half.cy
    assert u2 == pytest.approx((u + 0.5) / 2 - 0.5) and v2 == pytest.approx((v + 0.5) / 2 - 0.5)


def test_rotation_conventions():
    # yaw 0, tilt 0: looking along +x, image right = -y, image down = -z
    R = rotation(0, 0)
    np.testing.assert_allclose(R[:, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)
    # tilted down 30 degrees: forward points below the horizon
    f = rotation(45, 30)[:, 2]
    assert f[2] == pytest.approx(-0.5) and np.hypot(f[0], f[1]) == pytest.approx(np.cos(np.radians(30)))
    # straight down
    np.testing.assert_allclose(rotation(10, 90)[:, 2], [0, 0, -1], atol=1e-12)
    for args in [(0, 0, 0), (30, 20, 5), (200, 85, -3)]:
        R = rotation(*args)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_quaternion_round_trip_and_pose_lines(tmp_path):
    rng = np.random.default_rng(0)
    Ts = [pose(rng.normal(size=3), *rng.uniform([0, 0, -10], [360, 90, 10])) for _ in range(6)]
    Ts.append(pose((0, 0, 0), 180, 0, 180))  # trace < 0 branch
    for T in Ts:
        np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(T[:3, :3])), T[:3, :3], atol=1e-9)
        np.testing.assert_allclose(invert(T) @ T, np.eye(4), atol=1e-12)
    p = tmp_path / "poses.txt"
    p.write_text("\n".join(pose_line(T) for T in Ts) + "\n")
    back = read_poses(p)
    np.testing.assert_allclose(back, np.stack(Ts), atol=1e-6)
    p.write_text("1 2 3\n")
    with pytest.raises(InputError):
        read_poses(p)


def test_smooth_path_spacing_and_smoothness():
    xy, head = smooth_path(np.random.default_rng(1), 50, start=(1.0, 2.0), heading_deg=30.0, speed_m=0.2)
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.2, atol=1e-9)
    np.testing.assert_allclose(xy[0], [1.0, 2.0])
    assert np.abs(np.diff(head)).max() < 5.0  # degrees per step: smooth turning
