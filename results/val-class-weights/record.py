"""Issue 29.1: results/val-class-weights/record.json from the val runs of /work/rec/valcw (pipeline.sh)."""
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
       "comparisons": cmp, "runs": runs, "times": (O / "time.txt").read_text().splitlines()}
out = Path("/work/main/results/val-class-weights")
out.mkdir(exist_ok=True)
(out / "record.json").write_text(json.dumps(rec, indent=1))
for f in ("pipeline.sh", "valcmp.py", "record.py"):
    (out / f).write_text((O / f).read_text())
print("written", out, len(runs), "runs", len(cmp), "comparisons")
