"""The prepared GPU run (refine/weights/train_gpu.py) imports the project from the checkout
without pip, and renders the CPU recipe's mix at scale in chunks of new seeds. (Its whole path
runs on a CPU with ``--smoke``, about 40 s: not part of the suite.)"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("train_gpu", ROOT / "refine" / "weights" / "train_gpu.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_linked_package_imports_the_checkout(tmp_path):
    path = _module().link_package()
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import uwdepth.refine.train, uwdepth.cli.main, uwprior; "
            "print(uwdepth.refine.train.__file__); print(uwprior.__file__)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    # the installed uwdepth is on the path too: check where the modules come from
    r = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    files = r.stdout.split()
    assert files[0].startswith(str(path)) and files[1].startswith(str(path))
    assert Path(files[0]).resolve() == (ROOT / "refine" / "train.py").resolve()


def test_render_jobs_keep_the_mix_with_new_seeds(tmp_path):
    mod = _module()
    jobs = mod.render_jobs(tmp_path / "data", tmp_path / "inair", chunks=4, scale=1.0)
    assert len(jobs) == 4 * len(mod.MIX)
    seeds = [kw["seed"] for _, kw in jobs]
    assert len(set(seeds)) == len(seeds) and min(seeds) >= 1000  # not the CPU recipe's seeds 1-12
    total = {name: sum(kw["n"] for out, kw in jobs if Path(out).name.startswith(name + "_")) for name, _, _ in mod.MIX}
    assert all(abs(total[name] - n) <= 4 for name, _, n in mod.MIX), total  # rounding per chunk
    survey = [kw for out, kw in jobs if "survey" in out]
    assert all(kw["n"] % 2 == 0 and kw["mode"] == "survey" for kw in survey)  # two views per scene
    assert all(kw["rgbd_dir"].startswith(str(tmp_path / "inair")) for out, kw in jobs if "rgbd" in out)


def test_train_command_is_the_shipped_recipe_and_parses(tmp_path):
    """The GPU runs train the shipped recipe (coordinates, the scale-and-shift-invariant terms),
    optionally with --roll, and the command line is one `uwdepth train` accepts."""
    from uwdepth.cli.main import build_parser

    mod = _module()
    cmd = mod.train_command([tmp_path / "a", tmp_path / "b"], tmp_path / "run", epochs=3, steps=5, batch=8,
                            lr=5e-4, seed=1, workers=2, keep=1, device="cuda", roll="0.5:30")
    assert cmd[3] == "train"
    args = build_parser().parse_args(cmd[3:])
    assert args.coords and args.variant == "fused" and args.roll == "0.5:30" and args.seed == 1
    assert sorted(args.loss_weight) == ["grad=15", "ssi=30"]
    assert mod.ROLL == "0.5:30"  # the shipped recipe's roll is the script's default
    assert "--roll" not in mod.train_command([tmp_path], tmp_path / "r", epochs=1, steps=1, batch=8, lr=5e-4,
                                             seed=0, workers=0, keep=1, device="cpu")
