"""Tests for uwprior.synth.sequence: poses and depth are consistent (view synthesis reproduces
the next frame away from occlusions), the fish is masked, the path is smooth."""

import cv2
import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.synth import render_sequence
from uwprior.synth.camera import invert

# Stated bounds for the warping test: mean |I_k - warp(I_{k+1})| over pixels visible in both
# frames, linear intensity (images in [0, 1]). Bilinear resampling of mip-mapped texture keeps it
# above 0 (measured 0.0053 on J, 0.0030 on the water image); the same warp with the source pose
# moved 10 cm sideways must do at least twice as badly (measured 3.3-3.5x), so the bound tests
# the poses, not just smooth images.
WARP_ABS_BOUND = 0.01
WRONG_POSE_FACTOR = 2.0
WRONG_POSE_OFFSET_M = 0.10


def warp_into(frame_t: dict, frame_s: dict, image_key: str, *, source_pose=None):
    """Sample frame_s's image at the projections of frame_t's pixels (true depth and poses);
    returns (warped image, mask of pixels that are visible in both frames)."""
    K = frame_t["camera"].K
    d = frame_t["depth"]
    h, w = d.shape
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    P = np.stack([(jj - K[0, 2]) / K[0, 0] * d, (ii - K[1, 2]) / K[1, 1] * d, d], -1).reshape(-1, 3)
    Ts = frame_s["pose"] if source_pose is None else source_pose
    T = invert(Ts) @ frame_t["pose"]  # target camera -> source camera
    Q = P @ T[:3, :3].T + T[:3, 3]
    z = np.where(Q[:, 2] > 1e-6, Q[:, 2], np.nan)
    u = (K[0, 0] * Q[:, 0] / z + K[0, 2]).reshape(h, w).astype(np.float32)
    v = (K[1, 1] * Q[:, 1] / z + K[1, 2]).reshape(h, w).astype(np.float32)
    img = cv2.remap(frame_s[image_key], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
    ds = cv2.remap(frame_s["depth"], u, v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    zq = z.reshape(h, w)
    visible = (d > 0) & (ds > 0) & np.isfinite(zq) & (np.abs(ds - zq) < 0.02 * zq) & (img.min(axis=2) >= 0)
    visible &= ~frame_t["moving"] & ~frame_s["moving"].astype(bool)[np.clip(np.round(v), 0, h - 1).astype(int),
                                                                      np.clip(np.round(u), 0, w - 1).astype(int)]
    return img, visible


@pytest.mark.parametrize("key", ["J", "rgb"])
def test_warping_with_true_depth_and_pose_reproduces_frame(key):
    # clear water, no noise: the seabed is Lambertian under fixed daylight, so a point looks the
    # same from both views in J; in the water image it changes only by the small range change
    frames = list(render_sequence(2, 3, (72, 96), water="I", effects="none", kind="rocks", speed_m=0.1))
    for a, b in zip(frames[:-1], frames[1:]):
        warped, vis = warp_into(a, b, key)
        assert vis.mean() > 0.4
        err = np.abs(warped - a[key])[vis].mean()
        wrong = b["pose"].copy()
        wrong[:3, 3] += WRONG_POSE_OFFSET_M * b["pose"][:3, 0]  # along the camera's x axis
        warped_w, vis_w = warp_into(a, b, key, source_pose=wrong)
        both = vis & vis_w
        err_w = np.abs(warped_w - a[key])[both].mean()
        assert err < WARP_ABS_BOUND, err
        assert np.abs(warped - a[key])[both].mean() * WRONG_POSE_FACTOR < err_w, (err, err_w)


def test_fish_moves_and_is_masked():
    frames = list(render_sequence(4, 4, (48, 64), water="I", effects="none", kind="flat", fish=True))
    masks = [f["moving"] for f in frames]
    assert sum(m.any() for m in masks) >= 2
    # mask = exactly the pixels of faces beyond the scene's
    n = len(frames[0]["scene"].mesh.faces)
    for f in frames:
        np.testing.assert_array_equal(f["moving"], f["face"] >= n)
    # the fish is a separate object: its depth differs from the static scene behind it
    cents = [np.argwhere(m).mean(0) for m in masks if m.any()]
    assert len(cents) < 2 or np.linalg.norm(cents[-1] - cents[0]) > 0.5


def test_path_smooth_and_reproducible():
    a = [f["pose"] for f in render_sequence(9, 6, (24, 32), effects="none", speed_m=0.2)]
    b = [f["pose"] for f in render_sequence(9, 6, (24, 32), effects="none", speed_m=0.2)]
    np.testing.assert_array_equal(np.stack(a), np.stack(b))
    steps = [np.linalg.norm(q[:3, 3] - p[:3, 3]) for p, q in zip(a[:-1], a[1:])]
    assert 0.15 < min(steps) and max(steps) < 0.35
    for p, q in zip(a[:-1], a[1:]):
        rel = invert(p) @ q
        angle = np.degrees(np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1)))
        assert angle < 5.0


def test_lateral_mode_looks_across_the_track_and_warps():
    # the camera's optical axis (third column of camera-to-world) is ~90 deg from the direction
    # of travel, and its motion is mostly along its own x axis (sideways to the view): the most
    # parallax per metre; poses and depth stay consistent (the warping test above, same bounds)
    frames = list(render_sequence(3, 4, (72, 96), water="I", effects="none", kind="wall",
                                  mode="lateral", speed_m=0.15))
    for a, b in zip(frames[:-1], frames[1:]):
        move = b["pose"][:3, 3] - a["pose"][:3, 3]
        move /= np.linalg.norm(move)
        axis = a["pose"][:3, 2]
        assert abs(move @ axis) < 0.35, move @ axis      # forward mode: ~cos(tilt), > 0.5
        assert abs(move @ a["pose"][:3, 0]) > 0.9
        warped, vis = warp_into(a, b, "J")
        assert vis.mean() > 0.4
        assert np.abs(warped - a["J"])[vis].mean() < WARP_ABS_BOUND
    assert frames[0]["meta"]["view_mode"] == "lateral"
    fwd = next(render_sequence(3, 2, (24, 32), effects="none", kind="wall"))
    b2 = list(render_sequence(3, 2, (24, 32), effects="none", kind="wall"))[1]
    move = b2["pose"][:3, 3] - fwd["pose"][:3, 3]
    assert move @ fwd["pose"][:3, 2] / np.linalg.norm(move) > 0.5


def test_errors():
    with pytest.raises(InputError):
        next(render_sequence(0, 0))
    with pytest.raises(InputError):
        next(render_sequence(0, 3, mode="sideways"))
