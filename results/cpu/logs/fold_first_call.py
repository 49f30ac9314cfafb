"""Issue 29.4: the run of record's first call (15:29:24 UTC, revision 7ba7dab) was killed when the session
ended, before it wrote results.json; 7ba7dab predates call.json, so its record is rebuilt here from
/work/rec/time.txt (start) and the files it wrote (each finished cell's cells/*.json time; its last write
18:22:53: the tensorboard events of DA-RNN RGB-D's training, killed after its checkpoint at iteration 1000), then folded in
with benchmark.provenance.with_interrupted, as a later revision's resume would have. The results.json the
resuming call wrote is kept as results.as-written.json (only its provenance differs: published as
logs/provenance.as-written.json)."""
import datetime as dt, json, shutil, sys
from pathlib import Path
sys.path.insert(0, "/work/main")
from benchmark.provenance import with_interrupted

res = Path("/work/rec/results")
T = lambda hms: dt.datetime.fromisoformat(f"2026-12-24T{hms}+00:00")
start, last = T("15:29:24"), T("18:22:53")
# the first call's cells in its order, each from the previous one's end (the first from the test videos'
# KinectFusion trajectories, kinfu/*.txt, 15:29:48) to its cells/*.json (the last seed's)
ends = [("fcn-rgb", "15:35:24"), ("fcn-depth", "15:52:34"), ("fcn-normal", "15:58:19"), ("fcn-rgbd", "16:11:20"),
        ("darnn-rgb", "16:26:39"), ("darnn-depth", "17:38:32"), ("darnn-normal", "17:54:31")]
prev, cells = T("15:29:48"), {}
for name, e in ends:
    cells[name] = (T(e) - prev).total_seconds()
    prev = T(e)
call1 = {"revision": "7ba7dabc98f94acb484d0f2c386b2157212b21f7",
         "command": "darnn-bench run --input all --experiment all --seeds depth=3 --data /work/rec/data --out /work/rec/results --no-progress",
         "started": start.isoformat(), "last": last.isoformat(), "seconds": (last - start).total_seconds(),
         "cell_seconds": cells, "peak_rss_bytes": 0}
written = res / "results.json"
kept = res / "results.as-written.json"
if not kept.exists():
    shutil.copy2(written, kept)
r = json.loads(kept.read_text())
pv = r["provenance"]
assert pv["calls"] == 1 and pv["revision"] == call1["revision"] and not pv["dirty"], pv
first = with_interrupted(None, call1)
cs = dict(first["cell_seconds"])
for k, v in pv["cell_seconds"].items():
    cs[k] = cs.get(k, 0.0) + v
pv.update(started=first["started"], commands=first["commands"] + pv["commands"], seconds=first["seconds"] + pv["seconds"],
          cell_seconds=cs, calls=2, interrupted_calls=1, peak_rss_bytes=max(pv["peak_rss_bytes"], first["peak_rss_bytes"]),
          rebuilt_calls={"1": "rebuilt from the start in time.txt and the files it wrote (cells' times): RUN.md; "
                              "its peak memory was not recorded (killed before /usr/bin/time reported)"})
r["provenance"] = pv
from scenegen import format as fmt
fmt.write_json_atomic(written, r)
print(json.dumps({k: v for k, v in pv.items()}, indent=1))
