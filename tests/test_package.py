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
