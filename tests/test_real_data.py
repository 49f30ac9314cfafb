"""The commands on the public layouts, as a user runs them: `darnn-bench run` on an RGB-D Scenes v2 folder
(the paper's Tables 1, 2 and 4), `darnn-bench fuse` on a TUM sequence, `scenegen validate` and `convert`
on each layout, and their one-line errors. The folders are written by `scenegen convert` from renders."""
import csv
import json
import shutil

import numpy as np
import pytest

from conftest import run_bench as bench, run_cli
from darnn.kinfu.trajectory import read_tum
from scenegen.layouts import open_dataset, tum


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """4-scene renders (2 train, 2 test) x 6 frames at 64x48: table-tops, in the TUM layout too, and rooms
    of the room protocol (v2's classes, Kinect v1 noise) in the v2 layout, as RGB-D Scenes v2 would be."""
    root = tmp_path_factory.mktemp("real")
    native, rooms = root / "native", root / "rooms"
    for out, protocol in ((native, "shapenet-scene"), (rooms, "rgbd-scenes")):
        proc = run_cli("render", "--protocol", protocol, "--scenes", "4", "--frames", "6", "--width", "64",
                       "--height", "48", "--no-progress", "--out", str(out))
        assert proc.returncode == 0, proc.stderr
    for src, to in ((rooms, "rgbd-scenes-v2"), (native, "tum")):
        proc = run_cli("convert", str(src), str(root / to), "--to", to, "--no-progress")
        assert proc.returncode == 0, proc.stderr
    return root


def test_run_on_rgbd_scenes_v2_makes_tables_1_2_and_4(folders, tmp_path, monkeypatch):
    monkeypatch.setenv("SCENEGEN_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "results"
    proc = bench("run", "--preset", "smoke", "--data", str(folders / "rgbd-scenes-v2"), "--input", "all",
                 "--experiment", "all", "--seeds", "depth=2", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    results = json.loads((out / "results.json").read_text())
    # --seeds depth=2: the Depth cells with two seeds, every other with one; the Depth interval over both
    assert {k: c["seeds"] for k, c in results["cells"].items() if c["seeds"] != [0]} == {
        "fcn-depth": [0, 1], "darnn-depth": [0, 1]}
    assert results["comparisons"]["darnn-vs-fcn-depth"]["seeds"] == 2 and results["comparisons"]["darnn-vs-fcn-rgb"]["seeds"] == 1
    rows = {r[0]: r[1:] for r in csv.reader((out / "seeds.csv").open())}
    assert set(rows) == {"cell", "FCN Depth", "DA-RNN Depth", "DA-RNN - FCN Depth"}
    for name, key in (("FCN Depth", "fcn-depth"), ("DA-RNN Depth", "darnn-depth")):
        per = results["cells"][key]["eval"]["mean_iou_seeds"]
        assert [float(v) for v in rows[name][:2]] == pytest.approx([100 * v for v in per], abs=0.051)
    sd = next(r for r in csv.reader((out / "iou.csv").open()) if r[0] == "MEAN, sd over seeds")
    header = next(csv.reader((out / "iou.csv").open()))
    assert sd[header.index("FCN Depth")] != "" and sd[header.index("FCN RGB")] == ""
    assert results["layout"] == "rgbd-scenes-v2" and results["protocol"] == "rgbd-scenes"
    assert results["data"]["path"] == str(folders / "rgbd-scenes-v2") and results["points_method"] == "vote"
    assert {f"{m}-{i}" for m in ("fcn", "darnn") for i in ("rgb", "depth", "normal", "rgbd")} <= set(results["cells"])
    assert {"fcn8s-rgb", "gru-rgb"} <= set(results["cells"])
    # Table 4 by two-fold cross-validation: a test video mapped by the DA-RNN of fold 1, a train video by fold 2's
    assert results["mapping_folds"] == 2 and "darnn-rgbd-fold2" in results["fold2_cells"]
    ds = open_dataset(folders / "rgbd-scenes-v2")
    mapped = set(results["mapping"]["gt"])
    assert mapped & set(ds.splits["train"]) and mapped & set(ds.splits["test"])
    fold2 = results["fold2_cells"]["darnn-rgbd-fold2"]
    assert fold2["test_scenes"] == ds.splits["train"]  # trained on the test videos, scored on the train ones
    sha = {s["labels_sha256"] for s in results["mapping"]["gt"].values()}
    assert len(sha) == 2  # each fold's videos labelled by its own network
    for st in results["mapping"]["gt"].values():
        assert st["points_3d"]["method"] == "vote" and st["points_3d"]["visible"] > 0
    report = (out / "report.md").read_text()
    assert "(the paper's Table 2)" in report and "paper (Table 2)" in report and "the paper's Table 1" in report
    assert "the paper (Table 4)" in report and "two-fold cross-validation" in report
    assert "Per class beside the paper's Table 1" in report
    for name in ("iou.csv", "architectures.csv", "points.csv", "qualitative.png"):
        assert (out / name).is_file()
    # the dataset moved: the tables rebuild, the figure from the new place (read at the run's size)
    moved = tmp_path / "moved"
    shutil.copytree(folders / "rgbd-scenes-v2", moved)
    (out / "qualitative.png").unlink()
    proc = bench("tables", str(out), "--data", str(moved))
    assert proc.returncode == 0 and (out / "qualitative.png").is_file(), proc.stderr
    assert (out / "report.md").read_text() == report
    # a folder of the committed outputs only (no predictions/, the dataset still in place): the tables rebuild,
    # the figure and the report's line for it stay
    kept = tmp_path / "kept"
    shutil.copytree(out, kept, ignore=shutil.ignore_patterns("predictions", "train", "mapping"))
    figure = (kept / "qualitative.png").read_bytes()
    proc = bench("tables", str(kept))
    assert proc.returncode == 0, proc.stderr
    assert (kept / "qualitative.png").read_bytes() == figure and "![qualitative.png]" in (kept / "report.md").read_text()


def test_fuse_a_tum_sequence_without_labels(folders, tmp_path):
    seq = folders / "tum" / "scene_0002"
    proc = bench("fuse", "--data", str(seq), "--labels", "none", "--voxel-size", "0.01", "--dims", "128,128,128",
                 "--out", str(tmp_path / "fz"), "--no-progress")  # no --scene: the folder holds one video
    assert proc.returncode == 0, proc.stderr
    stats = json.loads((tmp_path / "fz" / "stats.json").read_text())
    assert stats["layout"] == "tum" and stats["scene"] == "scene_0002" and "map_labels_2d" not in stats
    # tracked at 64x48 with 4 cm between frames, ICP may slip on a frame (which map, dense or sparse, and the
    # depth's rounding decide which): the ground truth is what this checks, read at the frames' stamps
    assert stats["ate"]["frames"] == 6 and np.isfinite(stats["ate"]["rmse"])
    stamps, _ = read_tum(tmp_path / "fz" / "trajectory.txt")
    listed = [t for t, _ in tum.read_list(seq / "rgb.txt")]
    np.testing.assert_allclose(stamps, listed, atol=1e-9)  # stamped as the sequence: evo compares it directly
    # ...and ATE's reference is the render's own trajectory, read back from groundtruth.txt at those stamps
    ref = open_dataset(seq).scene("scene_0002").poses
    np.testing.assert_allclose(ref, open_dataset(folders / "native").scene("scene_0002").poses, atol=1e-5)
    proc = bench("fuse", "--data", str(seq), "--labels", "gt", "--out", str(tmp_path / "g"), "--no-progress")
    assert proc.returncode == 2 and "has no labels: fuse with --labels none" in proc.stderr


def test_a_network_labels_a_tum_sequence_with_its_own_classes(folders, tmp_path):
    import trimesh

    from darnn.train import TrainConfig, train

    cfg = TrainConfig(model="fcn", input="depth", width=0.125, dim=8, iterations=3, lr_step=3, checkpoint_every=3,
                      device="cpu", jitter=False)
    train(cfg, folders / "native", tmp_path / "net", progress=False)
    proc = bench("fuse", "--data", str(folders / "tum" / "scene_0003"), "--labels", str(tmp_path / "net" / "checkpoint.pt"),
                 "--voxel-size", "0.01", "--dims", "128,128,128", "--out", str(tmp_path / "fz"), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    stats = json.loads((tmp_path / "fz" / "stats.json").read_text())
    native = open_dataset(folders / "native")
    assert stats["classes"] == [c["name"] for c in native.classes]  # the checkpoint's: TUM has none
    assert "labels_sha256" in stats and "map_labels_2d" not in stats and "points_3d" not in stats
    mesh = trimesh.load(tmp_path / "fz" / "map.ply")
    palette = {tuple(c["color"]) for c in native.classes} | {(128, 128, 128)}
    assert len(mesh.vertices) and {tuple(v[:3]) for v in np.asarray(mesh.visual.vertex_colors)} <= palette


def test_validate_and_convert_from_the_command_line(folders, tmp_path):
    for sub in ("native", "rgbd-scenes-v2", "tum/scene_0001"):
        proc = run_cli("validate", str(folders / sub), "--no-progress")
        assert proc.returncode == 0 and ": OK, " in proc.stdout, proc.stderr
    proc = run_cli("validate", str(folders / "rgbd-scenes-v2"), "--no-progress")
    assert "note: scene_0000: depth 10000 units per metre" in proc.stdout
    proc = run_cli("convert", str(folders / "tum" / "scene_0001"), str(tmp_path / "n"), "--to", "native", "--no-progress")
    assert proc.returncode == 0 and "1 scenes, 6 frames in native" in proc.stdout, proc.stderr
    assert open_dataset(tmp_path / "n").scene_names() == ["scene_0001"]  # the name survives the conversion
    proc = run_cli("convert", str(folders / "tum" / "scene_0001"), str(tmp_path / "v2"), "--to", "rgbd-scenes-v2")
    assert proc.returncode == 2 and "rgbd-scenes-v2 needs labels" in proc.stderr and not (tmp_path / "v2").exists()


@pytest.mark.parametrize("case", ["no-layout", "short-pose", "label-count", "missing-frame", "bad-mat", "format"])
def test_bad_real_data_is_a_one_line_error(folders, tmp_path, case):
    import scipy.io

    v2 = tmp_path / "v2"
    shutil.copytree(folders / "rgbd-scenes-v2", v2)
    data, want = v2, None
    if case == "no-layout":
        data = tmp_path / "empty"
        data.mkdir()
        (data / "x.txt").write_text("")
        want = "is in no known dataset layout (native: dataset.json"
    elif case == "short-pose":
        p = v2 / "pc" / "0002.pose"
        p.write_text("".join(p.read_text().splitlines(keepends=True)[:3]))
        want = "0002.pose has 3 lines of 7 numbers for 6 frames"
    elif case == "label-count":
        p = v2 / "pc" / "0002.label"
        p.write_text(p.read_text() + "1\n")
        want = "0002.label: first line says"
    elif case == "missing-frame":
        (v2 / "imgs" / "scene_0002" / "00003-color.png").unlink()
        want = "frame 00003 is missing"
    elif case == "bad-mat":
        sn = tmp_path / "sn"
        assert run_cli("convert", str(folders / "native"), str(sn), "--to", "darnn-shapenet-scene").returncode == 0
        scipy.io.savemat(str(sn / "data" / "scene_0002" / "0000_meta.mat"), {"factor_depth": 1000.0})
        data, want = sn, "0000_meta.mat lacks intrinsic_matrix, rotation_translation_matrix"
    elif case == "format":
        want = "is not in the tum layout: it needs rgb.txt and depth.txt"
    extra = ["--format", "tum"] if case == "format" else []
    proc = bench("fuse", "--data", str(data), "--scene", "scene_0002", "--out", str(tmp_path / "o"), "--no-progress",
                 *extra)
    assert proc.returncode == 2, proc.stderr
    assert want in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
