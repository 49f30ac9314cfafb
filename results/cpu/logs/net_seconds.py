"""Seconds of each cell of the run of record net of the SIGSTOP pauses logged in beside.txt.

A cell ends when its last seed's record (cells/<cell>-seed<S>.json) is written (its file's mtime; the
summary after it takes no time) and began its own seconds (call.json, wall, pauses included) before.
Prints each cell's wall seconds, the pauses inside its span, and the net seconds."""
import datetime as dt, glob, json, os, sys
root = sys.argv[1] if len(sys.argv) > 1 else "/work/rec6"
# the finished run's provenance (every call's cells summed) when there is one, else the call in flight
res = f"{root}/results/results.json"
call = json.load(open(res))["provenance"] if os.path.exists(res) else json.load(open(f"{root}/results/call.json"))
pauses, stop = [], None
for line in open(f"{root}/beside.txt"):
    t = dt.datetime.fromisoformat(line.split()[0])
    if "SIGSTOP" in line:
        stop = t
    elif "SIGCONT" in line and stop:
        pauses.append((stop, t)); stop = None
print(f"paused in all: {sum((q - p).total_seconds() for p, q in pauses) / 60:.1f} min over {len(pauses)} pauses")
for name, sec in call["cell_seconds"].items():
    files = glob.glob(f"{root}/results/cells/{name}-seed*.json")
    if not files:
        print(f"{name}: {sec:.0f} s wall (no record file)"); continue
    end = dt.datetime.fromtimestamp(max(os.path.getmtime(f) for f in files), dt.timezone.utc)
    begin = end - dt.timedelta(seconds=sec)
    inside = sum(max(0.0, (min(end, q) - max(begin, p)).total_seconds()) for p, q in pauses)
    print(f"{name}: {sec:.0f} s wall, {inside:.0f} s paused inside, {sec - inside:.0f} s net")
