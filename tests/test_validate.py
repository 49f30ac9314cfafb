"""`scenegen validate` on the native layout: each kind of problem it names, on a tiny render broken on purpose,
and the CLI's cut-off after 50 problems."""
import json
import shutil

import numpy as np
import pytest

from conftest import run_cli
from scenegen import format as fmt
from scenegen.dataset import validate

TINY = ("--width", "64", "--height", "48", "--no-progress")


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("validate") / "ds"
    assert run_cli("render", "--scenes", "2", "--frames", "3", "--out", str(out), *TINY).returncode == 0
    assert validate(out).ok
    return out


def _frame(root, kind, i=1, scene="scene_0000"):
    return fmt.frame_file(fmt.scene_dir(root, scene), kind, i)


def _break(root, case):
    scene = fmt.scene_dir(root, "scene_0000")
    record = json.loads((scene / fmt.SCENE_FILE).read_text())
    if case == "usd":
        (scene / fmt.USD_FILE).unlink()
        return "scene_0000: no scene.usda"
    if case == "frames":  # a frame less on disk and in scene.json: the config asked for 3
        for kind in fmt.PASSES:
            _frame(root, kind, 2).unlink()
        record["frames"] = record["frames"][:2]
        (scene / fmt.SCENE_FILE).write_text(json.dumps(record))
        return "scene_0000: 2 frames, the config says 3"
    if case == "size":
        fmt.write_png(_frame(root, "color"), np.zeros((24, 32, 3), np.uint8))
        return "color is uint8(24, 32, 3), expected uint8(48, 64, 3)"
    if case == "dtype":
        fmt.write_png(_frame(root, "label"), fmt.read_png(_frame(root, "label")).astype(np.uint16))
        return "label is uint16(48, 64), expected uint8(48, 64)"
    if case == "class":
        label = fmt.read_png(_frame(root, "label"))
        label[label > 0] = 99
        fmt.write_png(_frame(root, "label"), label)
        return "label has unknown class ids [99]"
    if case == "instance":
        inst = fmt.read_png(_frame(root, "instance"))
        inst[inst > 0] = 77
        fmt.write_png(_frame(root, "instance"), inst)
        return "instance id 77 is not in scene.json"
    if case == "instance-class":  # scene.json says the table is a mug
        record["objects"][0]["class_id"] = 4
        (scene / fmt.SCENE_FILE).write_text(json.dumps(record))
        return "instance 1 has class ids [1], scene.json says 4"
    if case == "object-class":
        record["objects"][1]["class_id"] = 42
        (scene / fmt.SCENE_FILE).write_text(json.dumps(record))
        return f"scene_0000: object {record['objects'][1]['instance_id']} has unknown class id 42"
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["usd", "frames", "size", "dtype", "class", "instance", "instance-class",
                                  "object-class"])
def test_each_kind_of_problem_is_named(clean, tmp_path, case):
    root = tmp_path / "ds"
    shutil.copytree(clean, root)
    want = _break(root, case)
    report = validate(root)
    assert not report.ok
    assert any(want in p for p in report.problems), report.problems
    # the other scene is untouched and says nothing
    assert not any(p.startswith("scene_0001") for p in report.problems), report.problems


def test_the_command_lists_fifty_problems_then_counts_the_rest(tmp_path):
    root = tmp_path / "ds"
    assert run_cli("render", "--scenes", "2", "--frames", "30", "--out", str(root), *TINY).returncode == 0
    for scene in ("scene_0000", "scene_0001"):  # every frame's instance pass gone: 60 problems
        for i in range(30):
            _frame(root, "instance", i, scene).unlink()
    proc = run_cli("validate", str(root), "--no-progress")
    assert proc.returncode == 1
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("problem: ")]
    assert len(lines) == 50 and all("missing instance" in ln for ln in lines)
    assert "... and 10 more problems" in proc.stderr and "INVALID, 60 problems in 2 scenes" in proc.stderr
