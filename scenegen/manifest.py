"""Loading and validating ``assets_manifest.yaml``: the classes and where their shapes come from."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from .errors import UserError

DEFAULT_PATH = Path(__file__).resolve().parents[1] / "assets_manifest.yaml"
SOURCES = ("shapenet", "folder", "procedural")
#: The classes the toolkit has procedural families and a protocol role for.
KNOWN_CLASSES = ("background", "table", "monitor", "bottle", "mug", "can", "keyboard", "cap")


class ManifestError(UserError, ValueError):
    """The manifest is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class ClassSpec:
    id: int
    name: str
    color: tuple[int, int, int]
    size: float = 0.0  # real-world longest side, metres (0 for background)
    synset: str = ""
    paper_instances: int = 0
    sources: tuple[str, ...] = ()


@dataclass(frozen=True)
class Manifest:
    path: Path
    classes: tuple[ClassSpec, ...]

    def by_name(self) -> dict[str, ClassSpec]:
        return {c.name: c for c in self.classes}


def manifest_path() -> Path:
    return Path(os.environ.get("SCENEGEN_MANIFEST", DEFAULT_PATH))


def load_manifest(path: Path | str | None = None) -> Manifest:
    path = Path(path) if path is not None else manifest_path()
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ManifestError(f"{path}: cannot read the manifest ({e.strerror})") from None
    except yaml.YAMLError as e:
        raise ManifestError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("classes"), list):
        raise ManifestError(f"{path}: needs a top-level 'classes' list")
    if data.get("version") != 1:
        raise ManifestError(f"{path}: version must be 1, got {data.get('version')!r}")
    classes = [_parse_class(path, i, entry) for i, entry in enumerate(data["classes"])]
    _check_unique(path, classes)
    return Manifest(path, tuple(sorted(classes, key=lambda c: c.id)))


def _parse_class(path: Path, index: int, entry) -> ClassSpec:
    where = f"{path}: classes[{index}]"
    if not isinstance(entry, dict):
        raise ManifestError(f"{where} must be a mapping")
    name = entry.get("name")
    if name is not None:
        where = f"{path}: class {name!r}"

    def need(field: str):
        if field not in entry:
            raise ManifestError(f"{where}: missing field '{field}'")
        return entry[field]

    if name not in KNOWN_CLASSES:
        raise ManifestError(f"{where}: unknown class name (field 'name'); known: {', '.join(KNOWN_CLASSES)}")
    cid = need("id")
    if not isinstance(cid, int) or isinstance(cid, bool) or not 0 <= cid <= 255:
        raise ManifestError(f"{where}: field 'id' must be an integer in 0..255, got {cid!r}")
    color = need("color")
    if not (isinstance(color, list) and len(color) == 3
            and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in color)):
        raise ManifestError(f"{where}: field 'color' must be three integers in 0..255, got {color!r}")
    unknown = sorted(set(entry) - {"id", "name", "color", "size", "synset", "paper_instances", "sources"})
    if unknown:
        raise ManifestError(f"{where}: unknown field '{unknown[0]}'")
    if name == "background":
        if cid != 0:
            raise ManifestError(f"{where}: field 'id' of background must be 0")
        return ClassSpec(0, name, tuple(color))
    size = need("size")
    if not isinstance(size, (int, float)) or isinstance(size, bool) or not size > 0:
        raise ManifestError(f"{where}: field 'size' must be a positive number of metres, got {size!r}")
    synset = need("synset")
    if not (isinstance(synset, str) and len(synset) == 8 and synset.isdigit()):
        raise ManifestError(f"{where}: field 'synset' must be an 8-digit string, got {synset!r}")
    count = need("paper_instances")
    if not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise ManifestError(f"{where}: field 'paper_instances' must be a positive integer, got {count!r}")
    sources = need("sources")
    if not (isinstance(sources, list) and sources and all(s in SOURCES for s in sources)
            and len(set(sources)) == len(sources)):
        raise ManifestError(f"{where}: field 'sources' must be a list of distinct values from "
                            f"{', '.join(SOURCES)}, got {sources!r}")
    return ClassSpec(cid, name, tuple(color), float(size), synset, count, tuple(sources))


def _check_unique(path: Path, classes: list[ClassSpec]) -> None:
    for field in ("id", "name"):
        seen = set()
        for c in classes:
            value = getattr(c, field)
            if value in seen:
                raise ManifestError(f"{path}: field '{field}' {value!r} appears twice")
            seen.add(value)
    missing = sorted(set(KNOWN_CLASSES) - {c.name for c in classes})
    if missing:
        raise ManifestError(f"{path}: no entry for class '{missing[0]}'")
