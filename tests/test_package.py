"""Package-level contracts: uwprior never needs torch; the console script and registry are sound."""

import importlib
import pkgutil
import subprocess
import sys

import uwprior


def test_uwprior_imports_without_torch():
    code = (
        "import sys\n"
        "class Block:\n"  # any 'import torch' raises ImportError (sys.modules stays clean for scipy)
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ImportError('torch blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import importlib, pkgutil, uwprior\n"
        "for m in pkgutil.walk_packages(uwprior.__path__, 'uwprior.'):\n"
        "    importlib.import_module(m.name)\n"
        "assert 'torch' not in sys.modules\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_every_registered_method_resolves():
    for name in uwprior.METHODS:
        fn = uwprior.get_method(name)
        assert callable(fn) and fn.__doc__, name


def test_generic_names_are_namespaced():
    import uwdepth.cli
    import uwdepth.refine

    assert uwdepth.cli.__name__ == "uwdepth.cli" and uwdepth.refine.__name__ == "uwdepth.refine"
    top = {m.name for m in pkgutil.iter_modules() if m.name in ("cli", "refine")}
    # only importable as top-level names when running from the repository root, never installed
    for name in top:
        spec = importlib.util.find_spec(name)
        assert spec is None or "site-packages" not in (spec.origin or "")


def test_console_script_help():
    r = subprocess.run([sys.executable, "-m", "uwdepth.cli.main", "--help"], capture_output=True, text=True)
    assert r.returncode == 0
    for sub in ("prior", "inspect", "evaluate", "bench"):
        assert sub in r.stdout


def _tracked_text_files():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(["git", "ls-files", "*.py", "*.md", "*.sh", "*.toml", ".ci/*"], cwd=root,
                       capture_output=True, text=True)
    if r.returncode != 0:  # not a git checkout (e.g. an sdist): nothing to check
        return []
    return [root / f for f in r.stdout.split()]


def test_papers_are_cited_by_name_and_no_machine_paths():
    """A reader has no numbered seed document and no /work folder: cite papers by name (README
    References) and reach data outside the repository as ../shared/... or an argument."""
    bad = []
    for f in _tracked_text_files():
        text = f.read_text(errors="replace").lower()
        # spelled in pieces so that this file does not match itself
        for needle in ("seed " + "000", "seed " + "001", "/" + "work/"):
            if needle in text:
                bad.append(f"{f.name}: {needle!r}")
    assert not bad, bad


def test_priors_take_smooth_and_the_deprecated_refine_alias():
    import inspect

    import numpy as np
    import pytest

    img = np.random.default_rng(0).random((32, 40, 3)).astype(np.float32)
    for name in uwprior.METHODS:
        params = inspect.signature(uwprior.get_method(name)).parameters
        assert "refine" not in params, name
        if "smooth" not in params:
            continue
        with pytest.warns(DeprecationWarning, match="smooth"):
            old = uwprior.estimate(img, name, refine="fast")
        np.testing.assert_array_equal(old.depth, uwprior.estimate(img, name, smooth="fast").depth)
    with pytest.raises(uwprior.InputError, match="smooth= only"):
        uwprior.estimate(img, "udcp", refine="fast", smooth="fast")
