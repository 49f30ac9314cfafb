"""What ran, where, when and for how long: the ``provenance`` block of a run's results.json. A resumed run
adds to it: the first call's start, the last call's end, every call's command, and the seconds spent. A
call in progress keeps its own record beside results.json (``CallRecord``, ``call.json``), so a call that
is killed before it writes results.json still counts when the run is resumed."""
from __future__ import annotations

import datetime as dt
import os
import platform
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str | None:
    try:
        p = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10)
        return p.stdout.strip() if p.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def git_revision() -> str | None:
    """The checkout's commit, with "-dirty" when the tree has changes; None outside git."""
    rev, status = _git("rev-parse", "HEAD"), _git("status", "--porcelain")
    return None if rev is None else rev + ("-dirty" if status else "")


def cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what the platform module says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


CALL_FILE = "call.json"  # the record of the call in progress (removed when the call writes results.json)


class CallRecord:
    """The record of one ``darnn-bench run`` call while it runs, rewritten atomically (every ``every`` seconds
    from a daemon thread, and at each finished cell) as ``out/call.json``: revision, command, start, the
    seconds so far and each finished cell's. ``interrupted(out)`` reads the calls that ended without writing
    results.json (killed, out of memory, a session that ended) so that the next call adds them to the run's
    provenance; that call keeps them in its own file (``earlier``) until it writes results.json, so a call
    killed in turn loses none of them. ``close()`` stops the thread and removes the file."""

    def __init__(self, out: Path, revision: str | None, started: str, every: float = 30.0,
                 earlier: list[dict] | None = None):
        self.path, self.t0 = Path(out) / CALL_FILE, time.perf_counter()
        self.record = {"revision": revision, "command": " ".join(["darnn-bench", *sys.argv[1:]]), "started": started,
                       "seconds": 0.0, "cell_seconds": {}, "peak_rss_bytes": 0, "earlier": list(earlier or [])}
        self._lock, self._stop = threading.Lock(), threading.Event()
        self.write()
        self._thread = threading.Thread(target=self._beat, args=(every,), daemon=True)
        self._thread.start()

    def _beat(self, every: float) -> None:
        while not self._stop.wait(every):
            self.write()

    def write(self) -> None:
        from scenegen import format as fmt

        with self._lock:
            self.record.update(seconds=time.perf_counter() - self.t0, last=now(), peak_rss_bytes=peak_rss_bytes())
            fmt.write_json_atomic(self.path, self.record)

    def cell(self, name: str, seconds: float) -> None:
        with self._lock:
            self.record["cell_seconds"][name] = self.record["cell_seconds"].get(name, 0.0) + seconds
        self.write()

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.path.unlink(missing_ok=True)

    @staticmethod
    def interrupted(out: Path) -> list[dict]:
        """The records of the earlier calls into ``out`` that did not finish, oldest first ([] when none):
        the last one's and those it had kept from before it."""
        from scenegen import format as fmt

        path = Path(out) / CALL_FILE
        try:
            last = fmt.read_json(path) if path.is_file() else None
        except ValueError:  # written atomically, so only a hand-made file is unreadable
            return []
        if not isinstance(last, dict):
            return []
        earlier = last.pop("earlier", [])
        return [*earlier, last]


def with_interrupted(previous: dict | None, calls: list[dict]) -> dict | None:
    """``previous`` (results.json's provenance, None before any call finished) with interrupted calls' records
    added, oldest first: the first one's start (when no call finished before), each one's command, seconds
    (up to its last record, at most ``CallRecord``'s interval short), finished cells' seconds and peak
    memory; counted in ``calls`` and ``interrupted_calls``."""
    for call in calls:
        previous = _with_call(previous, call)
    return previous


def _with_call(previous: dict | None, call: dict) -> dict:
    prev = dict(previous or {})
    cells = dict(prev.get("cell_seconds", {}))
    for name, s in call.get("cell_seconds", {}).items():
        cells[name] = cells.get(name, 0.0) + s
    prev.update(started=prev.get("started", call["started"]), commands=prev.get("commands", []) + [call["command"]],
                seconds=prev.get("seconds", 0.0) + call.get("seconds", 0.0), cell_seconds=cells,
                calls=prev.get("calls", 0) + 1, interrupted_calls=prev.get("interrupted_calls", 0) + 1,
                peak_rss_bytes=max(prev.get("peak_rss_bytes", 0), call.get("peak_rss_bytes", 0)))
    return prev


def peak_rss_bytes() -> int:
    """The peak resident memory of this process or of its largest finished child (bytes)."""
    return max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
               resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024)


def provenance(previous: dict | None, revision: str | None, started: str, seconds: float,
               cell_seconds: dict[str, float]) -> dict:
    """This call's record merged with ``previous`` (the results.json's, when resumed). ``revision`` is
    ``git_revision()`` as the call began (the code its cells were made with); ``seconds`` and ``cell_seconds``
    are this call's; the record holds their sums over all calls."""
    import torch

    prev = previous or {}
    cells = dict(prev.get("cell_seconds", {}))
    for name, s in cell_seconds.items():
        cells[name] = cells.get(name, 0.0) + s
    command = " ".join(["darnn-bench", *sys.argv[1:]])
    return {
        "revision": revision and revision.removesuffix("-dirty"),
        "dirty": None if revision is None else revision.endswith("-dirty"),
        "command": command, "commands": prev.get("commands", []) + [command],
        "started": prev.get("started", started), "finished": now(),
        "seconds": prev.get("seconds", 0.0) + seconds, "cell_seconds": cells, "calls": prev.get("calls", 0) + 1,
        "interrupted_calls": prev.get("interrupted_calls", 0),
        "cpu": cpu_model(), "cores": os.cpu_count(), "torch": torch.__version__,
        "python": platform.python_version(),
        "peak_rss_bytes": max(peak_rss_bytes(), prev.get("peak_rss_bytes", 0)),
    }
