"""The bundled synthetic samples (data_samples/synthetic) are consistent with what their
dataset.json says: units, transmission = exp(-beta * range), poses, moving-object masks."""

import json
from pathlib import Path

import numpy as np
import pytest

from uwprior.io import open_dataset, read_rgb
from uwprior.synth import read_frame_meta, read_poses
from uwprior.synth.camera import Camera

ROOT = Path(__file__).resolve().parent.parent / "data_samples" / "synthetic"


def _camera(meta):
    k = meta["intrinsics"]
    return Camera(width=k["width"], height=k["height"], fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"])


@pytest.mark.parametrize("name, n", [("procedural", 3), ("sequence", 5), ("rgbd", 1)])
def test_sample_folders(name, n):
    ds = open_dataset(ROOT / name)
    assert len(ds) == n
    meta = json.loads((ROOT / name / "dataset.json").read_text())
    assert meta["depth_units"] == "m" and meta["depth_kind"] == "z" and meta["rgb_encoding"] == "linear"
    for stem in ds.stems:
        s = ds.load(stem)
        fm = read_frame_meta(ROOT / name, stem)
        assert s.depth.shape == s.rgb.shape[:2] == (fm["intrinsics"]["height"], fm["intrinsics"]["width"])
        valid = s.depth > 0
        assert valid.any() and s.depth[valid].min() > 0.05
        tpath = ROOT / name / "transmission" / f"{stem}.png"
        if tpath.exists():
            t = read_rgb(tpath)
            r = s.depth * _camera(fm).range_per_z()
            expect = np.exp(-r[..., None] * np.array(fm["water"]["beta_per_m"]))
            np.testing.assert_allclose(t[valid], expect[valid], atol=3e-4)


def test_sample_sequence_poses_and_masks():
    root = ROOT / "sequence"
    poses = read_poses(root / "poses.txt")
    assert poses.shape == (5, 4, 4)
    for k in range(5):
        fm = read_frame_meta(root, f"{k:06d}")
        np.testing.assert_allclose(poses[k], np.array(fm["pose_cam_to_world"]), atol=1e-6)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    assert np.all((steps > 0.05) & (steps < 0.5))
    masks = [read_rgb(root / "moving" / f"{k:06d}.png", gray="replicate")[..., 0] > 0.5 for k in range(5)]
    assert any(m.any() for m in masks)
