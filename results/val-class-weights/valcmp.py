"""Issue 29.1: the choices still made on test, re-derived on the val split (12 videos; paired bootstrap,
darnn.metrics.paired_bootstrap, 2000 resamples): each alternative against the run of record's own cell
(results/cpu, 7ba7dab), both scored by darnn-bench evaluate --split val --precision fp32."""
import json
import numpy as np
from darnn.metrics import paired_bootstrap

V = "/work/rec/valcw/val"

def mats(path):
    m = json.load(open(f"{V}/{path}/metrics.json"))
    k = m["scene_confusion_matrices"]
    return m["mean_iou"], sorted(k), np.array([k[n] for n in sorted(k)])

pairs = [("fcn-rgb-cwp1.0", "run-fcn-rgb"), ("fcn-normal-cwp1.0", "run-fcn-normal"),
         ("fcn-rgbd-cwp0.5", "run-fcn-rgbd"), ("darnn-rgbd-cwp0.5", "run-darnn-rgbd"),
         ("gru-rgb-b3", "run-gru-rgb")]  # FCN-8s at 1e-3 was stopped at 500 iterations: compared by its curve
out = {}
for a, b in pairs:
    try:
        ia, na, A = mats(a); ib, nb, B = mats(b)
    except FileNotFoundError as e:
        print("missing", e.filename); continue
    assert na == nb
    r = paired_bootstrap(A, B)
    out[f"{a} - {b}"] = {"a": ia, "b": ib, **r, "videos": len(na)}
    print(f"{a} {100*ia:.1f} - {b} {100*ib:.1f}: {100*r['difference']:+.1f} [{100*r['low']:+.1f}, {100*r['high']:+.1f}]")
json.dump(out, open("/work/rec/valcw/valcmp.json", "w"), indent=1)
