"""``scenegen convert``: any layout to any other that can hold it (``scenegen.layouts``).

Scenes are written one by one into ``.<OUT>.partial`` beside OUT, which is renamed to OUT once every scene
and the layout's index files are written: an interrupted conversion leaves OUT untouched, and the same
command again resumes after the last finished scene."""
from __future__ import annotations

import inspect
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from . import format as fmt
from .dataset import DatasetError
from .layouts import LAYOUTS, DataSpec, open_dataset

RECORD = ".convert.json"
#: what a target layout cannot do without
REQUIRES = {"rgbd-scenes-v2": "label", "darnn-rgbd-scene": "label", "darnn-shapenet-scene": "label"}


@dataclass
class ConvertSummary:
    scenes: int
    frames: int
    resumed: int  # scenes already converted by an earlier, interrupted call
    seconds: float
    notes: list[str] = field(default_factory=list)


def partial_dir(out: Path) -> Path:
    return out.parent / f".{out.name}.partial"


def writer_options(to: str) -> list[str]:
    """The keyword options layout ``to``'s writer takes (its ``write_scene``'s after ``progress``)."""
    params = list(inspect.signature(LAYOUTS[to].write_scene).parameters)
    return params[params.index("progress") + 1:] if "progress" in params else []


def convert(src: DataSpec, out: Path | str, to: str, progress: bool = True, options: dict | None = None) -> ConvertSummary:
    """Convert the dataset ``src`` into layout ``to`` at ``out`` (which must not exist, or be empty);
    ``options``: keyword arguments of the target layout's writer (rgbd-scenes-v2: ``cloud_voxel``)."""
    options = dict(options or {})
    out = Path(out)
    if to not in LAYOUTS:
        raise DatasetError(f"unknown --to {to!r}; expected one of {', '.join(LAYOUTS)}")
    ds = open_dataset(src)
    need = REQUIRES.get(to)
    if need and need not in ds.passes:
        raise DatasetError(f"{to} needs {need}s; this {ds.layout} dataset has none (it has {', '.join(ds.passes)})")
    takes = writer_options(to)
    if set(options) - set(takes):
        raise DatasetError(f"{to} takes no option {', '.join(sorted(set(options) - set(takes)))} "
                           f"({'its options: ' + ', '.join(takes) if takes else 'it takes none'})")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out} exists and is not empty; convert into a new folder")
    if Path(src.path).resolve() == out.resolve():
        raise DatasetError("the source and OUT are the same folder")
    work = partial_dir(out)
    # the source by its resolved folder: the same command from another working directory resumes
    request = {"source": {**src.to_dict(), "path": str(Path(src.path).resolve())}, "to": to, "options": options}
    done: list[str] = []
    if (work / RECORD).is_file():
        rec = fmt.read_json(work / RECORD)
        if {k: rec.get(k) for k in request} != request:
            raise DatasetError(f"{work} holds an interrupted conversion of another request ({rec.get('source', {}).get('path')} "
                               f"to {rec.get('to')}); remove it or convert into another folder")
        done = list(rec.get("done", []))
    elif work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    mod = LAYOUTS[to]
    resumed = len(done)
    t0 = time.perf_counter()
    names, frames = ds.scene_names(), 0
    for name in tqdm(names, desc=f"convert to {to}", unit="scene", disable=not progress):
        scene = ds.scene(name)
        frames += len(scene)
        if name in done:
            continue
        mod.write_scene(ds, scene, work, progress, **options)
        done.append(name)
        fmt.write_json_atomic(work / RECORD, {**request, "done": done})
    ds.source = {**ds.source, "converted": {"by": "scenegen convert", "from": src.to_dict(),
                                            "at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}}
    notes = mod.finish(ds, work, **options)
    (work / RECORD).unlink()
    if out.exists():
        out.rmdir()  # empty, checked above
    os.replace(work, out)
    return ConvertSummary(len(names), frames, resumed, time.perf_counter() - t0, notes)
