"""Frames/video/dataset-folder reading, intrinsics, CLAHE and the triplet set."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

import ssl_scene as sc
from uwdepth.refine.ssl.data import (TripletSet, enhance, intrinsics_from_meta, load_sequences,
                                     parse_intrinsics, read_video)
from uwprior.errors import InputError
from uwprior.io import save_image


def _write_frames(folder, n=5, h=64, w=96, dataset=True):
    frames, _, K, _ = sc.sequence(n, h, w)
    rgb = folder / "rgb" if dataset else folder
    for i, f in enumerate(frames):
        save_image(rgb / f"{i:04d}.png", f)
    if dataset:
        (folder / "dataset.json").write_text(json.dumps(
            {"intrinsics": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}}))
    return frames, K


def test_parse_intrinsics():
    K = parse_intrinsics("100,110,30.5,20")
    np.testing.assert_array_equal(K, [[100, 0, 30.5], [0, 110, 20], [0, 0, 1]])
    for bad in ("100,110,30", "a,b,c,d", "0,1,2,3", "nan,1,2,3"):
        with pytest.raises(InputError, match="intrinsics"):
            parse_intrinsics(bad)
    with pytest.raises(InputError, match="required"):
        parse_intrinsics(None)
    assert intrinsics_from_meta({"intrinsics": {"K": K.tolist()}}).tolist() == K.tolist()
    assert intrinsics_from_meta({"intrinsics": None}) is None


def test_dataset_folder_and_plain_folder(tmp_path):
    frames, K = _write_frames(tmp_path / "seq")
    seqs = load_sequences(frames=tmp_path / "seq", stride=2)
    assert len(seqs) == 1 and len(seqs[0].frames) == 3 and seqs[0].stems == ["0000", "0002", "0004"]
    np.testing.assert_allclose(seqs[0].K, K)
    # a folder of dataset folders gives one sequence each
    _write_frames(tmp_path / "seq2")
    assert [s.name for s in load_sequences(frames=tmp_path)] == ["seq", "seq2"]
    # plain frames need --intrinsics
    _write_frames(tmp_path / "plain", dataset=False)
    with pytest.raises(InputError, match="intrinsics are required"):
        load_sequences(frames=tmp_path / "plain")
    s = load_sequences(frames=tmp_path / "plain", intrinsics="80,80,47.5,31.5")
    assert s[0].K[0, 0] == 80
    with pytest.raises(InputError, match="need at least 3"):
        load_sequences(frames=tmp_path / "plain", intrinsics="80,80,47.5,31.5", stride=3)


def _halved_after_rendering(seq):
    """A 3-frame sequence whose dataset.json states K for 64x96 while its files were halved to
    32x48 afterwards; returns that K."""
    frames, K = _write_frames(seq, n=3)
    meta = json.loads((seq / "dataset.json").read_text())
    meta["intrinsics"].update(width=96, height=64)
    (seq / "dataset.json").write_text(json.dumps(meta))
    for f in (seq / "rgb").glob("*.png"):
        save_image(f, cv2.resize(frames[0], (48, 32), interpolation=cv2.INTER_AREA), overwrite=True)
    return K


def test_dataset_intrinsics_follow_frames_resized_after_rendering(tmp_path):
    # dataset.json states K for 64x96; the frames on disk were halved to 32x48 afterwards
    K = _halved_after_rendering(tmp_path / "seq")
    seq = load_sequences(frames=tmp_path / "seq")[0]
    np.testing.assert_allclose(seq.K[0, 0], K[0, 0] / 2)
    np.testing.assert_allclose(seq.K[0, 2], (K[0, 2] + 0.5) / 2 - 0.5)
    from uwdepth.cli.outputs import video_camera   # the video path agrees

    Kv, _ = video_camera(tmp_path / "seq", 32, 48)
    np.testing.assert_allclose(seq.K, Kv)


def test_video_reading_and_errors(tmp_path):
    frames, _, _, _ = sc.sequence(6, 64, 96)
    path = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (96, 64))
    assert vw.isOpened()
    for f in frames:
        vw.write(cv2.cvtColor((f * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
    vw.release()
    got, shape = read_video(path, stride=2)
    assert len(got) == 3 and got[0].shape == (64, 96, 3) and got[0].dtype == np.float32 and shape == (64, 96)
    assert np.abs(got[1] - frames[2]).mean() < 0.05
    small, shape = read_video(path, stride=2, size=(32, 48))  # shrunk as read; the video's own size kept
    assert [f.shape for f in small] == [(32, 48, 3)] * 3 and shape == (64, 96)
    np.testing.assert_allclose(small[1], cv2.resize(got[1], (48, 32), interpolation=cv2.INTER_AREA), atol=1e-6)
    with pytest.raises(InputError, match="intrinsics are required"):
        load_sequences(video=path)
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"not a video at all" * 10)
    with pytest.raises(InputError, match="broken.mp4"):
        load_sequences(video=broken, intrinsics="80,80,47.5,31.5")
    with pytest.raises(InputError, match="no such video"):
        load_sequences(video=tmp_path / "missing.mp4", intrinsics="80,80,47.5,31.5")


def test_enhance_raises_contrast_of_hazy_frame():
    frames, _, _, _ = sc.sequence(1, 64, 96)
    hazy = (0.35 + 0.2 * frames[0]).astype(np.float32)  # low contrast, like veiling light
    out = enhance(hazy)
    assert out.shape == hazy.shape and out.dtype == np.float32
    assert out.std() > 1.5 * hazy.std()


def test_triplet_set(tmp_path):
    _write_frames(tmp_path / "a", n=4)
    _write_frames(tmp_path / "b", n=3)
    seqs = load_sequences(frames=tmp_path)
    ts = TripletSet(seqs, (32, 64))
    assert len(ts) == 2 + 1  # triplets never cross the boundary between sequences
    b = ts.batch([0, 2])
    assert b["raw"].shape == (2, 3, 3, 32, 64) and b["enh"].shape == (2, 3, 3, 32, 64)
    assert b["flow"].shape == (2, 2, 2, 32, 64) and b["mask"].dtype == torch.bool
    assert torch.allclose(b["K"][0, 0, 0], torch.tensor(seqs[0].K[0, 0] * 64 / 96, dtype=torch.float32))
    assert b["mask"].float().mean() > 0.5
    # the enhanced frames are held as 8-bit codes: what a batch gives is enhance()'s float32 exactly
    assert ts.enh[0].dtype == torch.uint8 and b["enh"].dtype == torch.float32
    for k, (si, t) in enumerate([ts.index[0], ts.index[2]]):
        for j in range(3):
            raw = ts.raw[si][t - 1 + j].numpy().transpose(1, 2, 0)
            assert torch.equal(b["enh"][k, j], torch.from_numpy(enhance(raw).transpose(2, 0, 1).copy()))
    with pytest.raises(InputError, match="multiples of 32"):
        TripletSet(seqs, (30, 64))


def test_frames_shrunk_as_read_give_the_same_triplets(tmp_path):
    # frames are resized to the training size as they are read (a 1080p clip held at full size as
    # float32 needs ~25 MB a frame); K stays at the files' size, and the triplets are those of before
    _, K = _write_frames(tmp_path / "seq", n=3)
    full = load_sequences(frames=tmp_path / "seq")
    small = load_sequences(frames=tmp_path / "seq", size=(32, 64))
    assert [f.shape for f in small[0].frames] == [(32, 64, 3)] * 3 and small[0].orig_size == (64, 96)
    np.testing.assert_allclose(small[0].K, K)
    a, b = TripletSet(full, (32, 64)), TripletSet(small, (32, 64))
    torch.testing.assert_close(a.K[0], b.K[0])
    torch.testing.assert_close(a.raw[0], b.raw[0])
    torch.testing.assert_close(a.flow[0], b.flow[0])
    # --intrinsics (stated at the files' size) are scaled the same way
    plain = tmp_path / "seq" / "rgb"
    a = TripletSet(load_sequences(frames=plain, intrinsics="80,80,47.5,31.5"), (32, 64))
    b = TripletSet(load_sequences(frames=plain, intrinsics="80,80,47.5,31.5", size=(32, 64)), (32, 64))
    torch.testing.assert_close(a.K[0], b.K[0])
    np.testing.assert_allclose(b.K[0][0].tolist(), [80 * 64 / 96, 0, (47.5 + 0.5) * 64 / 96 - 0.5], rtol=1e-6)


def test_dataset_intrinsics_of_frames_resized_after_rendering_and_as_read(tmp_path):
    # dataset.json states K for 64x96, the files are 32x48, training at 32x64: K goes 64x96 -> 32x48 -> 32x64
    K = _halved_after_rendering(tmp_path / "seq")
    seq = load_sequences(frames=tmp_path / "seq", size=(32, 64))[0]
    assert seq.orig_size == (32, 48)
    np.testing.assert_allclose(seq.K, load_sequences(frames=tmp_path / "seq")[0].K)
    fx = K[0, 0] / 2 * 64 / 48
    assert TripletSet([seq], (32, 64)).K[0][0, 0].item() == pytest.approx(fx, rel=1e-6)


def test_frame_folder_in_natural_order(tmp_path):
    # frame_0 ... frame_11 unpadded: a plain sort gives frame_0, frame_1, frame_10, frame_11, frame_2, ...
    imgs = [np.full((16, 24, 3), (i + 1) / 20, np.float32) for i in range(12)]
    for i, im in enumerate(imgs):
        save_image(tmp_path / "f" / f"frame_{i}.png", im)
    seq = load_sequences(frames=tmp_path / "f", intrinsics="20,20,11.5,7.5")[0]
    assert seq.stems == [f"frame_{i}" for i in range(12)]
    for got, want in zip(seq.frames, imgs):
        np.testing.assert_allclose(got, want, atol=1 / 255)
    for name in ("s10", "s2"):  # dataset folders too
        _write_frames(tmp_path / "d" / name, n=3)
    assert [s.name for s in load_sequences(frames=tmp_path / "d")] == ["s2", "s10"]


def test_dot_files_are_not_frames(tmp_path):
    _write_frames(tmp_path / "seq", n=3)
    (tmp_path / "seq" / "rgb" / "._0001.png").write_bytes(b"\x00\x05\x16\x07 AppleDouble")  # macOS resource fork
    (tmp_path / "seq" / "rgb" / ".hidden.png").write_bytes(b"")
    seq = load_sequences(frames=tmp_path / "seq")[0]
    assert seq.stems == ["0000", "0001", "0002"]


def test_frames_below_the_minimum_size_are_refused(tmp_path):
    for i in range(3):
        save_image(tmp_path / "tiny" / f"{i:04d}.png", np.full((12, 16, 3), 0.1 * (i + 1), np.float32))
    with pytest.raises(InputError, match="16x12 .* smaller than the minimum"):
        load_sequences(frames=tmp_path / "tiny", intrinsics="20,20,7.5,5.5")
    save_image(tmp_path / "tiny" / "0001.png", np.full((16, 20, 3), 0.5, np.float32), overwrite=True)
    save_image(tmp_path / "tiny" / "0000.png", np.full((16, 24, 3), 0.5, np.float32), overwrite=True)
    with pytest.raises(InputError, match="0001.png: frame size 20x16 differs from the first frame's 24x16"):
        load_sequences(frames=tmp_path / "tiny", intrinsics="20,20,7.5,5.5", size=(32, 32))


def test_implausible_intrinsics(tmp_path, recwarn):
    _write_frames(tmp_path / "plain", n=3, dataset=False)  # 64x96
    for bad in ("100,100,-5000,60", "100,100,47.5,65", "100,100,97,31.5", "100,100,-1,31.5"):
        with pytest.raises(InputError, match=r"principal point .* outside the 96x64 \(width x height\) frame"):
            load_sequences(frames=tmp_path / "plain", intrinsics=bad)
    with pytest.raises(InputError, match="swapped"):
        load_sequences(frames=tmp_path / "plain", intrinsics="100,100,31.5,80")
    for narrow_or_wide in ("1e9,1e9,47.5,31.5", "1e-6,1e-6,47.5,31.5", "80,2000,47.5,31.5"):
        with pytest.warns(UserWarning, match="field of view"):
            assert load_sequences(frames=tmp_path / "plain", intrinsics=narrow_or_wide)
    recwarn.clear()
    load_sequences(frames=tmp_path / "plain", intrinsics="80,80,47.5,31.5")
    load_sequences(frames=tmp_path / "plain", intrinsics="20,20,0,63")  # ~135 x 116 degrees, corner: plausible
    assert not [w for w in recwarn if "field of view" in str(w.message)]
    # a dataset.json's intrinsics are checked too, and the message names the file
    _write_frames(tmp_path / "seq", n=3)
    meta = json.loads((tmp_path / "seq" / "dataset.json").read_text())
    meta["intrinsics"]["cx"] = 500.0
    (tmp_path / "seq" / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="dataset.json: principal point"):
        load_sequences(frames=tmp_path / "seq")
