"""The benchmarks run end to end and write their records (their figures are for the docs, not asserted here;
the ratios' arithmetic is tested on known cases in tests/test_timing.py)."""
import json
import subprocess

import pytest
import torch

from conftest import BENCH, ROOT
from darnn.device import pick_precision


def test_scenegen_speed_benchmark_writes_its_report(tmp_path):
    proc = subprocess.run([*BENCH, "bench", "scenegen-speed",
                           "--scenes", "2", "--frames", "3", "--width", "64", "--height", "48", "--no-progress",
                           "--noise-rounds", "1", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "bare render loop" in proc.stdout and "ratio" in proc.stdout
    result = json.loads((tmp_path / "scenegen_speed.json").read_text())
    assert result["bare_fps"] > 0 and result["end_to_end_fps"] > 0
    assert sum(len(r) for r in result["worker_rss_mib"]) == 2 and result["bytes_per_frame"] > 0
    enc = result["png_encoders"]
    assert enc["frames"] == 6 and enc["in_use"] == "ours-isal-1" and "PNG encoding alone" in proc.stdout
    # each checked lossless and deterministic in the run
    for name in ("ours-isal-1", "ours-isal-3", "ours-zlib-1", "ours-zlib-3", "opencv-1", "opencv-3"):
        assert enc[name]["fps"] > 0 and enc[name]["bytes_per_frame"] > 0
    # the written dataset is our encoder at ISA-L's level 1: its PNG bytes per frame are what that encoder gives
    assert enc["ours-isal-1"]["bytes_per_frame"] < result["bytes_per_frame"]
    assert set(result["noise_fps"]) == {"kinect-v1", "azure"} and "with --depth-noise kinect-v1" in proc.stdout
    assert {m: len(f) for m, f in result["noise_rounds_fps"].items()} == {"none": 1, "kinect-v1": 1, "azure": 1}
    assert len(result["rooms_rounds_fps"]) == 1 and result["rooms_ratio"] == pytest.approx(
        result["rooms_fps"] / result["noise_rounds_fps"]["none"][0])
    assert result["rooms_fps"] > 0 and "--protocol rgbd-scenes (rooms)" in proc.stdout
    # the workers' CPU a frame per side and round, and the ratios taken from them (the clean side's over each)
    cpu = result["rounds_cpu_ms_per_frame"]
    assert set(cpu) == {"none", "kinect-v1", "azure", "rooms"} and all(len(v) == 1 and v[0] > 0 for v in cpu.values())
    assert result["noise_cpu_ratio"]["azure"] == pytest.approx(cpu["none"][0] / cpu["azure"][0])
    assert result["rooms_cpu_ratio"] == pytest.approx(cpu["none"][0] / cpu["rooms"][0])


def test_scenegen_speed_rejects_bad_sizes(tmp_path):
    proc = subprocess.run([*BENCH, "bench", "scenegen-speed",
                           "--frames", "0", "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip() == "darnn-bench: error: --frames must be a positive integer, got 0"
    assert not (tmp_path / "x").exists()


def test_scenegen_memory_benchmark_samples_both_runs(tmp_path):
    proc = subprocess.run([*BENCH, "bench", "scenegen-memory",
                           "--frames", "20", "--scenes", "3", "--frames-per-scene", "2", "--width", "64", "--height",
                           "48", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "scenegen_memory.json").read_text())
    assert [n for n, _ in result["one_scene_frames_rss_mib"]][-1] == 20
    assert [n for n, _ in result["many_scenes_rss_mib"]] == [1, 2, 3]
    assert all(v > 0 for _, v in result["many_scenes_rss_mib"])


def test_darnn_speed_benchmark_reports_both_models(tmp_path):
    proc = subprocess.run([*BENCH, "bench", "darnn-speed",
                           "--sizes", "64x48", "--width", "0.125", "--steps", "2", "--device", "cpu",
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    row = json.loads((tmp_path / "darnn_speed.json").read_text())["rows"][0]
    assert row["size"] == "64x48" and row["fcn_train_step_s"] > 0 and row["darnn_eval_fps"] > 0
    bad = subprocess.run([*BENCH, "bench", "darnn-speed", "--sizes",
                          "160by128"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "--sizes" in bad.stderr


def test_fcn8s_speed_benchmark_times_two_equal_networks(tmp_path):
    proc = subprocess.run([*BENCH, "bench", "fcn8s-speed",
                           "--size", "64x48", "--width", "0.125", "--steps", "2", "--device", "cpu",
                           "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    r = json.loads((tmp_path / "fcn8s_speed.json").read_text())
    assert r["logits_max_abs_diff"] < 1e-4  # fc6 as a matrix product is the same network
    assert r["now_step_s"] > 0 and r["before_step_s"] > 0
    # the bf16 pair (fc layers in float32 against under autocast) where train would pick bf16
    assert ("bf16" in r) == (pick_precision("auto", torch.device("cpu")) == "bf16")
    if "bf16" in r:
        assert r["bf16"]["fc_float32_step_s"] > 0 and r["bf16"]["fc_bf16_step_s"] > 0 and "bf16 step" in proc.stdout
    bad = subprocess.run([*BENCH, "bench", "fcn8s-speed", "--size",
                          "64"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "--size" in bad.stderr


def test_precision_benchmark_trains_both_precisions_on_one_schedule(tmp_path, tiny_data):
    bench = [*BENCH, "bench", "precision", "--data", str(tiny_data),
             "--steps", "2", "--device", "cpu", "--no-progress"]
    proc = subprocess.run(bench + ["--width", "0.125", "--iterations", "3", "--backbone-weights", "none",
                                   "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    r = json.loads((tmp_path / "precision.json").read_text())
    assert r["bf16_minus_fp32"]["videos"] == 1  # the one test video (the interval: tests/test_timing.py)
    for p in ("fp32", "bf16"):
        assert json.loads((tmp_path / p / "train_config.json").read_text())["precision"] == p
    assert r["bf16_speedup"] > 0
    # inference only: the fp32 network evaluated in both precisions, its forward pass timed in both
    proc = subprocess.run(bench + ["--checkpoint", str(tmp_path / "fp32" / "checkpoint.pt"), "--out",
                                   str(tmp_path / "inference")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    i = json.loads((tmp_path / "inference" / "precision.json").read_text())
    assert i["mode"] == "inference" and i["network"]["trained_precision"] == "fp32"
    assert i["mean_iou"]["fp32"] == pytest.approx(r["mean_iou"]["fp32"], abs=1e-9)  # the same network, the same videos
    assert abs(i["mean_iou"]["bf16"] - i["mean_iou"]["fp32"]) < 0.2 and i["forward_seconds"]["bf16"] > 0
    bad = subprocess.run(bench[:5] + ["--checkpoint", str(tmp_path / "fp32" / "checkpoint.pt")], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--checkpoint needs --data" in bad.stderr


def test_gpu_check_runs_on_the_cpu_at_a_tiny_size(tmp_path):
    proc = subprocess.run([*BENCH, "bench", "gpu-check",
                           "--size", "64x48", "--frames", "3", "--volumes", "32,48", "--steps", "1", "--width", "0.125",
                           "--precisions", "fp32", "--device", "cpu", "--out", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    r = json.loads((tmp_path / "gpu_check.json").read_text())
    assert r["device"] == "cpu" and [n["precision"] for n in r["networks"]] == ["fp32"]
    net = r["networks"][0]
    assert net["fcn_step_s"] > 0 and net["darnn_step_s"] > 0 and net["darnn_eval_fps"] > 0
    assert 0 < net["darnn_step_busy_fraction"] <= 1.5 and net["darnn_step_peak_memory_bytes"] > 0
    assert [k["volume"] for k in r["kinfu"]] == [32, 48] and all(k["fps"] > 0 for k in r["kinfu"])
    assert r["system"]["fps"] > 0 and r["system"]["volume"] == 32
    assert r["targets"]["judged"] is False and "system_fps_met" not in r["targets"]
    assert "targets not judged" in proc.stdout
    bad = subprocess.run([*BENCH, "bench", "gpu-check",
                          "--precisions", "fp16"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "--precisions" in bad.stderr


def test_kinfu_vs_open3d_has_the_preloaded_and_the_command_rows(tiny_data, tmp_path):
    pytest.importorskip("open3d", reason="open3d (the optional extra, make bench-kinfu) is not installed")
    from benchmark.speed.kinfu_vs_open3d import KinfuBenchConfig, report, run

    r = run(KinfuBenchConfig(scenes=1, frames=6, dims=(64, 64, 64), voxel_size=0.02), tiny_data, tmp_path, False)
    dense, sparse = r["rows"]
    assert (dense["volume"], sparse["volume"]) == ("dense", "sparse") and set(r["warmup_seconds"]) == {"dense", "sparse"}
    assert dense["open3d"] == sparse["open3d"]  # one Open3D run beside both of ours
    for row in (dense, sparse):
        assert row["frames"] == 6 and row["ours"]["fps"] > 0 and row["open3d"]["fps"] > 0
        assert row["ours"]["ate"]["rmse"] < 0.01 and row["ours"]["lost"] == 0  # it tracks the orbit
        cmd = row["command"]  # both sides reading the PNGs: ours through darnn-bench fuse's code
        assert cmd["ours"]["frames"] == 6 and cmd["ours"]["fps"] > 0 and cmd["open3d"]["fps"] > 0
    # the two maps track alike (the same kernels over other storage)
    assert abs(dense["ours"]["ate"]["rmse"] - sparse["ours"]["ate"]["rmse"]) < 1e-3
    assert "command (PNGs read" in report(r) and (tmp_path / "kinfu_vs_open3d.json").is_file()


def test_benchmark_render_helper_is_sized_seeded_and_resumable(tmp_path):
    from benchmark.render import render
    from scenegen import format as fmt

    a = render(tmp_path / "a", 2, 2, (64, 48), seed=3)
    b = render(tmp_path / "b", 2, 2, (64, 48), seed=3)
    assert (a.width, a.height) == (64, 48) and len(a.scene_names()) == 2
    assert all(len(a.scene(n)) == 2 for n in a.scene_names())
    name = a.scene_names()[0]
    assert a.scene(name).image(1, "color").tobytes() == b.scene(name).image(1, "color").tobytes()  # same seed, same pixels
    c = render(tmp_path / "c", 2, 2, (64, 48), seed=4)
    assert c.scene(c.scene_names()[0]).image(1, "color").tobytes() != a.scene(name).image(1, "color").tobytes()
    frame = fmt.frame_file(a.scene(name).path, "color", 1)
    before = frame.stat().st_mtime_ns
    again = render(tmp_path / "a", 2, 2, (64, 48), seed=3)  # a finished dataset's frames are kept, not re-rendered
    assert frame.stat().st_mtime_ns == before and again.scene_names() == a.scene_names()


def test_help_lists_the_users_commands_first_and_the_benchmarks_in_their_group():
    def bench_cli(*args):
        return subprocess.run([*BENCH, *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=120, env={**__import__("os").environ,
                                                                                 "COLUMNS": "200"})

    import typer

    from benchmark.cli import app

    def visible(group):
        return [n for n, c in group.commands.items() if not c.hidden]

    top = typer.main.get_command(app)
    assert visible(top) == ["run", "train", "evaluate", "fuse", "tables", "compare", "bench"]
    assert sorted(visible(top.commands["bench"])) == sorted(
        ["darnn-speed", "fcn8s-speed", "precision", "gpu-check", "kinfu-vs-open3d", "kinfu-scale", "scenegen-speed",
         "scenegen-memory", "dataset-speed"])
    assert "bench" in bench_cli("--help").stdout and "darnn-speed" not in bench_cli("--help").stdout
    # the old top-level name still runs the same command: the same one-line refusal
    old, new = bench_cli("darnn-speed", "--sizes", "1x"), bench_cli("bench", "darnn-speed", "--sizes", "1x")
    assert old.returncode == new.returncode == 2 and old.stderr == new.stderr and "--sizes '1x'" in old.stderr
