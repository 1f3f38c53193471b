"""data_samples/README.md says what the bundled dataset.json files hold."""

import json

from conftest import SAMPLES


def test_readme_says_which_dataset_json_has_a_depth_scale():
    metas = {p.parent.relative_to(SAMPLES).as_posix(): json.loads(p.read_text())
             for p in sorted(SAMPLES.rglob("dataset.json"))}
    assert {"inair", "underwater", "synthetic/procedural", "synthetic/rgbd", "synthetic/sequence"} <= set(metas)
    assert sorted(k for k, m in metas.items() if "depth_scale" in m) == ["inair"]
    assert metas["inair"]["depth_scale"] == 5000
    assert all("depth_units" in m and "depth_format" in m for m in metas.values())
    text = " ".join((SAMPLES / "README.md").read_text().split())
    assert "`dataset.json` with `depth_scale`" not in text  # not every folder has one
    assert "only `inair/` has a `depth_scale` (5000: its uint16 PNG value / 5000 = metres)" in text
