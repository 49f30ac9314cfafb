"""`scenegen render` / `scenegen validate` end to end, in subprocesses, on tiny datasets."""
import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest

from conftest import ROOT, SCENEGEN, run_cli, tree_digest
from scenegen import format as fmt
from scenegen.dataset import validate
from scenegen.layouts import open_dataset

TINY = ["--width", "64", "--height", "48", "--no-progress"]


def test_render_then_read_back_and_validate(tmp_path):
    out = tmp_path / "ds"
    proc = run_cli("render", "--scenes", "2", "--frames", "100", "--out", str(out), "--workers", "2", *TINY)
    assert proc.returncode == 0, proc.stderr
    assert "wrote 200 frames (2 scenes)" in proc.stdout and "frames/s" in proc.stdout and "GB" in proc.stdout
    ds = open_dataset(out)
    assert ds.splits == {"train": ["scene_0000"], "test": ["scene_0001"]}
    np.testing.assert_allclose(ds.K, [[70, 0, 32], [0, 70, 24], [0, 0, 1]])
    assert [c["name"] for c in ds.classes][:3] == ["background", "table", "monitor"]
    for scene in ds.scenes():
        assert len(scene) == 100 and scene.poses.shape == (100, 4, 4)
        seen = set()
        for i in range(len(scene)):
            f = scene.frame(i)
            assert f.color.shape == (48, 64, 3) and f.depth.dtype == np.float32
            assert np.array_equal(f.label > 0, f.depth > 0)
            seen |= set(np.unique(f.label).tolist())
        assert {o.class_id for o in scene.objects} <= seen  # every object's class shows up in its video
    assert validate(out).ok
    proc = run_cli("validate", str(out), "--no-progress")
    assert proc.returncode == 0 and "OK, 2 scenes, 200 frames" in proc.stdout


def test_validate_reports_corruption(tmp_path):
    out = tmp_path / "ds"
    assert run_cli("render", "--scenes", "1", "--frames", "2", "--out", str(out), *TINY).returncode == 0
    label = fmt.frame_file(fmt.scene_dir(out, "scene_0000"), "label", 1)
    bad = fmt.read_png(label)
    bad[fmt.read_png(fmt.frame_file(fmt.scene_dir(out, "scene_0000"), "depth", 1)) == 0] = 3
    fmt.write_png(label, bad)
    fmt.frame_file(fmt.scene_dir(out, "scene_0000"), "instance", 0).unlink()
    proc = run_cli("validate", str(out), "--no-progress")
    assert proc.returncode == 1
    assert "frame 0: missing instance" in proc.stderr and "label and depth disagree" in proc.stderr


def test_same_seed_same_bytes_whatever_the_workers_other_seed_differs(tmp_path):
    args = ["render", "--scenes", "3", "--frames", "3", *TINY]
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert run_cli(*args, "--out", str(a), "--workers", "1").returncode == 0
    assert run_cli(*args, "--out", str(b), "--workers", "2").returncode == 0
    assert run_cli(*args, "--out", str(c), "--seed", "1").returncode == 0
    da, db, dc = tree_digest(a), tree_digest(b), tree_digest(c)
    assert da == db and len(da) == 1 + 3 * (2 + 4 * 3)  # dataset.json; per scene scene.json, scene.usda, 4 passes
    assert da.keys() == dc.keys()
    differ = [k for k in da if da[k] != dc[k]]
    assert "dataset.json" in differ and len(differ) > 30


def test_killed_run_resumes_to_identical_bytes(tmp_path):
    args = ["render", "--scenes", "3", "--frames", "30", "--width", "160", "--height", "120", "--no-progress",
            "--workers", "1"]
    ref, out = tmp_path / "ref", tmp_path / "out"
    assert run_cli(*args, "--out", str(ref)).returncode == 0
    proc = subprocess.Popen([*SCENEGEN, *args, "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    partial = out / "scenes" / ".scene_0001.partial" / "color"
    deadline = time.time() + 120
    while time.time() < deadline and not (partial.is_dir() and len(os.listdir(partial)) >= 3):
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 60  # the workers, in the same process group, are gone too: wait until none is left
    while time.time() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    assert (out / "scenes" / "scene_0000").is_dir() and not (out / "scenes" / "scene_0001").exists()
    assert not (out / "dataset.json").exists()
    resumed = run_cli(*args, "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr
    assert "(2 scenes, 1 already there)" in resumed.stdout
    assert tree_digest(out) == tree_digest(ref)
    again = run_cli(*args, "--out", str(out))
    assert again.returncode == 0 and "nothing to do" in again.stdout


BAD = [
    (["--scenes", "0"], "--scenes must be a positive integer"),
    (["--frames", "-2"], "--frames must be a positive integer"),
    (["--width", "0"], "--width must be a positive integer"),
    (["--height", "-48"], "--height must be a positive integer"),
    (["--gl", "vulkan"], "unknown --gl 'vulkan'"),
    (["--scenes", "many"], "Invalid value for '--scenes'"),
]


@pytest.mark.parametrize("extra,message", BAD)
def test_bad_arguments_give_one_line_exit_2_and_write_nothing(tmp_path, extra, message):
    out = tmp_path / "never"
    proc = run_cli("render", "--frames", "1", "--out", str(out), *TINY, *extra)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("scenegen: error: ") and message in lines[0], proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_bad_output_folders(tmp_path):
    a_file = tmp_path / "file.txt"
    a_file.write_text("keep me")
    stranger = tmp_path / "photos"
    stranger.mkdir()
    (stranger / "cat.jpg").write_text("meow")
    cases = [(a_file, "is a file"), (a_file / "sub", "is a file"), (stranger, "holds no scenegen dataset"),
             ("/proc/scenegen-test/out", "is not writable")]
    for out, message in cases:
        proc = run_cli("render", "--scenes", "1", "--frames", "1", "--out", str(out), *TINY)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], (out, proc.stderr)
    assert a_file.read_text() == "keep me" and os.listdir(stranger) == ["cat.jpg"]


def test_other_settings_refuse_to_touch_an_existing_dataset(tmp_path):
    out = tmp_path / "ds"
    assert run_cli("render", "--scenes", "1", "--frames", "2", "--out", str(out), *TINY).returncode == 0
    before = tree_digest(out)
    proc = run_cli("render", "--scenes", "1", "--frames", "3", "--out", str(out), *TINY)
    assert proc.returncode == 2 and "frames: 2 there, 3 now" in proc.stderr
    assert tree_digest(out) == before
    header = json.loads((out / "dataset.json").read_text())
    assert header["format_version"] == fmt.FORMAT_VERSION and header["depth_scale"] == 10000


NO_EGL = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent/egl_vendor.json")  # glvnd finds no EGL driver


def test_missing_egl_names_the_debian_packages(tmp_path):
    out = tmp_path / "never"
    proc = run_cli("render", "--gl", "egl", "--scenes", "1", "--frames", "1", "--out", str(out), *TINY, env=NO_EGL)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1
    assert "no working OpenGL platform" in lines[0] and "apt-get install libegl1 libgl1-mesa-dri" in lines[0]
    assert not out.exists()


def test_auto_falls_back_to_osmesa_and_renders_the_same_dataset(tmp_path):
    args = ["render", "--scenes", "1", "--frames", "3", *TINY]
    proc = run_cli(*args, "--out", str(tmp_path / "osmesa"), env=NO_EGL)
    assert proc.returncode == 0, proc.stderr
    assert "[osmesa," in proc.stdout
    assert validate(tmp_path / "osmesa").ok
    assert run_cli(*args, "--out", str(tmp_path / "egl"), "--gl", "egl").returncode == 0
    a, b = open_dataset(tmp_path / "osmesa").scene("scene_0000"), open_dataset(tmp_path / "egl").scene("scene_0000")
    for i in range(3):  # both are Mesa's llvmpipe: labels match, depth to the last stored unit (0.1 mm)
        fa, fb = a.frame(i), b.frame(i)
        assert np.array_equal(fa.label, fb.label) and np.array_equal(fa.instance, fb.instance)
        assert np.abs(fa.depth - fb.depth).max() <= 1.01 / fmt.DEPTH_SCALE


def test_unreadable_header_is_refused_and_kept(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "dataset.json").write_text("{ not json")
    proc = run_cli("render", "--scenes", "1", "--frames", "1", "--out", str(out), *TINY)
    assert proc.returncode == 2 and "dataset.json is unreadable" in proc.stderr
    assert (out / "dataset.json").read_text() == "{ not json" and os.listdir(out) == ["dataset.json"]


def test_broken_manifest_is_a_one_line_error(tmp_path):
    from scenegen.manifest import DEFAULT_PATH

    bad = tmp_path / "manifest.yaml"
    bad.write_text(DEFAULT_PATH.read_text().replace("color: [0, 255, 255]", "color: [0, 255]"))
    out = tmp_path / "never"
    proc = run_cli("render", "--scenes", "1", "--frames", "1", "--out", str(out), *TINY,
                   env=dict(os.environ, SCENEGEN_MANIFEST=str(bad)))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "class 'keyboard': field 'color'" in lines[0], proc.stderr
    assert not out.exists()
