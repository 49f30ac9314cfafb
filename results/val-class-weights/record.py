"""Issue 29.1: results/val-class-weights/record.json from the val runs of /work/rec/valcw (pipeline.sh, then pipeline2.sh after a session end killed it)."""
import json, subprocess, sys
from pathlib import Path

O, R = Path("/work/rec/valcw"), Path("/work/rec/results")
subprocess.run([sys.executable, str(O / "valcmp.py")], check=True, cwd="/work/main")
cmp = json.loads((O / "valcmp.json").read_text())
runs = {}
for name in sorted(p.name for p in (O / "val").iterdir()):
    m = json.loads((O / "val" / name / "metrics.json").read_text())
    src = R / "train" / name.removeprefix("run-") / "seed0" if name.startswith("run-") else O / "train" / name
    tc = json.loads((src / "train_config.json").read_text())
    ck = __import__("torch").load(src / "checkpoint.pt", map_location="cpu", weights_only=False)
    runs[name] = {"train_config": tc, "validation_curve": ck.get("validation", []), "val_mean_iou": m["mean_iou"],
                  "val_per_class_iou": m.get("per_class_iou")}
rec = {"what": "issue 29: the choices still made on test videos (class-weight powers of RGB, Normal and RGB-D, "
               "FCN-8s's lr, GRU-RNN's update-gate bias), re-derived on the val split against the run of "
               "record's own cells (docs/results.md, The cpu preset)",
       "revision": "7ba7dab", "data": "the run of record's data (/work/rec/data: the cpu preset's renders, 120 + 12 val scenes)",
       "common": "darnn-bench train --data D --width 1.0 --checkpoint-every 125 --seed 0 --backbone-weights hed "
                 "--val-every 250 --val-scenes 12 --no-progress --lr 0.001 with the cell's model, input, schedule "
                 "and the one setting changed (pipeline.sh), then darnn-bench evaluate --split val --precision fp32; "
                 "the run-* entries are results/cpu's cells, scored the same way",
       "interval": "95% paired bootstrap over the 12 val videos (darnn.metrics.paired_bootstrap, 2000 resamples)",
       "fcn8s_lr": "FCN-8s at lr 1e-3 was stopped by hand at iteration 500 of 3000 (its val curve 16.7 / 17.2 at "
                   "250 / 500 against the run's lr 1e-4 cell's 34.7 / 40.5, its training loss 1.44 against 0.85 over "
                   "iterations 250-375): compared by the curves in runs (validation_curve), not by a paired bootstrap; "
                   "its val score (val/fcn8s-rgb-lr1e-3) is the iteration-500 checkpoint's",
       "notes": "pipeline2.sh meant to resume DA-RNN RGB-D 0.5 from its checkpoint, but `darnn-bench train` "
                "resumes only with --resume, which its line lacks: the training started again at iteration 0 and "
                "ran whole (seed 0, the same data), so it is a full training like the others. Beside these runs: "
                "make test and a fresh clone's make test, profiles and speed probes (the trainings paused by SIGSTOP "
                "for some of them): the seconds in times are not timings",
       "comparisons": cmp, "runs": runs, "times": (O / "time.txt").read_text().splitlines()}
out = Path("/work/main/results/val-class-weights")
out.mkdir(exist_ok=True)
(out / "record.json").write_text(json.dumps(rec, indent=1))
for f in ("pipeline.sh", "pipeline2.sh", "valcmp.py", "record.py"):
    (out / f).write_text((O / f).read_text())
print("written", out, len(runs), "runs", len(cmp), "comparisons")
