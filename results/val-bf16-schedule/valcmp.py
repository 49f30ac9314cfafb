"""Paired bootstrap over the 12 val videos (darnn.metrics.paired_bootstrap, 2000 resamples): each bf16
training against the fp32 one of the noise run (equal settings), and the longer schedules."""
import json
import numpy as np
from darnn.metrics import paired_bootstrap

def mats(path):
    m = json.load(open(f"/tmp/b16/val/{path}/metrics.json"))
    k = m["scene_confusion_matrices"]
    return m["mean_iou"], sorted(k), np.array([k[n] for n in sorted(k)])

pairs = [("bf16-fcn-2000", "fp32-fcn-depth"), ("bf16-darnn-1500", "fp32-darnn-depth"),
         ("bf16-fcn-3000", "bf16-fcn-2000"), ("bf16-darnn-2250", "bf16-darnn-1500"),
         ("bf16-fcn-3000", "fp32-fcn-depth"), ("bf16-darnn-2250", "fp32-darnn-depth"),
         ("bf16-fcn-3000-cwp1.0", "bf16-fcn-3000"), ("bf16-fcn-3000-cwp0.0", "bf16-fcn-3000"),
         ("bf16-darnn-3000-cwp0.5", "bf16-darnn-2250"), ("bf16-darnn-3000-cwp0.5", "bf16-fcn-3000"),
         ("fp32-darnn-depth", "fp32-fcn-depth"), ("bf16-darnn-1500", "bf16-fcn-2000"), ("bf16-darnn-2250", "bf16-fcn-3000")]
out = {}
for a, b in pairs:
    try:
        ia, na, A = mats(a); ib, nb, B = mats(b)
    except FileNotFoundError as e:
        print("missing", e); continue
    assert na == nb
    r = paired_bootstrap(A, B)
    out[f"{a} - {b}"] = {"a": ia, "b": ib, **r, "videos": len(na)}
    print(f"{a} {100*ia:.1f} - {b} {100*ib:.1f}: {100*r['difference']:+.1f} [{100*r['low']:+.1f}, {100*r['high']:+.1f}]")
json.dump(out, open("/tmp/b16/valcmp.json", "w"), indent=1)
