"""A truncated PNG in a dataset: `scenegen validate` lists it, train / evaluate / fuse stop with one line."""
import functools
import shutil

import numpy as np
import pytest

from conftest import run_bench, run_cli
from scenegen import format as fmt
from scenegen.layouts import open_dataset

bench = functools.partial(run_bench, timeout=600)


@pytest.fixture(scope="module")
def datasets(tiny_data, tmp_path_factory):
    bad = tmp_path_factory.mktemp("corrupt") / "bad"
    shutil.copytree(tiny_data, bad)
    return tiny_data, bad


def _truncate(path):
    path.write_bytes(path.read_bytes()[:100])  # what the issue tried: the first 100 bytes kept


def test_opencv_reads_every_pass_back_byte_exact(datasets):
    good, _ = datasets
    scene = open_dataset(good).scene("scene_0000")
    import cv2

    for p, (dtype, channels) in fmt.PASSES.items():
        path = fmt.frame_file(scene.path, p, 1)
        a = fmt.read_png(path)
        assert a.dtype == dtype and a.ndim == (2 if channels == 1 else 3)
        again = fmt.encode_png(a)  # our encoder over what OpenCV decoded gives the file's bytes back
        assert again == path.read_bytes()
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(raw[..., ::-1] if channels == 3 else raw, a)


def test_a_truncated_png_is_a_listed_problem_or_a_one_line_error(datasets, tmp_path):
    good, bad = datasets
    depth = fmt.frame_file(fmt.scene_dir(bad, "scene_0001"), "depth", 2)
    _truncate(depth)
    with pytest.raises(fmt.UnreadableImage, match="not a readable PNG"):
        fmt.read_png(depth)
    proc = run_cli("validate", str(bad), "--no-progress")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert f"scene_0001 frame 2: {depth}: not a readable PNG" in proc.stderr and "INVALID, 1 problems" in proc.stderr

    # train on the good copy part-way, then resume on the bad one: one line, exit 2, the checkpoint kept
    from darnn.train import TrainConfig, train

    run = tmp_path / "run"
    args = ["train", "--model", "fcn", "--input", "depth", "--width", "0.125", "--iterations", "4",
            "--checkpoint-every", "1", "--device", "cpu", "--no-progress", "--out", str(run)]
    cfg = TrainConfig(model="fcn", input="depth", width=0.125, iterations=4, lr_step=3, checkpoint_every=1, device="cpu")
    train(cfg, good, run, progress=False, stop_at=2)  # the settings the command line above gives
    before = (run / "checkpoint.pt").read_bytes()
    train_scene = fmt.scene_dir(bad, "scene_0000")
    for i in range(6):  # every train frame's depth, so that the next clip drawn meets one
        _truncate(fmt.frame_file(train_scene, "depth", i))
    for cmd in ([*args, "--data", str(bad), "--resume"],
                ["evaluate", "--checkpoint", str(run / "checkpoint.pt"), "--data", str(bad), "--out",
                 str(tmp_path / "eval"), "--no-progress"],
                ["fuse", "--data", str(bad), "--scene", "scene_0001", "--out", str(tmp_path / "fuse"), "--no-progress"]):
        proc = bench(*cmd)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (cmd[0], proc.stderr[-2000:])
        assert lines[0].startswith("darnn-bench: error: ") and "not a readable PNG" in lines[0] and ".png" in lines[0]
    assert (run / "checkpoint.pt").read_bytes() == before
    # the same training without --resume would start afresh over it: refused, the checkpoint kept
    proc = bench(*args, "--data", str(good))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "--resume" in lines[0] and "checkpoint.pt exists" in lines[0]
    assert (run / "checkpoint.pt").read_bytes() == before
