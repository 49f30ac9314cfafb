"""Published figures made from a committed run: the marked sections of README.md and docs/*.md.

A section is opened by ``<!-- results: FOLDER NAME -->`` and closed by ``<!-- /results -->``; FOLDER is a
results folder relative to the checkout (its results.json committed), NAME one of ``tables.sections``
(a table, the paper's numbers beside it, or ``provenance``). ``darnn-bench tables FOLDER --docs``
rewrites every section naming FOLDER; ``stale_sections`` lists the sections that differ from what their
folder gives today (a test fails on any), so a table in the docs cannot drift from its run. ``publish``
copies a run's small outputs into such a folder (``darnn-bench tables RUN --publish FOLDER``).
"""
from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from scenegen import format as fmt
from scenegen.errors import UserError

from .provenance import CALL_FILE, CallRecord
from .tables import sections

ROOT = Path(__file__).resolve().parents[1]
SECTION = re.compile(r"(<!-- results: (?P<folder>\S+) (?P<name>\S+) -->\n)(?P<body>.*?)(<!-- /results -->)", re.S)


@dataclass(frozen=True)
class Section:
    file: Path
    folder: str
    name: str
    body: str


def doc_files(root: Path = ROOT) -> list[Path]:
    """README.md and every page under docs/ (the generated CLI pages left out)."""
    return [root / "README.md"] + sorted(p for p in (root / "docs").rglob("*.md") if "cli" not in p.parts)


def find_sections(files: list[Path]) -> list[Section]:
    found = []
    for f in files:
        for m in SECTION.finditer(f.read_text()):
            found.append(Section(f, m["folder"], m["name"], m["body"]))
    return found


def _blocks(folder: Path, cache: dict) -> dict[str, str]:
    if folder not in cache:
        path = folder / "results.json"
        if not path.is_file():
            raise UserError(f"{folder} has no results.json: a marked section names a run that is not there")
        cache[folder] = sections(fmt.read_json(path))
    return cache[folder]


def _body(blocks: dict[str, str], sec: Section) -> str:
    if sec.name not in blocks:
        raise UserError(f"{sec.file}: section {sec.name!r} of {sec.folder}: that run has no such piece (it has "
                        f"{', '.join(blocks)})")
    return "\n" + blocks[sec.name].rstrip("\n") + "\n\n"


def stale_sections(root: Path = ROOT) -> list[Section]:
    """The marked sections whose text is not what their folder's results.json gives today."""
    cache: dict = {}
    return [s for s in find_sections(doc_files(root)) if s.body != _body(_blocks(root / s.folder, cache), s)]


def rewrite(folder: Path, root: Path = ROOT) -> list[Section]:
    """Every section naming ``folder`` rewritten from its results.json (files replaced atomically); returns
    the sections whose text changed."""
    folder = Path(folder).resolve()
    try:
        rel = str(folder.relative_to(root.resolve()))
    except ValueError:
        raise UserError(f"{folder} is outside the checkout {root}: published runs live in it") from None
    blocks = _blocks(folder, {})
    changed = []
    for f in doc_files(root):
        text = f.read_text()

        def replace(m: re.Match) -> str:
            if m["folder"] != rel:
                return m[0]
            sec = Section(f, m["folder"], m["name"], m["body"])
            body = _body(blocks, sec)
            if body != m["body"]:
                changed.append(sec)
            return m[1] + body + m[5]

        new = SECTION.sub(replace, text)
        if new != text:
            tmp = f.with_name(f".{f.name}.tmp-{os.getpid()}")
            tmp.write_text(new)
            os.replace(tmp, f)
    return changed


#: What a published folder holds of a run: its record, tables, report and figures, each cell's record, the
#: KinectFusion trajectories and each training's settings and curves; never checkpoints, predictions or maps
PUBLISHED = ("*.json", "*.csv", "*.tex", "*.md", "*.png", "cells/*.json", "kinfu/*.txt",
             "train/*/seed*/train_config.json", "train/*/seed*/losses.json")
MAX_PUBLISHED_BYTES = 4 * 2 ** 20  # a file larger than this is not a small output


def publish(run: Path, dest: Path) -> list[Path]:
    """Copy the small outputs of the results folder ``run`` (``PUBLISHED``) into ``dest``, replacing a
    folder published before; files of ``dest`` the run does not have (a hand-written RUN.md, logs/) are
    kept. Written beside ``dest`` and renamed into place, so a failure leaves ``dest`` as it was. Returns
    the copied files' paths in ``dest``."""
    run, dest = Path(run), Path(dest)
    if not (run / "results.json").is_file():
        raise UserError(f"{run} has no results.json: not a results folder of darnn-bench run")
    if dest.resolve() == run.resolve():
        raise UserError(f"--publish {dest} is the run's own folder")
    if (run / CALL_FILE).exists():
        calls = CallRecord.interrupted(run)  # [] when the file is unreadable (hand-made)
        when = f" (started {calls[0].get('started')}, last record {calls[-1].get('last')})" if calls else ""
        raise UserError(f"{run / CALL_FILE}: a darnn-bench run call{when} is in flight or was killed, and "
                        f"results.json does not count it; resume it (the same command) before publishing")
    if dest.exists() and not (dest / "results.json").is_file() and any(dest.iterdir()):
        raise UserError(f"{dest} exists and is not a published run (no results.json): not overwritten")
    files = sorted({p.relative_to(run) for pat in PUBLISHED for p in run.glob(pat) if p.is_file()})
    big = [f for f in files if (run / f).stat().st_size > MAX_PUBLISHED_BYTES]
    if big:
        raise UserError(f"{run / big[0]} is {(run / big[0]).stat().st_size / 2 ** 20:.1f} MiB: a published run "
                        f"holds small outputs only (at most {MAX_PUBLISHED_BYTES // 2 ** 20} MiB a file)")
    tmp, old = (dest.with_name(f".{dest.name}.{kind}-{os.getpid()}") for kind in ("tmp", "old"))
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        for f in files:
            (tmp / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(run / f, tmp / f)
        if dest.exists():
            for p in dest.rglob("*"):
                rel = p.relative_to(dest)
                if p.is_file() and not (tmp / rel).exists():  # the folder's own notes
                    (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy2(p, tmp / rel)
    except OSError as e:  # a full disk, an unreadable file: dest untouched, no half-copied folder left
        shutil.rmtree(tmp, ignore_errors=True)
        raise UserError(f"--publish {dest}: copying failed ({e}); {dest} is as it was") from None
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    shutil.rmtree(old, ignore_errors=True)
    return [dest / f for f in files]
