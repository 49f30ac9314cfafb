"""Rendering a whole dataset: output checks, resume, worker pool, progress, summary."""
from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import tempfile
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from tqdm import tqdm

from . import format as fmt
from .assets.library import Selection, select_assets
from .classes import classes
from .compose import scene_name
from .config import GeneratorConfig
from .errors import UserError
from .geometry import intrinsics_matrix
from .shards import SHARDS_DIR, Shard, ShardError, clear_markers, copy_scene, locate_scenes, write_marker
from .worker import init_worker, render_scene

RUN_FILE = ".scenegen-run.json"  # the config of a run in progress (or of shards), for resuming and merging


class OutputError(UserError, ValueError):
    """The output folder cannot be used."""


@dataclass
class Summary:
    scenes_total: int
    scenes_rendered: int
    scenes_skipped: int
    frames_written: int
    seconds: float
    bytes_on_disk: int
    peak_worker_rss: int = 0  # bytes, the largest resident size a render worker reported
    selection: Selection | None = None  # the shapes used, per class
    worker_cpu_seconds: float = 0.0  # CPU seconds the workers spent on the scenes rendered (all their threads)

    @property
    def fps(self) -> float:
        return self.frames_written / self.seconds if self.seconds > 0 else 0.0


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def check_output(out: Path) -> None:
    """Raise OutputError unless ``out`` can hold a dataset; writes nothing."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file, not a folder")
    if out.is_dir() and any(not _ours(p.name) for p in out.iterdir()):
        if not ((out / fmt.DATASET_FILE).exists() or (out / RUN_FILE).exists()):
            raise OutputError(f"--out {out} is a non-empty folder that holds no scenegen dataset")
    ancestor = out
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"--out {out}: {ancestor} is a file, not a folder")
    try:  # as root os.access says yes to everything; a real try is the honest test
        os.rmdir(tempfile.mkdtemp(prefix=".scenegen-probe-", dir=ancestor))
    except OSError as e:
        raise OutputError(f"--out {out} is not writable ({ancestor}: {e.strerror})") from None


def _ours(name: str) -> bool:
    # What another shard starting in the same folder may have written before its RUN_FILE is in place.
    return name.lstrip(".").startswith(RUN_FILE.lstrip(".")) or name == SHARDS_DIR


def _stored_recipe(out: Path) -> dict | None:
    """{"config", "assets"} of the dataset (finished or in progress) in ``out``, if any."""
    for name in (RUN_FILE, fmt.DATASET_FILE):
        path = out / name
        if path.exists():
            try:
                data = fmt.read_json(path)
                return {"config": data["config"], "assets": data["assets"]}
            except (ValueError, KeyError, TypeError) as e:
                raise OutputError(f"--out {out}: {path.name} is unreadable ({e}); choose another --out") from None
    return None


def _describe_difference(a: dict, b: dict, prefix: str = "") -> str:
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            diff = _describe_difference(va, vb, f"{prefix}{key}.")
            if diff:
                return diff
        elif va != vb:
            return f"{prefix}{key}: {va} there, {vb} now"
    return ""


def disk_usage(path: Path) -> int:
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def render_dataset(config: GeneratorConfig, out: Path, platform: str, workers: int | None = None,
                   progress: bool = True, shard: Shard | None = None) -> Summary:
    """Render (or finish rendering) the dataset ``config`` describes into ``out``.

    With ``shard`` only that shard's scenes, and no ``dataset.json`` (``merge_shards`` writes it); without,
    every scene not yet there, then the header.
    """
    out = Path(out)
    check_output(out)
    # A broken manifest or asset folder fails here, before anything is written.
    selection = select_assets(list(classes(config.protocol)), config.assets, progress, val=config.val_scenes > 0)
    wanted = {"config": config.to_dict(), "assets": selection.to_dict()}
    _check_recipe(out, _stored_recipe(out), wanted)
    names = [scene_name(i) for i in range(config.total_scenes)]
    mine = shard.scenes(config.total_scenes) if shard else list(range(config.total_scenes))
    todo = [i for i in mine if not fmt.scene_dir(out, names[i]).is_dir()]
    start = time.perf_counter()
    results = []
    finished = (out / fmt.DATASET_FILE).exists() and not todo  # a shard again on the merged dataset: no-op
    if todo or (shard and not finished):
        out.mkdir(parents=True, exist_ok=True)
        fmt.write_json_atomic(out / RUN_FILE, wanted)  # first: a shard starting beside this one sees a run
        (out / fmt.SCENES_DIR).mkdir(exist_ok=True)
    if todo:
        results = run_pool(config, selection, out, platform, todo, workers or default_workers(), progress)
    if shard and not finished:
        write_marker(out, shard, [names[i] for i in mine])
    elif not shard:
        _write_header(out, config, wanted)
    seconds = time.perf_counter() - start
    return Summary(len(mine), len(todo), len(mine) - len(todo), sum(r["frames"] for r in results), seconds,
                   disk_usage(out), max((r["rss"] for r in results), default=0), selection,
                   sum(r["cpu_s"] for r in results))


def _check_recipe(out: Path, stored: dict | None, wanted: dict) -> None:
    if stored is not None:  # settings added since the folder was started take their defaults
        try:
            stored = {**stored, "config": GeneratorConfig.from_dict(stored["config"]).to_dict()}
        except (TypeError, ValueError):
            pass  # unknown fields: compared as they are, and refused below
    if stored is not None and stored["config"] != wanted["config"]:
        raise OutputError(f"--out {out} holds a dataset made with other settings "
                          f"({_describe_difference(stored['config'], wanted['config'])}); choose another --out")
    if stored is not None and stored["assets"] != wanted["assets"]:
        raise OutputError(f"--out {out} was started with other shapes: the asset folders changed since; "
                          f"choose another --out")


def _write_header(out: Path, config: GeneratorConfig, recipe: dict) -> None:
    """dataset.json for ``out`` whose scenes are all there; the run's bookkeeping files go."""
    splits: dict[str, list[str]] = {"train": [], "test": []}
    for i in range(config.total_scenes):
        splits.setdefault(config.split_of(i), []).append(scene_name(i))
    K = intrinsics_matrix(*config.render.intrinsics())
    fmt.write_json_atomic(out / fmt.DATASET_FILE, fmt.dataset_header(recipe["config"], recipe["assets"], K, splits))
    (out / RUN_FILE).unlink(missing_ok=True)
    clear_markers(out)


@dataclass
class MergeSummary:
    scenes: int
    copied: int  # scene folders copied from other shard folders into the output
    sources: int


def merge_shards(out: Path, sources: list[Path], progress: bool = True) -> MergeSummary:
    """Merge shard folders into the dataset ``out`` (which may itself be one of them, or the folder all shards
    shared); the shards are only read. Raises ShardError on shards of other recipes, a scene in two shards or
    in none."""
    out = Path(out)
    sources = list(dict.fromkeys(Path(s).resolve() for s in (sources or [out])))
    recipes = []
    for src in sources:
        if not src.is_dir():
            raise ShardError(f"shard folder {src} does not exist")
        recipe = _stored_recipe(src)
        if recipe is None:
            raise ShardError(f"{src} holds no scenegen shard (no {RUN_FILE} or {fmt.DATASET_FILE})")
        recipes.append(recipe)
    for src, recipe in zip(sources[1:], recipes[1:]):
        if recipe["config"] != recipes[0]["config"]:
            raise ShardError(f"{src} was made with other settings than {sources[0]} "
                             f"({_describe_difference(recipes[0]['config'], recipe['config'])})")
        if recipe["assets"] != recipes[0]["assets"]:
            raise ShardError(f"{src} was made with other shapes than {sources[0]} (the asset folders differ)")
    wanted = recipes[0]
    config = GeneratorConfig.from_dict(wanted["config"])
    resolved_out = out.resolve()
    if resolved_out not in sources:
        check_output(out)
        _check_recipe(out, _stored_recipe(out), wanted)
    found = locate_scenes(config.total_scenes, sources, resolved_out)
    to_copy = {i: src for i, src in found.items() if src != resolved_out}
    out.mkdir(parents=True, exist_ok=True)
    fmt.write_json_atomic(out / RUN_FILE, wanted)
    (out / fmt.SCENES_DIR).mkdir(exist_ok=True)
    for i, src in tqdm(sorted(to_copy.items()), desc="merge", unit="scene", disable=not progress):
        copy_scene(src, out, scene_name(i))
    _write_header(out, config, wanted)
    return MergeSummary(config.total_scenes, len(to_copy), len(sources))


STALL_SECONDS = 300.0  # no frame from any worker for this long: a worker is stuck (seen once in Mesa)
# Until a worker reports ready, silence is start-up (a spawned interpreter importing pyrender and making its
# GL context), which on loaded cores takes longer than a short stall limit: it gets at least this long.
STARTUP_SECONDS = 120.0
WORKER_THREAD_VARS = ("LP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")  # threads per render worker


def run_pool(config: GeneratorConfig, selection: Selection, out: Path, platform: str, todo: list[int], workers: int,
             progress: bool, write: bool = True, job=render_scene, stall_seconds: float = STALL_SECONDS,
             restarts: int = 2) -> list[dict]:
    """Render scenes ``todo`` in ``workers`` processes; returns each scene's ``worker.render_scene`` result.

    A pool in which no worker reports a frame for ``stall_seconds`` is killed and started again on the
    scenes not yet finished (a scene is only ever renamed into place whole), at most ``restarts`` times.
    ``job``: the per-scene function (``render_scene``; tests pass one that stalls).
    """
    workers = max(1, min(workers, len(todo)))
    ctx = mp.get_context("spawn")  # a fresh interpreter per worker: no inherited GL state
    frames_q = ctx.Queue()
    bar = tqdm(total=len(todo) * config.frames, unit="frame", desc="render", disable=not progress, smoothing=0.05)
    results: list[dict] = []
    bar.set_postfix_str(f"scenes {config.total_scenes - len(todo)}/{config.total_scenes}")
    # llvmpipe starts one raster thread per core in every context, OpenBLAS and OpenMP one compute thread per
    # core in every process (spinning a while after each call); with one worker per core they only contend.
    env_before = {name: os.environ.get(name) for name in WORKER_THREAD_VARS}
    for name in WORKER_THREAD_VARS:
        os.environ.setdefault(name, str(max(1, default_workers() // workers)))
    remaining = list(todo)
    try:
        for attempt in range(restarts + 1):
            if _pool_pass(ctx, config, selection, out, platform, remaining, workers, write, job, frames_q, bar,
                          results, stall_seconds, len(todo)):
                return results
            done = {r["index"] for r in results}
            remaining = [i for i in remaining if i not in done]
            bar.n = sum(r["frames"] for r in results)  # the stuck pass's unfinished scenes start again
            bar.refresh()
            if attempt < restarts:
                tqdm.write(f"render: no frame for {stall_seconds:.0f} s, a worker is stuck; restarting the workers "
                           f"on the {len(remaining)} scenes left")
        raise UserError(f"rendering stalled: no frame for {stall_seconds:.0f} s, in {restarts + 1} tries; the "
                        f"finished scenes are kept in {out}: run the same command again to resume")
    finally:
        bar.close()
        for name, value in env_before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _pool_pass(ctx, config, selection, out, platform, todo, workers, write, job, frames_q, bar, results,
               stall_seconds, total) -> bool:
    """One pool over ``todo``, appending to ``results``; False when it stalled (the pool is then killed)."""
    with ctx.Pool(workers, initializer=init_worker, initargs=(platform, config.to_dict(), selection.to_dict(), str(out), frames_q)) as pool:
        pending = pool.imap_unordered(partial(job, write=write), todo)
        got, last, heard = 0, time.monotonic(), False
        while got < len(todo):
            try:
                results.append(pending.next(timeout=0.2))
                got, last = got + 1, time.monotonic()
                bar.set_postfix_str(f"scenes {config.total_scenes - total + len(results)}/{config.total_scenes}")
            except mp.TimeoutError:
                pass
            if _drain(frames_q, bar):
                last, heard = time.monotonic(), True
            if time.monotonic() - last > (stall_seconds if heard else max(stall_seconds, STARTUP_SECONDS)):
                return False  # leaving the with block terminates the workers, the stuck one included
        _drain(frames_q, bar)
    return True


def _drain(q, bar) -> int:
    """Empty the workers' queue (frame counts; 0 = a worker is ready) into the bar; returns how many messages."""
    messages, frames = 0, 0
    while True:
        try:
            frames += q.get_nowait()
            messages += 1
        except queue_mod.Empty:
            break
    if frames:
        bar.update(frames)
    return messages
