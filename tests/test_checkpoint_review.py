"""Checkpoint files that ``predict --model``, ``restore --model`` and ``--resume`` must refuse in
one line (exit 2, no traceback, no output): the shipped completion network, malformed headers,
a folder, a foreign pickle, and a model file where a run's resume checkpoint should be."""

import pickle
from pathlib import Path

import pytest
import torch

from uwprior.errors import InputError
from uwdepth.cli.main import main
from uwdepth.refine.config import config_for
from uwdepth.refine.model import WEIGHTS_DIR, create_model, save_checkpoint
from uwdepth.refine.runs import header, save_checkpoint_file

from refine_fixtures import write_tiny_dataset

IMAGE = str(Path(__file__).resolve().parents[1] / "data_samples" / "underwater" / "rgb" / "0000.png")


def _one_line_error(capsys, rc):
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and "Traceback" not in err and ": error: " in lines[0], err
    return lines[0]


def _predict(path, out):
    return main(["predict", IMAGE, "--model", str(path), "--out", str(out), "--no-progress"])


def test_completion_checkpoint_is_refused_naming_sparse_method(tmp_path, capsys):
    out = tmp_path / "out"
    err = _one_line_error(capsys, _predict(WEIGHTS_DIR / "sparse.pt", out))
    assert "sparse-completion checkpoint" in err and "--sparse-method learned" in err
    assert not out.exists() or not any(out.iterdir())
    rc = main(["restore", IMAGE, "--model", str(WEIGHTS_DIR / "sparse.pt"), "--out", str(tmp_path / "r")])
    assert "sparse-completion checkpoint" in _one_line_error(capsys, rc)


@pytest.mark.parametrize("obj, needle", [
    ({**header("ssl-depthnet")}, "invalid train-ssl checkpoint"),
    ({"kind": "ssl-depthnet", "version": 1}, "invalid train-ssl checkpoint"),
    ({**header("ssl-depthnet"), "config": {"train": {}, "model": {}}, "depth_state": {}},
     "invalid train-ssl checkpoint"),
    ({**header("refine-depthnet"), "config": config_for("fused").to_dict(), "state_dict": {"x": 1}},
     "no state_dict"),
])
def test_malformed_checkpoints_are_one_line(tmp_path, capsys, obj, needle):
    path = tmp_path / "bad.pt"
    torch.save(obj, path)
    out = tmp_path / "out"
    assert needle in _one_line_error(capsys, _predict(path, out))
    assert not out.exists() or not any(out.iterdir())


def test_other_weights_name_the_differing_keys(tmp_path, capsys):
    path = tmp_path / "linear.pt"
    torch.save({**header("refine-depthnet"), "config": config_for("fused").to_dict(),
                "state_dict": torch.nn.Linear(3, 4).state_dict()}, path)
    err = _one_line_error(capsys, _predict(path, tmp_path / "out"))
    assert "do not match" in err and "Missing key(s)" in err


def test_folder_and_foreign_pickle(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    err = _one_line_error(capsys, _predict(run, tmp_path / "out"))
    assert "a folder" in err and "model.pt" in err
    plain = tmp_path / "plain.pt"  # a pickle of protocol 4, not torch.save: torch warns before refusing
    plain.write_bytes(pickle.dumps({"a": 1}, protocol=4))
    assert "not a" in _one_line_error(capsys, _predict(plain, tmp_path / "out"))


def test_train_resume_from_a_model_file_is_refused(tmp_path, capsys):
    data = write_tiny_dataset(tmp_path / "data", 4)
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(run / "last.pt", create_model(config_for("fused", input_size=(48, 64)))[0])
    rc = main(["train", "--data", str(data), "--out", str(run), "--resume", "--input-size", "48x64",
               "--batch", "2", "--threads", "1", "--no-progress", "--epochs", "1"])
    assert "no training state" in _one_line_error(capsys, rc)


def test_train_ssl_resume_from_a_model_file_is_refused(tmp_path):
    from uwdepth.refine.ssl.train import TrainConfig, build_models, checkpoint_dict, train

    cfg = TrainConfig(height=64, width=96, batch_size=1, steps=2)
    depth_net, pose_net = build_models(cfg)
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint_file(run / "checkpoint.pt", checkpoint_dict(depth_net, pose_net, None, cfg, 1, full=False))
    with pytest.raises(InputError, match="no training state"):
        train(None, cfg, run, resume=True, progress=False)


def test_predicting_with_a_train_ssl_resume_checkpoint_warns_to_use_model_pt(tmp_path):
    """train-ssl's checkpoint.pt keeps the running BatchNorm averages of the last batches (its
    model.pt has them recomputed); predicting with it was silent."""
    from uwdepth.refine.infer import Predictor
    from uwdepth.refine.ssl.train import TrainConfig, build_models, checkpoint_dict

    cfg = TrainConfig(height=64, width=96, batch_size=1, steps=2)
    depth_net, pose_net = build_models(cfg)
    opt = torch.optim.Adam(list(depth_net.parameters()) + list(pose_net.parameters()), lr=1e-4)
    save_checkpoint_file(tmp_path / "checkpoint.pt", checkpoint_dict(depth_net, pose_net, opt, cfg, 1, full=True))
    save_checkpoint_file(tmp_path / "model.pt", checkpoint_dict(depth_net, pose_net, opt, cfg, 1, full=False))
    with pytest.warns(UserWarning, match="model.pt holds the network to predict with"):
        Predictor(tmp_path / "checkpoint.pt")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Predictor(tmp_path / "model.pt")


def test_prediction_json_names_the_model_path_of_a_users_checkpoint(tmp_path, capsys):
    """The JSON's ``model`` was only the file name (``model.pt``), the same for every run; a
    user's checkpoint is now also named by its path (the shipped default by its name only)."""
    import json

    img = "data_samples/underwater/rgb/0000.png"
    run = tmp_path / "runA"
    run.mkdir()
    save_checkpoint(run / "model.pt", create_model(config_for("prior"))[0])
    assert main(["predict", img, "--model", str(run / "model.pt"), "--out", str(tmp_path / "o1")]) == 0
    assert main(["predict", img, "--out", str(tmp_path / "o2")]) == 0
    capsys.readouterr()
    mine = json.loads((tmp_path / "o1" / "0000_depth.json").read_text())
    shipped = json.loads((tmp_path / "o2" / "0000_depth.json").read_text())
    assert mine["model"] == "model.pt" and mine["model_path"] == str(run / "model.pt")
    assert shipped["model"] == "fused.pt" and "model_path" not in shipped
