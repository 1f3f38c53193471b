"""Tests for the flicker metric (uwprior.metrics) and temporally consistent depth (uwprior.temporal),
on sequences rendered with exact depth and poses (uwprior.synth.sequence)."""

import json

import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.metrics import (dis_flow, flow_correspondence, pair_flicker, pose_correspondence,
                             sequence_flicker)
from uwprior.temporal import (TemporalWindow, VideoDepth, default_camera, forward_pose, relative_pose, robust_affine,
                              transfer_depth, warp_depth)

JITTER = np.array([1.0, 1.12, 0.93, 1.05, 0.97])


@pytest.fixture(scope="module")
def seq():
    from uwprior.synth.sequence import render_sequence

    fr = list(render_sequence(3, len(JITTER), (60, 80), water="IB", effects="none"))
    return {"gt": [f["depth"] for f in fr], "rgb": [f["rgb"] for f in fr],
            "poses": np.stack([f["pose"] for f in fr]), "K": fr[0]["camera"].K}


def test_truth_has_no_flicker_and_jitter_gives_the_expected_value(seq):
    g, P, K = seq["gt"], seq["poses"], seq["K"]
    truth = sequence_flicker(g, g, poses=P, K=K, kind="metric")
    assert truth["correspondence"] == "pose" and truth["n_pairs"] == len(g) - 1
    assert truth["flicker"] < 0.005
    # per-frame scale s_k: each pair scores |s_{k+1} / s_k - 1| (up to the interpolation floor)
    jit = sequence_flicker([d * s for d, s in zip(g, JITTER)], g, poses=P, K=K, kind="metric")
    np.testing.assert_allclose(jit["per_pair"], np.abs(JITTER[1:] / JITTER[:-1] - 1), atol=0.005)


def test_relative_sequence_gets_one_scale_and_a_constant_map_is_not_perfect(seq):
    g, P, K = seq["gt"], seq["poses"], seq["K"]
    # one affine map for the whole sequence is undone exactly; per-frame scales are not
    rel = sequence_flicker([0.1 * d + 0.3 for d in g], g, poses=P, K=K)
    assert rel["flicker"] < 0.005 and rel["scale"] == pytest.approx(10.0, rel=1e-6)
    const = sequence_flicker([np.ones_like(d) for d in g], g, poses=P, K=K)
    assert const["flicker"] > 5 * rel["flicker"] and const["flicker"] > 0.005


def test_pose_correspondence_matches_a_pixel_by_pixel_projection(seq):
    g, P, K = seq["gt"], seq["poses"], seq["K"]
    mx, my, ratio, valid = pose_correspondence(g[0], g[1], K, P[0], P[1])
    assert valid.mean() > 0.5
    for i, j in [(10, 20), (30, 40), (50, 70)]:
        z = float(g[0][i, j])
        p_cam = z * np.linalg.inv(K) @ np.array([j, i, 1.0])
        p_world = P[0][:3, :3] @ p_cam + P[0][:3, 3]
        q = P[1][:3, :3].T @ (p_world - P[1][:3, 3])
        u, v = K[0, 0] * q[0] / q[2] + K[0, 2], K[1, 1] * q[1] / q[2] + K[1, 2]
        assert mx[i, j] == pytest.approx(u, abs=1e-6) and my[i, j] == pytest.approx(v, abs=1e-6)
        if valid[i, j]:
            assert ratio[i, j] == pytest.approx(z / q[2], rel=1e-9)


def test_flow_correspondence_on_a_shifted_texture():
    rng = np.random.default_rng(0)
    from scipy.ndimage import gaussian_filter

    tex = gaussian_filter(rng.random((80, 110)), 1.5)
    tex = (tex - tex.min()) / np.ptp(tex)
    a, b = tex[:, 5:105], tex[:, 2:102]  # b = a moved 3 px to the right
    mx, my, valid = flow_correspondence(a, b)
    v, u = np.mgrid[0:80, 0:100]
    inner = valid & (u > 10) & (u < 90) & (v > 10) & (v < 70)
    assert inner.sum() > 0.5 * 60 * 80
    assert np.median(mx[inner] - u[inner]) == pytest.approx(3.0, abs=0.3)
    assert np.median(np.abs(my[inner] - v[inner])) < 0.3
    assert dis_flow(a, b).shape == (80, 100, 2)
    # the full-resolution preset finds the same shift; an unknown preset is refused
    fx, _, fvalid = flow_correspondence(a, b, preset="full")
    finner = fvalid & (u > 10) & (u < 90) & (v > 10) & (v < 70)
    assert finner.sum() > 0.5 * 60 * 80 and np.median(fx[finner] - u[finner]) == pytest.approx(3.0, abs=0.3)
    assert not np.array_equal(dis_flow(a, b, preset="full"), dis_flow(a, b))
    with pytest.raises(ValueError, match="preset"):
        dis_flow(a, b, preset="fast")
    # flow flicker of a map that moves with the texture is ~0, of a rescaled one the scale change
    d = 1.0 + tex
    assert pair_flicker(d[:, 5:105], d[:, 2:102], mx, my, valid) < 0.02


def test_flicker_needs_a_correspondence_and_two_frames(seq):
    with pytest.raises(InputError):
        sequence_flicker(seq["gt"][:1], seq["gt"][:1], poses=seq["poses"][:1], K=seq["K"])
    with pytest.raises(InputError):
        sequence_flicker(seq["gt"], seq["gt"])


def test_robust_affine_is_exact_and_symmetric():
    rng = np.random.default_rng(1)
    x = rng.random(1000)
    s, t = robust_affine(x, 2.5 * x - 0.4)
    assert s == pytest.approx(2.5) and t == pytest.approx(-0.4)
    s2, t2 = robust_affine(2.5 * x - 0.4, x)
    assert s * s2 == pytest.approx(1.0)
    assert robust_affine(np.ones(10), x[:10])[0] == 0.0


def test_video_depth_removes_per_frame_scale_jitter(seq):
    g, P, K, rgbs = seq["gt"], seq["poses"], seq["K"], seq["rgb"]
    raw = [0.1 * d * s for d, s in zip(g, JITTER)]  # relative depth with a per-frame gain
    vd = VideoDepth()
    out = [vd(rgb, d) for rgb, d in zip(rgbs, raw)]
    np.testing.assert_allclose(out[0], raw[0], rtol=1e-6)  # frame 0 keeps its scale
    before = sequence_flicker(raw, g, poses=P, K=K)["flicker"]
    after = sequence_flicker(out, g, poses=P, K=K)["flicker"]
    assert after < 0.6 * before
    assert len(vd.records) == len(g) and np.isnan(vd.records[0]["flicker_raw"])
    assert all(r["flicker_out"] < r["flicker_raw"] for r in vd.records[1:])
    smooth = VideoDepth(smooth=0.3)
    assert all(np.all(smooth(rgb, d) >= 1e-4) for rgb, d in zip(rgbs, raw))
    s = smooth.summary()
    assert s["temporal_smooth"] == 0.3 and s["flicker_out"] < s["flicker_raw"]
    with pytest.raises(ValueError):
        VideoDepth(smooth=1.0)


def _true_motion(P, j, k):
    """camera j -> camera k (X_k = R X_j + t) from camera-to-world poses"""
    T = np.linalg.inv(P[k]) @ P[j]
    return T[:3, :3], T[:3, 3]


def test_relative_pose_and_transfer_recover_the_rendered_camera_motion(seq):
    # exact correspondences (frame 1's pixels in frame 0, from the ground truth and the poses):
    # PnP on frame 0's depth gives the rendered motion, and moving frame 0's depth by it gives
    # frame 1's depth, which the flow-only warp does not
    g, P, K = seq["gt"], seq["poses"], seq["K"]
    mx, my, _, valid = pose_correspondence(g[1], g[0], K, P[1], P[0])
    R_true, t_true = _true_motion(P, 0, 1)
    assert np.linalg.norm(t_true) > 0.01  # the camera moves
    for unit in (1.0, 0.1):  # metres, or a relative depth in another unit: t comes in that unit
        R, t, inliers = relative_pose(unit * g[0], mx, my, valid, K.tolist())  # any 3x3 array-like
        assert inliers > 0.9
        np.testing.assert_allclose(R, R_true, atol=2e-3)
        np.testing.assert_allclose(t, unit * t_true, atol=unit * 2e-3 + 1e-9)
        moved = transfer_depth(unit * g[0], mx, my, R, t, K)
        rel = np.abs(moved - unit * g[1])[valid] / (unit * g[1][valid])
        flow_only = np.abs(warp_depth(unit * g[0], mx, my, valid)[0] - unit * g[1])[valid] / (unit * g[1][valid])
        assert np.median(rel) < 2e-3 and np.median(flow_only) > 5 * np.median(rel)
        got, pose = warp_depth(unit * g[0], mx, my, valid, K)
        assert pose is not None
        np.testing.assert_allclose(got, moved)


def test_forward_pose_recovers_the_rendered_camera_motion(seq):
    # frame 0's pixels where they land in frame 1 (what frame 0 + forward flow gives): PnP on
    # frame 0's own depth gives the motion 0 -> 1 in the depth's unit, the same as relative_pose
    g, P, K = seq["gt"], seq["poses"], seq["K"]
    px, py, _, valid = pose_correspondence(g[0], g[1], K, P[0], P[1])
    R_true, t_true = _true_motion(P, 0, 1)
    for unit in (1.0, 0.1):
        R, t, inliers = forward_pose(unit * g[0], px, py, valid, K)
        assert inliers > 0.9
        np.testing.assert_allclose(R, R_true, atol=2e-3)
        np.testing.assert_allclose(t, unit * t_true, atol=unit * 2e-3 + 1e-9)
    assert forward_pose(g[0], px, py, np.zeros_like(valid), K) is None


def test_relative_pose_needs_enough_points(seq):
    g, P, K = seq["gt"], seq["poses"], seq["K"]
    mx, my, _, valid = pose_correspondence(g[1], g[0], K, P[1], P[0])
    few = np.zeros_like(valid)
    few.flat[np.flatnonzero(valid)[:20]] = True
    assert relative_pose(g[0], mx, my, few, K) is None
    d, pose = warp_depth(g[0], mx, my, few, K)  # falls back to the flow-only warp
    assert pose is None
    np.testing.assert_allclose(d, warp_depth(g[0], mx, my, few)[0])
    K60 = default_camera(240, 320)
    assert K60[0, 0] == pytest.approx(160 / np.tan(np.radians(30))) and K60[0, 2] == 159.5


def test_video_depth_with_the_camera_follows_the_motion(seq):
    # per-frame gain jitter on the true depth, real DIS flow: with the camera the chained alignment
    # compares each frame with the previous one moved by the camera, so it also keeps the true depth
    # change, and flickers less than the flow-only chain
    g, P, K, rgbs = seq["gt"], seq["poses"], seq["K"], seq["rgb"]
    raw = [np.where(d > 0, 0.1 * d * s, 1e-4) for d, s in zip(g, JITTER)]
    flicker = {}
    for name, cam in (("flow", None), ("camera", K)):
        vd = VideoDepth(K=cam, leak=0.0, leak_shift=0.0)
        out = [vd(rgb, d) for rgb, d in zip(rgbs, raw)]
        flicker[name] = sequence_flicker(out, g, poses=P, K=K)["flicker"]
        assert all(r["pose"] == (cam is not None) for r in vd.records[1:])
    before = sequence_flicker(raw, g, poses=P, K=K)["flicker"]
    assert flicker["camera"] < 0.3 * before and flicker["camera"] < 0.7 * flicker["flow"]


def test_temporal_window_is_the_mean_of_warped_neighbours():
    # a static textured frame (flow 0): output k is exactly the mean of frames k-1, k, k+1 where they
    # agree within WINDOW_AGREE, the ends average over the frames they have, and a pixel whose
    # neighbour disagrees by more keeps its own value
    import cv2

    rng = np.random.default_rng(0)
    rgb = cv2.GaussianBlur(rng.random((48, 64, 3)).astype(np.float32), (0, 0), 1.5)
    rgb = (rgb - rgb.min()) / np.ptp(rgb)
    depth = [np.full((48, 64), 1.0, np.float32) + 0.05 * rng.standard_normal((48, 64)).astype(np.float32)
             for _ in range(5)]
    depth[2][10, 10] = 5.0  # an outlier: neighbours disagree by far more than 50 %
    win = TemporalWindow(1, agree=0.5)
    got = []
    for k, d in enumerate(depth):
        ready = win.push(rgb, d)
        assert [i for i, _ in ready] == ([k - 1] if k >= 1 else [])  # one frame late
        got += ready
    got += win.flush()
    assert [i for i, _ in got] == list(range(5))
    valid = flow_correspondence(rgb, rgb)[2]
    assert valid.mean() > 0.9
    out = [o for _, o in got]
    m = valid.copy()
    m[10, 10] = False
    np.testing.assert_allclose(out[2][m], ((depth[1] + depth[2] + depth[3]) / 3)[m], atol=2e-3)
    np.testing.assert_allclose(out[0][valid], ((depth[0] + depth[1]) / 2)[valid], atol=2e-3)
    assert out[2][10, 10] == pytest.approx(5.0)
    assert np.std(out[2][m] - 1) < 0.7 * np.std(depth[2][m] - 1)  # the noise falls as ~1/sqrt(3)
    assert len(win.records) == 5 and np.isnan(win.records[0]["flicker_out"])
    # radius 0 passes frames through unchanged
    w0 = TemporalWindow(0)
    for k in range(3):  # every frame, not only the first (a later one needs the frame before it)
        np.testing.assert_array_equal(w0.push(rgb, depth[k])[0][1], np.maximum(depth[k], 1e-4))
    assert len(w0.records) == 3 and np.isfinite(w0.records[2]["flicker_out"])
    with pytest.raises(ValueError):
        TemporalWindow(-1)


def test_temporal_window_lowers_flicker_of_a_noisy_sequence(seq):
    # relative depth with per-pixel noise independent between frames: the window over moving-camera
    # frames (real flow) lowers the pose-based flicker and keeps the depth
    g, P, K, rgbs = seq["gt"], seq["poses"], seq["K"], seq["rgb"]
    rng = np.random.default_rng(1)
    raw = [np.where(d > 0, 0.1 * d * (1 + 0.05 * rng.standard_normal(d.shape)), 1e-4).astype(np.float32)
           for d in g]
    after = {}
    for name, cam in (("flow", None), ("camera", K)):
        vd, win = VideoDepth(K=cam), TemporalWindow(1, K=cam)
        out = []
        for rgb, d in zip(rgbs, raw):
            out += [o for _, o in win.push(rgb, vd(rgb, d), vd.last_flows)]
        out += [o for _, o in win.flush()]
        after[name] = sequence_flicker(out, g, poses=P, K=K)["flicker"]
    before = sequence_flicker(raw, g, poses=P, K=K)["flicker"]
    # the camera's motion makes the neighbours' warped depth agree with the frame's own
    assert after["flow"] < 0.85 * before and after["camera"] < 0.7 * after["flow"]


def test_predict_default_window_matches_the_library():
    from uwdepth.cli import predict
    from uwprior import temporal

    assert predict.WINDOW_RADIUS == temporal.WINDOW_RADIUS
    # write_video's own default (a literal there too, so that importing it stays light)
    import inspect

    from uwdepth.cli.outputs import write_video

    assert inspect.signature(write_video).parameters["temporal_window"].default == temporal.WINDOW_RADIUS


def test_predict_sequence_and_evaluate_report_flicker(tmp_path, capsys):
    from uwdepth.cli.main import main

    data = tmp_path / "seq"
    assert main(["simulate", "--sequence", "3", "--size", "48x64", "--seed", "9", "--effects", "none",
                 "--out", str(data)]) == 0
    out = tmp_path / "pred"
    assert main(["predict", "--sequence", str(data), "--temporal-smooth", "--frames", "--out", str(out),
                 "--no-progress"]) == 0
    meta = json.loads((out / "seq_depth.json").read_text())
    assert meta["frames"] == 3 and meta["temporal_smooth"] == 0.3 and meta["flicker_out"] is not None
    from uwdepth.cli import predict

    assert meta["temporal_window"] == predict.WINDOW_RADIUS == 2
    # the camera of the motion model: the dataset folder's intrinsics (default --temporal-motion)
    intr = json.loads((data / "dataset.json").read_text())["intrinsics"]
    assert meta["temporal_motion"] == "camera" and meta["camera"]["from"] == "dataset.json"
    assert meta["camera"]["fx"] == pytest.approx(intr["fx"]) and meta["camera"]["cy"] == pytest.approx(intr["cy"])
    assert (out / "seq_consistency.png").stat().st_size > 0 and (out / "seq_depth.mp4").is_file()
    assert len(list((out / "seq_depth").glob("*.npy"))) == 3
    assert main(["predict", "--sequence", str(data), "--temporal-smooth", "1.5", "--out",
                 str(tmp_path / "p2"), "--no-progress"]) == 2
    assert "--temporal-smooth" in capsys.readouterr().err
    assert main(["predict", "--out", str(tmp_path / "p3")]) == 2
    # the rgb/ folder alone finds the same dataset.json; --intrinsics overrides it; flow = no camera
    assert main(["predict", "--sequence", str(data / "rgb"), "--intrinsics", "50,51,30,20", "--out",
                 str(tmp_path / "p4"), "--no-progress"]) == 0
    cam = json.loads((tmp_path / "p4" / "rgb_depth.json").read_text())["camera"]
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"], cam["from"]) == (50, 51, 30, 20, "--intrinsics")
    assert main(["predict", "--sequence", str(data / "rgb"), "--temporal-motion", "flow", "--out",
                 str(tmp_path / "p5"), "--no-progress"]) == 0
    meta5 = json.loads((tmp_path / "p5" / "rgb_depth.json").read_text())
    assert meta5["temporal_motion"] == "flow" and "camera" not in meta5
    ev = tmp_path / "ev"
    assert main(["evaluate", "--data", str(data), "--methods", "row,constant", "--out", str(ev)]) == 0
    res = json.loads((ev / "seq" / "results.json").read_text())
    t = res["temporal"]
    assert t["ground_truth"] < 0.01 and set(t["methods"]) == {"row", "constant"}
    assert t["methods"]["constant"]["flicker"] > t["ground_truth"]
    assert "Temporal consistency" in (ev / "seq" / "results.md").read_text()


def test_video_camera_sources(tmp_path):
    from uwdepth.cli.outputs import video_camera

    plain = tmp_path / "frames"
    plain.mkdir()
    K, src = video_camera(plain, 240, 320)
    assert src.startswith("default") and K[0, 0] == pytest.approx(160 / np.tan(np.radians(30)))
    ds = tmp_path / "ds"
    (ds / "rgb").mkdir(parents=True)
    (ds / "dataset.json").write_text(json.dumps({"intrinsics": {"fx": 100, "fy": 100, "cx": 79.5, "cy": 59.5,
                                                                "width": 160, "height": 120}}))
    K, src = video_camera(ds, 240, 320)  # frames twice the size of the intrinsics: scaled
    assert src == "dataset.json" and K[0, 0] == 200 and K[0, 2] == pytest.approx(159.5)
    assert video_camera(ds / "rgb", 240, 320)[1] == "dataset.json"
    (ds / "dataset.json").write_text("{not json")
    assert video_camera(ds, 240, 320)[1].startswith("default")  # a broken file: the default


def test_predict_sequence_refuses_gray_frames_unless_replicate(tmp_path, capsys):
    import cv2

    from uwdepth.cli.main import main

    seq = tmp_path / "seq"
    seq.mkdir()
    g = (np.random.default_rng(0).random((40, 56)) * 255).astype(np.uint8)
    for i in range(2):
        cv2.imwrite(str(seq / f"{i:03d}.png"), g)
    out = tmp_path / "o"
    assert main(["predict", "--sequence", str(seq), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "gray" in err and not list(out.glob("*_depth.mp4"))
    assert main(["predict", "--sequence", str(seq), "--out", str(out), "--no-progress",
                 "--gray", "replicate", "--overwrite"]) == 0


def test_flow_flicker_scores_only_ground_truth_within_max_depth():
    from scipy.ndimage import gaussian_filter

    tex = gaussian_filter(np.random.default_rng(0).random((80, 110)), 1.5)
    tex = (tex - tex.min()) / np.ptp(tex)
    rgbs = [tex[:, 5:105], tex[:, 2:102]]          # the scene moves 3 px right
    gts = [1.0 + 5.0 * t for t in rgbs]             # 1-6 m
    preds = [gts[0].copy(), np.where(gts[1] > 4.0, 2.0 * gts[1], gts[1])]   # wrong only beyond 4 m
    r = sequence_flicker(preds, gts, rgbs=rgbs, kind="metric", max_depth=4.0)
    assert r["correspondence"] == "flow" and r["flicker"] < 0.02
    assert sequence_flicker(preds, gts, rgbs=rgbs, kind="metric")["flicker"] > 0.05


def test_pixels_clipped_to_min_depth_do_not_make_the_flicker(seq):
    # a relative prediction whose sequence fit puts a few pixels below 0: clipped to 1 mm they
    # would be divided by 1 mm; they are left out, the rest scores as the exact depth does
    preds = [g.copy() for g in seq["gt"]]
    for k, p in enumerate(preds):
        p[5:8, 5:8] = -50.0 * (k + 1)     # far below anything the fit can map above 0
    r = sequence_flicker(preds, seq["gt"], poses=seq["poses"], K=seq["K"], kind="relative")
    assert r["flicker"] < 0.1   # with them: > 1 (a clipped pixel beside unclipped ones, / 1 mm)


def test_evaluate_sequence_with_a_skipped_frame_says_its_pairs_span_the_gap(tmp_path):
    """A frame left out (no valid depth, on_invalid="skip") joins its neighbours into one pair over
    a longer baseline: the temporal note says so, and the pair count drops by one."""
    from uwdepth.cli.main import main
    from uwprior.evaluation import evaluate, prior_methods
    from uwprior.io import open_dataset

    data = tmp_path / "seq"
    assert main(["simulate", "--sequence", "4", "--size", "48x64", "--seed", "9", "--effects", "none",
                 "--out", str(data)]) == 0
    full = evaluate(str(data), prior_methods(["row"]), progress=False)
    assert full.temporal["methods"]["row"]["n_pairs"] == 3 and "skipped frame" not in full.temporal["note"]
    ds = open_dataset(str(data))
    path = ds.depth_paths[ds.stems[1]]
    import tifffile

    tifffile.imwrite(path, np.zeros_like(tifffile.imread(path)))
    rep = evaluate(str(data), prior_methods(["row"]), on_invalid="skip", progress=False)
    assert [r["image"] for r in rep.skipped] == [ds.stems[1]] and rep.n_images == 3
    assert rep.temporal["methods"]["row"]["n_pairs"] == 2
    assert "1 of 2 pairs span a skipped frame" in rep.temporal["note"]


def test_consistency_figure_labels_say_which_way_is_far_and_the_flicker_unit(tmp_path, monkeypatch):
    import uwprior.figures as figures
    from uwprior.temporal import consistency_figure

    records = [{"median_raw": 1.0 + 0.1 * k, "median_out": 1.0, "flicker_raw": 0.05, "flicker_out": 0.01}
               for k in range(4)]
    labels = []
    orig = figures._save
    monkeypatch.setattr(figures, "_save", lambda fig, *a, **k: (labels.extend(ax.get_ylabel() for ax in fig.axes),
                                                               orig(fig, *a, **k))[1])
    consistency_figure(records, tmp_path / "c.png")
    depth, flicker = labels
    assert "relative depth" in depth and "larger = farther" in depth
    assert "|ΔD|/D" in flicker and "fraction" in flicker
    assert (tmp_path / "c.png").stat().st_size > 0
