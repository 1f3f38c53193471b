"""Tests for uwprior.synth.dataset and rgbd: folder layout readable by open_dataset, stated
units, reproducibility, atomic writing, RGB-D depth mapping."""

import json
from pathlib import Path

import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.io import open_dataset, read_depth, read_rgb
from uwprior.synth import read_frame_meta, read_poses, write_dataset
from uwprior.synth.rgbd import FAR_M, NEAR_M, depth_mapping, render_rgbd
from uwprior.synth.camera import Camera

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"
SIZE = (32, 40)


def test_procedural_folder(tmp_path):
    out = write_dataset(tmp_path / "p", kind="procedural", n=3, seed=5, size=SIZE)
    ds = open_dataset(out)
    assert len(ds) == 3 and ds.stems == ["000000", "000001", "000002"]
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["depth_units"] == "m" and meta["depth_kind"] == "z" and meta["rgb_encoding"] == "linear"
    assert "range along" in meta["transmission_distance"]
    s = ds.load(1)
    assert s.rgb.shape == SIZE + (3,) and s.depth.dtype == np.float32
    fm = read_frame_meta(out, "000001")
    assert set(fm["water"]) >= {"name", "beta_per_m", "B_inf"} and len(fm["B_image"]) == 3
    # transmission written = exp(-beta * range), range = z * |ray|
    t = read_rgb(out / "transmission" / "000001.png")
    cam = Camera(**{k: fm["intrinsics"][k] for k in ("width", "height", "fx", "fy", "cx", "cy")})
    r = s.depth * cam.range_per_z()
    expect = np.exp(-r[..., None] * np.array(fm["water"]["beta_per_m"]))
    valid = s.depth > 0
    np.testing.assert_allclose(t[valid], expect[valid], atol=2e-4)
    assert np.all(t[~valid] == 0)
    assert not list(tmp_path.glob(".p.*"))  # no temporary folders left


def test_reproducible_and_refuses_overwrite(tmp_path):
    a = write_dataset(tmp_path / "a", n=2, seed=9, size=SIZE)
    b = write_dataset(tmp_path / "b", n=2, seed=9, size=SIZE)
    for sub in ("rgb/000001.png", "depth/000001.tif"):
        assert (a / sub).read_bytes() == (b / sub).read_bytes()
    with pytest.raises(InputError, match="exists"):
        write_dataset(a, n=1, seed=1, size=SIZE)
    write_dataset(a, n=1, seed=1, size=SIZE, overwrite=True)
    assert len(open_dataset(a)) == 1
    # --overwrite never deletes a folder that is not a dataset (a user's own files), nor the
    # working folder; an empty folder may be filled
    own = tmp_path / "own"
    (own / "sub").mkdir(parents=True)
    (own / "thesis.txt").write_text("keep")
    with pytest.raises(InputError, match="not a dataset folder"):
        write_dataset(own, n=1, seed=1, size=SIZE, overwrite=True)
    assert (own / "thesis.txt").read_text() == "keep" and (own / "sub").is_dir()
    (tmp_path / "empty").mkdir()
    write_dataset(tmp_path / "empty", n=1, seed=1, size=SIZE, overwrite=True)
    import os
    here = os.getcwd()
    try:
        os.chdir(a)
        with pytest.raises(InputError, match="working folder"):
            write_dataset(Path("."), n=1, seed=1, size=SIZE, overwrite=True)
    finally:
        os.chdir(here)
    assert len(open_dataset(a)) == 1


def test_failure_leaves_nothing(tmp_path):
    with pytest.raises(InputError):
        write_dataset(tmp_path / "x", kind="rgbd", n=2, rgbd_dir=tmp_path / "missing", size=SIZE)
    with pytest.raises(InputError):
        write_dataset(tmp_path / "y", kind="procedural", n=2, water="IV", size=SIZE)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError):
        write_dataset(tmp_path / "z", kind="bogus")
    with pytest.raises(InputError):
        write_dataset(tmp_path / "z", n=0)


def test_sequence_folder(tmp_path):
    out = write_dataset(tmp_path / "s", kind="sequence", n=3, seed=2, size=SIZE, fish=True, water="III",
                        encoding="srgb")
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["rgb_encoding"] == "srgb" and "poses.txt" in meta["poses"]
    assert meta["intrinsics"]["fx"] > 0 and meta["water"]["name"] == "III"
    poses = read_poses(out / "poses.txt")
    assert poses.shape == (3, 4, 4)
    np.testing.assert_allclose(poses[2], np.array(read_frame_meta(out, "000002")["pose_cam_to_world"]), atol=1e-6)
    assert len(list((out / "moving").glob("*.png"))) == 3


def test_rgbd_folder_from_samples(tmp_path):
    out = write_dataset(tmp_path / "r", kind="rgbd", n=2, seed=0, size=(48, 64), rgbd_dir=SAMPLES / "inair")
    ds = open_dataset(out)
    fm = read_frame_meta(out, "000000")
    src = read_depth(SAMPLES / "inair" / "depth" / "1.png", scale=5000)
    d = ds.load(0).depth
    assert fm["source_stem"] == "1" and fm["intrinsics_assumed"] is False
    assert (d == 0).any() == (src == 0).any()  # holes stay holes
    v = d[d > 0]
    assert v.min() >= NEAR_M * 0.5 and np.percentile(v, 99) <= FAR_M * 1.05
    assert fm["intrinsics"]["fx"] == pytest.approx(520.9 * 64 / 640, rel=1e-3) and fm["crop"] == "centre"
    # the folder has one frame: the second pass takes a random crop, so intrinsics differ
    assert read_frame_meta(out, "000001")["crop"] == "random" and ds.intrinsics is None


def test_depth_mapping_and_render_rgbd():
    rng = np.random.default_rng(0)
    depth = np.linspace(0.8, 4.0, 200, dtype=np.float32).reshape(10, 20)
    for _ in range(20):
        a, b = depth_mapping(rng, depth)
        lo, hi = a * np.percentile(depth, 1) + b, a * np.percentile(depth, 99) + b
        assert NEAR_M * 0.99 <= lo and hi <= FAR_M * 1.0001 and a > 0 and 0 <= b <= 3.0
    rgb = rng.uniform(0, 1, (10, 20, 3)).astype(np.float32)
    depth[0, :5] = 0
    out = render_rgbd(rgb, depth, rng, camera=Camera.from_fov((10, 20), 60), water="II", effects="none")
    assert np.all(out["depth"][0, :5] == 0) and np.all(out["depth"][1:] > 0)
    np.testing.assert_allclose(out["depth"][1:], depth[1:] * out["depth_scale_a"] + out["depth_offset_b_m"],
                               rtol=1e-5)
    with pytest.raises(InputError):
        depth_mapping(rng, np.zeros((4, 4), np.float32))


def test_views_per_scene_share_a_scene(tmp_path):
    out = write_dataset(tmp_path / "v", kind="procedural", n=5, seed=3, size=SIZE, views_per_scene=2)
    metas = [read_frame_meta(out, f"{i:06d}") for i in range(5)]
    assert [m["view_index"] for m in metas] == [0, 1, 0, 1, 0]
    assert metas[0]["seed"] == metas[1]["seed"] != metas[2]["seed"]
    assert metas[0]["scene_kind"] == metas[1]["scene_kind"]
    assert metas[0]["pose_tum"] != metas[1]["pose_tum"]
    with pytest.raises(InputError):
        write_dataset(tmp_path / "w", n=2, size=SIZE, views_per_scene=0)


def test_several_sequences(tmp_path):
    out = write_dataset(tmp_path / "ss", kind="sequence", n=2, seed=1, size=SIZE, sequences=2, effects="none")
    index = json.loads((out / "sequences.json").read_text())
    assert index["sequences"] == ["seq_0000", "seq_0001"]
    for name in index["sequences"]:
        assert len(open_dataset(out / name)) == 2 and read_poses(out / name / "poses.txt").shape == (2, 4, 4)
    with pytest.raises(InputError):
        write_dataset(tmp_path / "bad", kind="procedural", n=1, size=SIZE, sequences=2)


def test_crops_texture_the_seabed(tmp_path):
    out = write_dataset(tmp_path / "c", kind="procedural", n=1, seed=4, size=SIZE, crops_dir=SAMPLES / "inair",
                        scene_kind="rocks", effects="none", water="I")
    assert len(open_dataset(out)) == 1
    from uwprior.synth.dataset import load_crops
    from uwprior.synth.seabed import make_scene

    crops = load_crops(SAMPLES / "inair")
    a = make_scene(np.random.default_rng(0), kind="flat", crops=crops)
    b = make_scene(np.random.default_rng(0), kind="flat")
    assert not np.allclose(a.textures[4], b.textures[4])  # the "crop" material is the in-air crop
    assert a.mesh.materials[:, 4].sum() > b.mesh.materials[:, 4].sum()


def test_rgbd_random_crops_keep_geometry():
    # a tilted plane Z = 2 + 0.5 Y seen by the in-air camera: after a random (possibly mirrored)
    # crop and resize, depth must still satisfy the plane equation with the new intrinsics
    rng = np.random.default_rng(5)
    cam = Camera.from_fov((60, 80), 60)
    r = cam.rays()
    depth = (2.0 / (1 - 0.5 * r[..., 1])).astype(np.float32)
    rgb = rng.uniform(0, 1, (60, 80, 3)).astype(np.float32)
    for _ in range(4):
        out = render_rgbd(rgb, depth, rng, camera=cam, size=(24, 32), water="I", effects="none", crop="random")
        a, b = out["depth_scale_a"], out["depth_offset_b_m"]
        z = (out["depth"] - b) / a  # back to the in-air depth
        y = out["camera"].rays()[..., 1]
        np.testing.assert_allclose(z, 2.0 / (1 - 0.5 * y), rtol=0.03)


def test_srgb_files_are_rounded_once_after_the_encoding(tmp_path):
    # rounding in linear light first and again after the encoding reaches only 183 of the 256
    # sRGB codes (none between 1 and 12); a camera rounds once, after its tone curve
    from uwprior.colour import linear_to_srgb
    from uwprior.io import read_rgb

    twice = set(np.round(255 * linear_to_srgb(np.arange(256) / 255.0)).astype(int).tolist())
    assert len(twice) == 183
    for kind, kw in (("procedural", {}), ("rgbd", dict(rgbd_dir=SAMPLES / "inair"))):
        out = write_dataset(tmp_path / kind, kind=kind, n=2, seed=3, size=(48, 64), encoding="srgb", **kw)
        codes = set()
        for f in sorted((out / "rgb").glob("*.png")):
            codes |= set(np.round(255 * read_rgb(f)).astype(int).ravel().tolist())
        assert codes - twice, kind


def test_rgbd_crop_and_mirror_carry_the_rays():
    # the camera's own ray map passed through the crop/mirror/resize as an image must equal the
    # rays of the camera returned: a wrong cx after a mirror or crop (e.g. cw - cx) shows here,
    # where the plane above (which does not depend on x) would not
    from uwprior.synth.rgbd import _fit

    cam = Camera.from_fov((60, 80), 60)
    rays = np.ascontiguousarray(cam.rays()[..., :2])
    rays3 = np.concatenate([rays, np.zeros_like(rays[..., :1])], axis=2).astype(np.float32)
    rng = np.random.default_rng(7)
    flips = 0
    for _ in range(8):
        img, _, c = _fit(rays3, np.ones((60, 80), np.float32), cam, (24, 32), rng=rng, crop="random")
        flipped = img[0, 0, 0] > img[0, -1, 0]   # a mirror also mirrors the world: x -> -x
        flips += int(flipped)
        np.testing.assert_allclose(-img[..., 0] if flipped else img[..., 0], c.rays()[..., 0], atol=2e-3)
        np.testing.assert_allclose(img[..., 1], c.rays()[..., 1], atol=2e-3)
    assert 0 < flips < 8   # mirrored and plain crops among them


def test_transmission_note_says_far_pixels_also_read_0_and_depth_is_the_mask(tmp_path):
    # strong red attenuation: the red transmission of every pixel a few metres off underflows the 16-bit code
    out = write_dataset(tmp_path / "w", n=1, seed=5, size=SIZE,
                        water=dict(beta=(2.0, 0.3, 0.2), B_inf=(0.05, 0.3, 0.4)))
    s = open_dataset(out).load(0)
    t = read_rgb(out / "transmission" / "000000.png")
    fm = read_frame_meta(out, "000000")
    cam = Camera(**{k: fm["intrinsics"][k] for k in ("width", "height", "fx", "fy", "cx", "cy")})
    beta_r = s.depth * cam.range_per_z() * fm["water"]["beta_per_m"][0]
    zero_but_surface = (s.depth > 0) & (t[..., 0] == 0)
    assert zero_but_surface.any() and np.all(beta_r[zero_but_surface] > np.log(2 * 65535))
    note = json.loads((out / "dataset.json").read_text())["transmission_format"]
    assert "0 = no surface" in note and "underflows" in note and "depth == 0" in note
    assert "11.8" in note
