"""`darnn-bench run --preset smoke` end to end, the tables rebuilt from results.json, and bad input."""
import csv
import dataclasses
import json

import pytest

from conftest import run_bench as bench
from darnn.evaluate import iou_from_predictions


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    data, out = root / "data", root / "results"
    proc = bench("run", "--input", "depth", "--preset", "smoke", "--seeds", "2", "--data", str(data), "--out", str(out),
                 "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "preset smoke" in proc.stdout and "does not exist: rendering" in proc.stdout
    assert "DA-RNN from the backbone on 2-frame clips" in proc.stdout
    return data, out


def test_the_run_records_what_ran_where_and_how_long(smoke):
    import datetime as dt
    import os
    import platform
    import subprocess

    import torch

    from conftest import ROOT

    _, out = smoke
    prov = json.loads((out / "results.json").read_text())["provenance"]
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    assert prov["revision"] == head and isinstance(prov["dirty"], bool)
    assert prov["command"].startswith("darnn-bench run --input depth --preset smoke --seeds 2")
    assert prov["calls"] == 1 and prov["commands"] == [prov["command"]] and prov["interrupted_calls"] == 0
    assert not (out / "call.json").exists()  # the call's own record goes once results.json holds it
    started, finished = dt.datetime.fromisoformat(prov["started"]), dt.datetime.fromisoformat(prov["finished"])
    assert 0 < (finished - started).total_seconds() + 1 and prov["seconds"] <= (finished - started).total_seconds() + 1
    assert set(prov["cell_seconds"]) == {"fcn-depth", "darnn-depth"} and all(v > 0 for v in prov["cell_seconds"].values())
    assert sum(prov["cell_seconds"].values()) < prov["seconds"]
    assert prov["cores"] == os.cpu_count() and prov["torch"] == torch.__version__
    assert prov["python"] == platform.python_version() and prov["cpu"] and prov["peak_rss_bytes"] > 50 * 2**20


def test_killed_calls_still_count_when_the_run_is_resumed(smoke, tmp_path):
    """A call killed before it writes results.json (a session that ends, out of memory) left its record in
    call.json; the call that resumes keeps it in its own record, so when that one is killed too and a third
    finishes, the provenance has both killed calls' starts, commands, seconds and finished cells."""
    import signal
    import subprocess
    import time

    from benchmark.tables import sections
    from conftest import BENCH, ROOT

    data, _ = smoke
    out = tmp_path / "results"
    args = ["run", "--input", "depth", "--preset", "smoke", "--data", str(data), "--out", str(out), "--no-progress"]

    def killed_once(ready) -> dict:
        """Start the call, kill it once call.json satisfies ``ready``; the record it left."""
        proc = subprocess.Popen([*BENCH, *args], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        record, deadline = None, time.monotonic() + 600
        try:
            while time.monotonic() < deadline and proc.poll() is None:
                try:
                    record = json.loads((out / "call.json").read_text())
                except (OSError, ValueError):
                    record = None
                if record and ready(record):
                    break
                time.sleep(0.1)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        assert record and ready(record), "the call finished or never recorded what was waited for"
        assert not (out / "results.json").exists()
        return json.loads((out / "call.json").read_text())

    first = killed_once(lambda r: "fcn-depth" in r["cell_seconds"])
    assert first["earlier"] == []
    # the second call, killed once it has reused the first's finished cell: its record holds the first's
    second = killed_once(lambda r: r["started"] != first["started"] and "fcn-depth" in r["cell_seconds"])
    assert [c["started"] for c in second["earlier"]] == [first["started"]]
    assert second["earlier"][0]["cell_seconds"] == first["cell_seconds"]
    resumed = bench(*args)
    assert resumed.returncode == 0, resumed.stderr
    results = json.loads((out / "results.json").read_text())
    prov = results["provenance"]
    assert prov["calls"] == 3 and prov["interrupted_calls"] == 2 and prov["started"] == first["started"]
    assert prov["commands"] == [first["command"], second["command"], prov["command"]]
    assert prov["seconds"] == pytest.approx(first["seconds"] + second["seconds"] + results["seconds_this_call"], abs=0.5)
    # the first call's cell plus the later calls' reuse of it
    assert prov["cell_seconds"]["fcn-depth"] >= first["cell_seconds"]["fcn-depth"] + second["cell_seconds"]["fcn-depth"]
    assert set(prov["cell_seconds"]) == {"fcn-depth", "darnn-depth"} and not (out / "call.json").exists()
    assert "in 3 calls (2 interrupted" in sections(results)["provenance"]


def test_smoke_run_writes_every_output(smoke):
    data, out = smoke
    for name in ("results.json", "iou.csv", "iou.tex", "ablations.csv", "ablations.tex", "runtime.csv", "runtime.tex",
                 "loss.png", "iou_bars.png", "qualitative.png", "report.md", "run_config.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    assert set(results["cells"]) == {"fcn-depth", "darnn-depth"}
    assert results["preset"]["name"] == "smoke" and results["seed"] == 0 and "torch" in results["versions"]
    assert results["seeds"] == [0, 1]
    for cell in ("fcn-depth", "darnn-depth"):  # both seeds' cells, and the cell is their mean
        runs = [json.loads((out / "cells" / f"{cell}-seed{s}.json").read_text()) for s in (0, 1)]
        assert [r["seed"] for r in runs] == [0, 1] and [r["train_config"]["seed"] for r in runs] == [0, 1]
        assert results["cells"][cell]["eval"]["mean_iou_seeds"] == [r["eval"]["mean_iou"] for r in runs]
    comp = results["comparisons"]["darnn-vs-fcn-depth"]
    assert comp["seeds"] == 2 and comp["low"] <= comp["difference"] <= comp["high"]
    assert set(results["comparisons"]) >= {"association-darnn-depth", "icp-poses-darnn-depth"}
    assert results["git_revision"]
    tex = (out / "iou.tex").read_text()
    assert tex.startswith(r"\begin{tabular}") and tex.rstrip().endswith(r"\end{tabular}") and r"\textbf{" in tex
    assert "Improvement of DA-RNN over FCN" in tex and f"{100 * comp['difference']:+.1f} [" in tex
    assert "sd over seeds" in tex and "[" in (out / "ablations.csv").read_text()
    seeds = {r[0]: r[1:] for r in csv.reader((out / "seeds.csv").open())}  # each seed's figure beside the mean
    assert seeds["cell"] == ["seed 0", "seed 1", "mean", "sd", "95% CI over videos and seeds"]
    for name, cell in (("FCN Depth", "fcn-depth"), ("DA-RNN Depth", "darnn-depth")):
        per = results["cells"][cell]["eval"]["mean_iou_seeds"]
        assert [float(v) for v in seeds[name][:3]] == pytest.approx([100 * v for v in per] + [50 * sum(per)], abs=0.051)
    assert seeds["DA-RNN - FCN Depth"][4] == f"{100 * comp['difference']:+.1f} [{100 * comp['low']:+.1f}, {100 * comp['high']:+.1f}]"
    body = tex[tex.index(r"\midrule"):tex.index(r"\bottomrule")].splitlines()[1:]  # booktabs rules
    assert r"\toprule" in tex and [r.split(" & ")[0] for r in body][:len(results["classes"])] == [
        c.capitalize() for c in results["classes"]]  # one row per class, then MEAN, sd, improvement
    assert len(body) == len(results["classes"]) + 3 and body[len(results["classes"])].startswith("MEAN")
    for row in body[:len(results["classes"]) + 1]:  # the best of each class row (and of MEAN) in bold
        assert r"\textbf{" in row or " - " in row, row
    report = (out / "report.md").read_text()
    assert "paper (Table 3)" in report and "![loss.png](loss.png)" in report and "## The paper's claims" in report
    c = results["cells"]["darnn-depth"]
    assert "no_association" in c and "icp_poses" in c and c["eval"]["association"]["associated_fraction"] > 0.9
    # the smoke preset starts DA-RNN as the paper does (2-frame clips), and fine-tunes its seed's FCN beside it
    for s in (0, 1):
        tc = json.loads((out / "cells" / f"darnn-depth-seed{s}.json").read_text())["train_config"]
        assert tc["init_from"] is None and tc["clip_length"] == 2 and tc["iterations"] == 6
        ab = json.loads((out / "train" / "darnn-depth" / f"seed{s}-fcn-start" / "train_config.json").read_text())
        fcn = out / "train" / "fcn-depth" / f"seed{s}" / "checkpoint.pt"
        assert ab["init_from"] == str(fcn) and len(ab["init_sha256"]) == 64 and ab["iterations"] == 4
    assert "fcn_start" in c and "paper_start" not in c and len(c["fcn_start"]["mean_iou_seeds"]) == 2
    assert {"fcn-start-darnn-depth", "fcn-start-darnn-vs-fcn-depth"} <= set(results["comparisons"])
    fs = results["comparisons"]["fcn-start-darnn-depth"]  # FCN start minus the VGG16 start: the sign of the others
    assert abs(fs["difference"] - (c["fcn_start"]["mean_iou"] - c["eval"]["mean_iou"])) < 1e-9
    assert "fine-tuned from the FCN" in (out / "ablations.csv").read_text()
    assert "Fine-tuned from the trained FCN instead" in report and "darnn-depth (from the FCN)" in report
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert {r["seed"] for r in rows if r["metric"] == "iou_fcn_start" and r["class"] == "mean"} == {"0", "1", "mean"}
    # predictions for every test frame
    test = json.loads((data / "dataset.json").read_text())["splits"]["test"]
    for s in (0, 1):
        pngs = list((out / "predictions" / "darnn-depth" / f"seed{s}").rglob("*.png"))
        assert len(pngs) == 6 * len(test)


def test_each_start_trains_the_other_as_its_ablation():
    """A preset that fine-tunes the FCN trains the paper's start beside it, and the reverse; the FCN goes first."""
    import dataclasses
    from pathlib import Path

    from benchmark.experiments import RunConfig, cells_for, train_config
    from benchmark.presets import PRESETS

    cpu = PRESETS["cpu"]
    variant = dataclasses.replace(cpu, recurrent_start="fcn", iterations={**cpu.iterations, "darnn": 150},
                                  lrs={"darnn": 1e-4}, paper_start_inputs=("depth",), paper_start_iterations=400,
                                  paper_start_lr=1e-3, fcn_start_inputs=())
    for preset, start, main_init in ((cpu, "fcn", False), (variant, "backbone", True)):
        cfg = RunConfig(preset=preset, inputs=("depth",), data=Path("d"), out=Path("o"), experiment="mapping")
        assert preset.start_ablation("darnn", "depth") == start and preset.start_ablation("darnn", "rgb") is None
        assert preset.start_ablation("gru", "depth") is None
        # mapping alone needs DA-RNN RGB-D (no ablation there): the FCN only where DA-RNN starts from it
        assert cells_for(cfg) == ([("fcn", "rgbd")] if main_init else []) + [("darnn", "rgbd")]
        cfg = dataclasses.replace(cfg, experiment="noise")
        assert cells_for(cfg) == [("fcn", "depth"), ("darnn", "depth")]
        main, ab = train_config(cfg, "darnn", "depth", 3), train_config(cfg, "darnn", "depth", 3, start)
        fcn = str(Path("o") / "train" / "fcn-depth" / "seed3" / "checkpoint.pt")
        assert (main.init_from == fcn) == main_init and (ab.init_from == fcn) != main_init
        assert (main.iterations, main.lr) == ((150, 1e-4) if main_init else (cpu.iterations["darnn"], 1e-3))
        assert (ab.iterations, ab.lr) == ((400, 1e-3) if main_init else (150, 1e-4))
        assert main.clip_length == ab.clip_length == 2 and train_config(cfg, "fcn", "depth", 3).init_from is None
    assert cells_for(RunConfig(preset=cpu, inputs=("rgb",), data=Path("d"), out=Path("o"), experiment="mapping")) == [
        ("darnn", "rgbd")]


def test_table_numbers_are_recomputed_from_the_saved_predictions(smoke):
    data, out = smoke
    rows = list(csv.reader((out / "iou.csv").open()))
    header, body = rows[0], {r[0]: r[1:] for r in rows[1:]}
    for col, cell in ((header.index("FCN Depth") - 1, "fcn-depth"), (header.index("DA-RNN Depth") - 1, "darnn-depth")):
        seeds = [iou_from_predictions(out / "predictions" / cell / f"seed{s}", data) for s in (0, 1)]
        for cls in seeds[0]:
            table = body[cls.capitalize()][col]
            v = [s[cls] for s in seeds if s[cls] is not None]  # the table: the seeds' mean
            assert (table == "" and not v) or abs(float(table) - 100 * sum(v) / len(v)) < 1e-3, (cell, cls, table, v)


def test_tables_rebuild_from_results_json_and_a_second_run_resumes(smoke, tmp_path):
    data, out = smoke
    before = (out / "iou.csv").read_text()
    (out / "iou.csv").unlink()
    (out / "report.md").unlink()
    (out / "architectures.csv").write_text("left by an earlier build\n")  # this run has no Table 1
    proc = bench("tables", str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / "iou.csv").read_text() == before and (out / "report.md").is_file()
    assert not (out / "architectures.csv").exists()
    again = bench("run", "--input", "depth", "--preset", "smoke", "--seeds", "2", "--data", str(data), "--out", str(out),
                  "--no-progress")
    assert again.returncode == 0 and (out / "iou.csv").read_text() == before  # finished cells are kept


def test_publish_copies_the_small_outputs_and_keeps_the_folders_notes(smoke, tmp_path):
    _, out = smoke
    dest = tmp_path / "published"
    proc = bench("tables", str(out), "--publish", str(dest))
    assert proc.returncode == 0, proc.stderr
    assert (dest / "results.json").read_bytes() == (out / "results.json").read_bytes()
    assert (dest / "report.md").read_text() == (out / "report.md").read_text()  # rebuilt there, the same
    kinds = {p.relative_to(dest).parts[0] for p in dest.rglob("*") if p.is_file()}
    assert {"cells", "train", "iou.csv", "iou.tex", "results.json"} <= kinds
    assert not list(dest.rglob("*.pt")) and not (dest / "predictions").exists()
    assert sorted(p.name for p in (dest / "train" / "fcn-depth" / "seed0").iterdir()) == ["losses.json", "train_config.json"]
    (dest / "RUN.md").write_text("what ran\n")  # the folder's own notes survive a second publish
    (dest / "iou.csv").write_text("stale\n")
    proc = bench("tables", str(out), "--publish", str(dest))
    assert proc.returncode == 0, proc.stderr
    assert (dest / "RUN.md").read_text() == "what ran\n" and (dest / "iou.csv").read_text() == (out / "iou.csv").read_text()
    # not a run, or a folder that is not a published one: one line, nothing touched
    other = tmp_path / "other"
    other.mkdir()
    (other / "mine.txt").write_text("keep\n")
    for src, to in ((tmp_path / "nothing", dest), (out, other)):
        proc = bench("tables", str(src), "--publish", str(to))
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert (other / "mine.txt").read_text() == "keep\n" and (dest / "RUN.md").is_file()


def test_a_publish_that_fails_mid_copy_leaves_the_folder_as_it_was(smoke, tmp_path, monkeypatch):
    import shutil

    from benchmark import published
    from scenegen.errors import UserError

    _, out = smoke
    dest = tmp_path / "published"
    published.publish(out, dest)
    (dest / "RUN.md").write_text("what ran\n")
    before = {p.relative_to(dest): p.read_bytes() for p in dest.rglob("*") if p.is_file()}
    copy, calls = shutil.copy2, []

    def copy_then_fail(src, dst):  # the disk fills after a few files
        calls.append(src)
        if len(calls) > 3:
            raise OSError(28, "No space left on device")
        return copy(src, dst)

    monkeypatch.setattr(published.shutil, "copy2", copy_then_fail)
    with pytest.raises(UserError, match="copying failed .*No space left on device.* is as it was"):
        published.publish(out, dest)
    assert {p.relative_to(dest): p.read_bytes() for p in dest.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["published"]  # no half-copied folder beside it


def test_publish_refuses_a_run_with_a_call_in_flight_or_killed(smoke, tmp_path):
    import shutil

    from benchmark import published
    from benchmark.provenance import CALL_FILE
    from scenegen import format as fmt
    from scenegen.errors import UserError

    _, out = smoke
    run = tmp_path / "run"
    shutil.copytree(out, run, ignore=shutil.ignore_patterns("*.pt", "predictions"))
    fmt.write_json_atomic(run / CALL_FILE, {"revision": "abc", "command": "darnn-bench run", "seconds": 5.0,
                                            "started": "2026-12-24T15:29:24+00:00", "last": "2026-12-24T18:22:53+00:00",
                                            "cell_seconds": {}, "peak_rss_bytes": 0})
    dest = tmp_path / "published"
    with pytest.raises(UserError, match=r"call\.json: a darnn-bench run call \(started 2026-12-24T15:29:24.*last "
                                        r"record 2026-12-24T18:22:53.*\) is in flight or was killed"):
        published.publish(run, dest)
    assert not dest.exists()
    (run / CALL_FILE).write_text("{not json")  # a hand-made file is refused too, without its times
    with pytest.raises(UserError, match="is in flight or was killed"):
        published.publish(run, dest)
    (run / CALL_FILE).unlink()
    assert (published.publish(run, dest)[0]).is_file()


def test_a_cell_made_with_other_settings_is_not_reused(smoke, tmp_path):
    from benchmark.experiments import RunConfig, run_seed
    from benchmark.presets import PRESETS
    from scenegen.layouts import open_dataset
    from scenegen.errors import UserError

    data, out = smoke
    (tmp_path / "cells").mkdir()
    record = json.loads((out / "cells" / "fcn-depth-seed0.json").read_text())
    (tmp_path / "cells" / "fcn-depth-seed0.json").write_text(json.dumps(record))
    cfg = RunConfig(preset=PRESETS["smoke"], inputs=("depth",), data=data, out=tmp_path)
    assert run_seed(cfg, open_dataset(data), "fcn", "depth", 0, False) == record  # same settings: kept as it is
    record["requested"]["train"]["lr"] *= 2
    (tmp_path / "cells" / "fcn-depth-seed0.json").write_text(json.dumps(record))
    with pytest.raises(UserError, match="made with other settings"):
        run_seed(cfg, open_dataset(data), "fcn", "depth", 0, False)


def test_a_map_is_kept_only_while_the_folders_darnn_labelled_it(smoke, tmp_path):
    import hashlib

    from benchmark.experiments import RunConfig, mapping_sources, run, run_mapping
    from benchmark.presets import PRESETS
    from scenegen.layouts import open_dataset

    data, _ = smoke
    cfg = RunConfig(preset=PRESETS["smoke"], inputs=("rgbd",), experiment="mapping", data=data, out=tmp_path)
    results = run(cfg, progress=False)
    sha = hashlib.sha256((tmp_path / "train" / "darnn-rgbd" / "seed0" / "checkpoint.pt").read_bytes()).hexdigest()
    assert {st["labels_sha256"] for v in results["mapping"].values() for st in v.values()} == {sha}
    maps = sorted((tmp_path / "mapping").rglob("map.ply"))
    # one map per source (dataset and KinectFusion poses, and the ablations on the dataset's) and test video
    assert [m.parent.parent.name for m in maps] == sorted(mapping_sources(PRESETS["smoke"])) * PRESETS["smoke"].mapping_scenes
    assert len(maps) == 5 * PRESETS["smoke"].mapping_scenes
    stamps = [m.stat().st_mtime_ns for m in maps]
    run(cfg, progress=False)
    assert [m.stat().st_mtime_ns for m in maps] == stamps  # the same network: every map kept
    stats = maps[0].parent / "stats.json"
    st = json.loads(stats.read_text())
    stats.write_text(json.dumps({**st, "labels_sha256": "0" * 64}))  # as if another DA-RNN had labelled it
    again = run(cfg, progress=False)
    assert [m.stat().st_mtime_ns != t for m, t in zip(maps, stamps)] == [True] + [False] * (len(maps) - 1)
    assert json.loads(stats.read_text())["labels_sha256"] == sha
    assert {st["labels_sha256"] for v in again["mapping"].values() for st in v.values()} == {sha}
    # a preset that maps every 2nd frame (as rgbd-scenes every 5th): each map made again of those frames,
    # KinectFusion's poses tracked over every frame up to the last mapped one
    step = dataclasses.replace(cfg, preset=dataclasses.replace(PRESETS["smoke"], frame_step=2))
    stepped, _ = run_mapping(step, open_dataset(step.spec), False)
    assert all(m.stat().st_mtime_ns != t for m, t in zip(maps, stamps))
    for source, by_video in stepped.items():
        for name, st in by_video.items():
            n = len(open_dataset(data).scene(name))
            mapped = -(-n // 2)
            assert st["frame_step"] == 2 and st["frames"] == mapped, (source, st["frames"])
            assert st["tracked_frames"] == (2 * (mapped - 1) + 1 if source == "icp" else mapped), source


def test_a_moved_results_folder_keeps_its_cells(smoke, tmp_path):
    import shutil

    from benchmark.experiments import RunConfig, run_seed
    from benchmark.presets import PRESETS
    from scenegen.layouts import open_dataset
    from scenegen.errors import UserError

    data, out = smoke
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    record = json.loads((moved / "cells" / "darnn-depth-seed0.json").read_text())
    assert record["requested"]["fcn_start"]["init_from"].startswith(str(out))  # made in the old folder
    cfg = RunConfig(preset=PRESETS["smoke"], inputs=("depth",), data=data, out=moved)
    assert run_seed(cfg, open_dataset(data), "darnn", "depth", 0, False) == record  # reused, not retrained
    record["requested"]["fcn_start"]["init_from"] = str(moved / "train" / "fcn-rgb" / "seed0" / "checkpoint.pt")
    (moved / "cells" / "darnn-depth-seed0.json").write_text(json.dumps(record))
    with pytest.raises(UserError, match="made with other settings"):  # started from another FCN: not the same cell
        run_seed(cfg, open_dataset(data), "darnn", "depth", 0, False)


def test_class_weight_power_overrides_the_preset_in_every_cell(smoke):
    data, out = smoke
    # the smoke cells were trained with the plain loss: weighted, they are other settings, and nothing is rewritten
    before = (out / "results.json").read_bytes()
    proc = bench("run", "--input", "depth", "--preset", "smoke", "--data", str(data), "--out", str(out),
                 "--class-weight-power", "0.5", "--no-progress")
    assert proc.returncode == 2 and "made with other settings" in proc.stderr, proc.stderr
    assert "class weights ** 0.5" in proc.stdout  # the preset line names the loss it trains with
    assert (out / "results.json").read_bytes() == before
    proc = bench("run", "--input", "depth", "--preset", "smoke", "--seeds", "2", "--data", str(data), "--out",
                 str(out), "--class-weight-power", "0", "--no-progress")  # the smoke preset's own value: all kept
    assert proc.returncode == 0 and "class weights" not in proc.stdout, proc.stderr


def test_class_weight_powers_are_per_input_and_the_option_sets_them_all():
    from benchmark.experiments import RunConfig, train_config
    from benchmark.presets import PRESETS
    from darnn.inputs import MODALITIES

    cpu = PRESETS["cpu"]
    powers = {i: train_config(RunConfig(cpu), m, i, 0).class_weight_power for m in ("fcn", "darnn") for i in MODALITIES}
    assert powers == {i: cpu.class_weight_powers.get(i, cpu.class_weight_power) for i in MODALITIES}
    assert len(set(powers.values())) > 1  # the cpu preset weights RGB-D's loss apart from the others
    one = cpu.with_class_weight_power(0.25)
    assert {train_config(RunConfig(one), "darnn", i, 0).class_weight_power for i in MODALITIES} == {0.25}


def test_bad_input_is_a_one_line_error(smoke, tmp_path):
    data, out = smoke
    (tmp_path / "file").write_text("")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "dataset.json").write_text("{not json")
    for args in (["--input", "thermal"], ["--preset", "huge"], ["--experiment", "table9"], ["--precision", "fp16"],
                 ["--seeds", "0"], ["--seeds", "depth=0"], ["--seeds", "thermal=3"], ["--seeds", "depth=x"],
                 ["--class-weight-power", "-1"],
                 ["--backbone-weights", str(tmp_path / "missing.h5"), "--out", str(tmp_path / "o2")],
                 ["--data", str(broken), "--out", str(tmp_path / "o")],
                 ["--data", str(data), "--out", str(tmp_path / "file" / "x")]):
        proc = bench("run", "--preset", "smoke", "--no-progress", *args) if "--preset" not in args else \
            bench("run", "--no-progress", *args)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, (args, proc.stderr)
    proc = bench("tables", str(tmp_path))
    assert proc.returncode == 2 and "results.json" in proc.stderr


def test_the_tidy_csv_round_trips_through_pandas_to_results_json(smoke):
    import pandas as pd

    from benchmark.results import COLUMNS, load, tidy

    _, out = smoke
    results = json.loads((out / "results.json").read_text())
    df = pd.read_csv(out / "results.csv")  # what a user does
    assert list(df.columns) == COLUMNS and set(df["run"]) == {out.name}
    loaded = load(out)
    pd.testing.assert_frame_equal(loaded, tidy(results, out.name).astype({"seed": str}), check_dtype=False)
    means = loaded[(loaded.metric == "iou") & (loaded.seed == "mean") & (loaded["class"] == "mean")]
    assert {(r.model, r.input): r.value for r in means.itertuples()} == pytest.approx(
        {(c["model"], c["input"]): c["eval"]["mean_iou"] for c in results["cells"].values()})
    for seed in ("0", "1"):  # each seed's mean IoU, recomputed from its videos' confusion matrices
        rows = loaded[(loaded.metric == "iou") & (loaded.seed == seed) & (loaded["class"] == "mean")]
        for r in rows.itertuples():
            assert r.value == pytest.approx(results["cells"][f"{r.model}-{r.input}"]["eval"]["mean_iou_seeds"][int(seed)])
    diffs = loaded[loaded.metric == "iou_difference"].set_index(["model", "input"])
    c = results["comparisons"]["darnn-vs-fcn-depth"]
    assert tuple(diffs.loc[("darnn-vs-fcn", "depth"), ["value", "low", "high"]]) == pytest.approx(
        (c["difference"], c["low"], c["high"]))
    assert len(diffs) == len(results["comparisons"])


def test_compare_a_run_with_itself_and_with_runs_that_do_not_pair(smoke, tmp_path):
    import pandas as pd

    _, out = smoke
    proc = bench("compare", str(out), str(out), "--out", str(tmp_path / "cmp"), "--samples", "300")
    assert proc.returncode == 0, proc.stderr
    df = pd.read_csv(tmp_path / "cmp" / "compare.csv")
    results = json.loads((out / "results.json").read_text())
    assert len(df) == len(results["cells"]) * (1 + len(results["classes"]))
    present = df.dropna(subset=["B - A"])
    assert len(present) > len(results["cells"]) and (present[["B - A", "low", "high"]] == 0).all().all()
    assert (df["A"].fillna(-1) == df["B"].fillna(-1)).all()
    tex = (tmp_path / "cmp" / "compare.tex").read_text()
    assert tex.startswith(r"\begin{tabular}") and r"\toprule" in tex and r"\bottomrule" in tex
    assert tex.count(r"\\") == 1 + len(df) and r"\textbf{" in tex
    assert "| cell" in (tmp_path / "cmp" / "compare.md").read_text()
    for change, message in ((lambda r: r.update(classes=r["classes"][::-1]), "use other classes"),
                            (lambda r: [c.update(test_scenes=c["test_scenes"][:1]) for c in r["cells"].values()],
                             "other test videos")):
        other = tmp_path / message.replace(" ", "-")
        other.mkdir()
        r = json.loads((out / "results.json").read_text())
        change(r)
        (other / "results.json").write_text(json.dumps(r))
        proc = bench("compare", str(out), str(other))
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr


def test_report_says_when_the_preset_weights_the_loss(smoke):
    from benchmark.tables import _paragraphs

    _, out = smoke
    results = json.loads((out / "results.json").read_text())
    assert "class-balanced" not in _paragraphs(results)["iou"]  # the smoke preset trains with the paper's loss
    results["preset"]["class_weight_power"] = 0.5
    assert "class-balanced cross-entropy, class weights (median frequency / frequency) ** 0.5 over" in _paragraphs(results)["iou"]
    results["preset"]["class_weight_powers"] = {"rgbd": 1.0, "depth": 0.5}  # only the one that differs is named
    assert "(median frequency / frequency) ** 0.5, rgbd ** 1 over" in _paragraphs(results)["iou"]


def test_the_validation_curve_ran_on_the_rendered_val_split_never_on_test(smoke):
    data, out = smoke
    splits = json.loads((data / "dataset.json").read_text())["splits"]
    assert splits["val"] and not set(splits["val"]) & set(splits["train"] + splits["test"])
    for s in (0, 1):
        run = json.loads((out / "cells" / f"fcn-depth-seed{s}.json").read_text())
        assert run["train_config"]["validation_split"] == "val"
        assert run["train_config"]["validation_scenes"] == splits["val"][:1] and run["train"]["validation"]
    assert f"the 1 val video(s) ({splits['val'][0]})" in (out / "report.md").read_text()


def test_the_report_is_made_of_the_published_pieces(smoke):
    """Every piece a doc page can show (tables, their notes, validation curves, claims) is in report.md word
    for word, so a generated doc section and the run's report cannot say different things."""
    from benchmark.tables import sections

    _, out = smoke
    blocks = sections(json.loads((out / "results.json").read_text()))
    report = (out / "report.md").read_text()
    assert {"iou", "iou-notes", "ablations", "ablations-notes", "validation", "claims", "provenance"} <= set(blocks)
    assert blocks["validation"].startswith("Mean IoU (%) on the 1 val video(s)") and "| cell " in blocks["validation"]
    assert blocks["claims"].startswith("- DA-RNN beats FCN on Depth") and blocks["claims"].endswith("\n")
    for name, text in blocks.items():
        if name != "provenance":  # the report says that in its own words (its header)
            assert text.strip() in report, name


def test_marked_doc_sections_are_rewritten_from_a_run_and_stale_ones_found(smoke, tmp_path):
    import shutil

    from benchmark.published import rewrite, stale_sections
    from benchmark.tables import sections
    from scenegen.errors import UserError

    _, out = smoke
    root = tmp_path / "checkout"
    shutil.copytree(out, root / "results" / "smoke", ignore=shutil.ignore_patterns("train", "predictions", "maps"))
    (root / "docs").mkdir()
    opening = "<!-- results: results/smoke {} -->\nold text\n<!-- /results -->\n"
    (root / "README.md").write_text("# Title\n\n" + opening.format("iou") + "\nbetween\n\n" + opening.format("provenance"))
    (root / "docs" / "page.md").write_text("intro\n" + opening.format("ablations") + "end\n")
    assert len(stale_sections(root)) == 3
    changed = rewrite(root / "results" / "smoke", root)
    assert sorted(s.name for s in changed) == ["ablations", "iou", "provenance"]
    blocks = sections(json.loads((out / "results.json").read_text()))
    readme = (root / "README.md").read_text()
    assert blocks["iou"] in readme and blocks["provenance"] in readme and "old text" not in readme
    assert readme.startswith("# Title\n\n") and "\nbetween\n" in readme
    assert "darnn-bench run --input depth --preset smoke" in blocks["provenance"]
    assert stale_sections(root) == [] and rewrite(root / "results" / "smoke", root) == []  # idempotent
    # a number changed by hand is found
    (root / "docs" / "page.md").write_text((root / "docs" / "page.md").read_text().replace("|", "!", 1))
    assert [s.name for s in stale_sections(root)] == ["ablations"]
    (root / "docs" / "page.md").write_text("intro\n" + opening.format("no-such-table"))
    with pytest.raises(UserError, match="'no-such-table' of results/smoke: that run has no such piece"):
        stale_sections(root)
    (root / "docs" / "page.md").write_text("intro\n" + opening.format("iou").replace("smoke", "gone"))
    with pytest.raises(UserError, match="gone has no results.json"):
        stale_sections(root)
