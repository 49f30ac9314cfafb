"""Sharded rendering: which scenes a shard renders, and merging shards into one dataset.

A shard K/N renders the scenes whose index is K modulo N, into the usual ``scenes/`` layout, and leaves
the run's recipe (``.scenegen-run.json``) and a marker ``.scenegen-shards/K-of-N.json`` instead of
``dataset.json``. Shards may share one folder or use one each; ``merge`` checks that every scene is there
exactly once and was made with the same recipe, copies the scenes into the output and writes the header.
Scenes are rendered from (seed, index) alone, so the merged dataset is byte-identical to an unsharded run.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from . import format as fmt
from .compose import scene_name
from .errors import UserError

SHARDS_DIR = ".scenegen-shards"  # one marker per finished shard


class ShardError(UserError, ValueError):
    """A shard specification or a set of shards that cannot be used."""


@dataclass(frozen=True)
class Shard:
    index: int  # K, 0-based
    count: int  # N

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"

    def scenes(self, total: int) -> list[int]:
        """The scene indices of this shard among ``total`` scenes."""
        return list(range(self.index, total, self.count))

    def marker(self, root: Path) -> Path:
        return Path(root) / SHARDS_DIR / f"{self.index}-of-{self.count}.json"


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ShardError(f"{what} must be an integer, got {text!r}") from None


def parse_shard(spec: str, count: int = 0, env: dict | None = None) -> Shard:
    """``"K/N"``, or ``"auto"``: a Slurm array task (SLURM_ARRAY_TASK_ID, _MIN, _STEP, _COUNT) or a
    Kubernetes Indexed Job pod (JOB_COMPLETION_INDEX, with ``count`` = the Job's completions).

    ``count`` (--shard-count), where given, overrides the scheduler's count and must agree with K/N.
    """
    env = os.environ if env is None else env
    if spec == "auto":
        if "SLURM_ARRAY_TASK_ID" in env:
            task = _int(env["SLURM_ARRAY_TASK_ID"], "SLURM_ARRAY_TASK_ID")
            first = _int(env.get("SLURM_ARRAY_TASK_MIN", "0"), "SLURM_ARRAY_TASK_MIN")
            step = _int(env.get("SLURM_ARRAY_TASK_STEP", "1"), "SLURM_ARRAY_TASK_STEP") or 1
            if not count:
                if "SLURM_ARRAY_TASK_COUNT" not in env:
                    raise ShardError("--shard auto: SLURM_ARRAY_TASK_COUNT is not set; pass --shard-count N")
                count = _int(env["SLURM_ARRAY_TASK_COUNT"], "SLURM_ARRAY_TASK_COUNT")
            index = (task - first) // step
        elif "JOB_COMPLETION_INDEX" in env:
            if not count:
                raise ShardError("--shard auto in a Kubernetes Indexed Job needs --shard-count N (the Job's "
                                 "completions)")
            index = _int(env["JOB_COMPLETION_INDEX"], "JOB_COMPLETION_INDEX")
        else:
            raise ShardError("--shard auto: neither SLURM_ARRAY_TASK_ID (a Slurm array job) nor "
                             "JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set; use --shard K/N")
    else:
        parts = spec.split("/")
        if len(parts) != 2:
            raise ShardError(f"--shard {spec!r}: expected K/N (e.g. 0/4) or auto")
        index, n = _int(parts[0], f"--shard {spec!r}: K"), _int(parts[1], f"--shard {spec!r}: N")
        if count and count != n:
            raise ShardError(f"--shard {spec} disagrees with --shard-count {count}")
        count = n
    if count < 1:
        raise ShardError(f"--shard: the shard count must be >= 1, got {count}")
    if not 0 <= index < count:
        raise ShardError(f"--shard {index}/{count}: K must be in 0..{count - 1}")
    return Shard(index, count)


def write_marker(root: Path, shard: Shard, names: list[str]) -> None:
    path = shard.marker(root)
    path.parent.mkdir(exist_ok=True)
    fmt.write_json_atomic(path, {"shard": str(shard), "scenes": names})


def finished_shards(root: Path) -> list[Shard]:
    folder = Path(root) / SHARDS_DIR
    found = []
    for p in sorted(folder.glob("*-of-*.json")) if folder.is_dir() else []:
        k, _, n = p.stem.partition("-of-")
        if k.isdigit() and n.isdigit():
            found.append(Shard(int(k), int(n)))
    return found


def clear_markers(root: Path) -> None:
    shutil.rmtree(Path(root) / SHARDS_DIR, ignore_errors=True)


def _missing_message(missing: list[int], total: int, sources: list[Path]) -> str:
    names = ", ".join(scene_name(i) for i in missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5
                                                                else "")
    counts = {s.count for src in sources for s in finished_shards(src)}
    hint = ""
    if len(counts) == 1:
        n = counts.pop()
        shards = sorted({i % n for i in missing})
        hint = f" (shard{'s' if len(shards) > 1 else ''} {', '.join(f'{k}/{n}' for k in shards)} not finished?)"
    return f"{len(missing)} of {total} scenes are in none of the shards: {names}{hint}"


def locate_scenes(total: int, sources: list[Path], out: Path) -> dict[int, Path]:
    """{scene index: the folder holding it} over the shard folders ``sources`` and the output ``out`` (which
    may be one of them). Raises ShardError on a scene in two shard folders (overlapping shards) or in none. A
    scene in ``out`` is kept there (when ``out`` is not a shard: what an interrupted merge already copied)."""
    found: dict[int, Path] = {}
    for i in range(total):
        name = scene_name(i)
        in_out = fmt.scene_dir(out, name).is_dir()
        holders = [src for src in sources if fmt.scene_dir(src, name).is_dir() and (src != out or in_out)]
        if len(holders) > 1:
            raise ShardError(f"{name} is in both {holders[0]} and {holders[1]}: overlapping shards; merge each "
                             f"scene from one shard only")
        if in_out or holders:
            found[i] = out if in_out else holders[0]
    missing = [i for i in range(total) if i not in found]
    if missing:
        raise ShardError(_missing_message(missing, total, sources))
    return found


def copy_scene(src: Path, out: Path, name: str) -> None:
    """Copy one scene folder into ``out`` whole: to a hidden name, then renamed into place."""
    tmp = Path(out) / fmt.SCENES_DIR / f".{name}.merging"
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(fmt.scene_dir(src, name), tmp)
    os.rename(tmp, fmt.scene_dir(out, name))
