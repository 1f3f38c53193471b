"""`uwdepth bench` (cli/bench.py): a tiny run prints the table; bad options give one line + exit 2.

Nothing here checks a time: speed is only printed (bench/bench_priors.py)."""

from __future__ import annotations

import json

import pytest

from uwdepth.cli import bench
from uwdepth.cli.main import main


def test_bench_tiny_run_prints_table_and_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = main(["bench", "--size", "32x48", "--repeat", "1", "--methods", "rmi,mip", "--no-cold",
               "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "32x48" in text and "rmi" in text and "mip" in text and "total" in text
    data = json.loads(out.read_text())
    assert [r["method"] for r in data["rows"]] == ["rmi", "mip"]
    assert all(r["fast_ms"] > 0 and r["ref_ms"] > 0 for r in data["rows"])
    # the JSON is not overwritten without --overwrite
    assert main(["bench", "--size", "32x48", "--repeat", "1", "--methods", "rmi", "--no-cold",
                 "--no-reference", "--json", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("args,needle", [
    (["--size", "480"], "--size"),
    (["--size", "8x8"], "at least"),
    (["--methods", "nope"], "unknown method"),
    (["--repeat", "0"], ">= 1"),
])
def test_bench_bad_options(args, needle, capsys):
    assert main(["bench", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_format_table_without_reference():
    rows = [{"method": "mip", "fast_ms": 2.0, "fast_best_ms": 1.5, "ref_ms": None,
             "ref_best_ms": None, "speedup": None}]
    table = bench.format_table(rows)
    assert "mip" in table and "total" in table and "-" in table
