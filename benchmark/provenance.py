"""What ran, where, when and for how long: the ``provenance`` block of a run's results.json. A resumed run
adds to it: the first call's start, the last call's end, every call's command, and the seconds spent."""
from __future__ import annotations

import datetime as dt
import os
import platform
import resource
import subprocess
import sys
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
        "cpu": cpu_model(), "cores": os.cpu_count(), "torch": torch.__version__,
        "python": platform.python_version(),
        "peak_rss_bytes": max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                              resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024,
                              prev.get("peak_rss_bytes", 0)),
    }
