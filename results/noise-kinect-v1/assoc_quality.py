"""Data association on the clean and the Kinect-v1-noisy test videos of the noise run: the fraction of pixels
with depth that get an association and the instance agreement of accepted pairs (darnn.association)."""
import json, sys
import numpy as np, torch
from scenegen.layouts import open_dataset
from darnn.association import associate, association_quality, relative_pose
out = {}
for name, path in (("clean", "/tmp/n28/data"), ("kinect-v1", "/tmp/n28/data-kinect-v1")):
    ds = open_dataset(path)
    K = torch.as_tensor(ds.K, dtype=torch.float32)
    fr, ag, valid = [], [], []
    for s in ds.splits["test"]:
        sc = ds.scene(s)
        for t in range(len(sc) - 1):
            a, b = sc.frame(t), sc.frame(t + 1)
            dp, dc = torch.from_numpy(a.depth)[None], torch.from_numpy(b.depth)[None]
            rel = relative_pose(torch.from_numpy(a.pose).double(), torch.from_numpy(b.pose).double()).float()
            asc = associate(dc, dp, K, rel)
            q = association_quality(asc, dc, torch.from_numpy(b.instance.astype(np.int64))[None], torch.from_numpy(a.instance.astype(np.int64))[None])
            fr.append(q["associated_fraction"]); ag.append(q["instance_agreement"])
            valid.append(float(asc.count.float()[dc.reshape(1, -1) > 0].mean()))
            dfrac = float((dc > 0).float().mean())
    out[name] = {"associated_fraction": float(np.mean(fr)), "instance_agreement": float(np.mean(ag)),
                 "neighbours_accepted": float(np.mean(valid)), "pairs": len(fr), "videos": len(ds.splits["test"])}
    print(name, out[name])
json.dump(out, open(sys.argv[1], "w"), indent=1)
