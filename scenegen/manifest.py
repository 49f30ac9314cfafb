"""Loading and validating ``assets_manifest.yaml``: the classes and where their shapes come from."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from .errors import UserError

DEFAULT_PATH = Path(__file__).resolve().parents[1] / "assets_manifest.yaml"
ROOMS_PATH = Path(__file__).resolve().parents[1] / "rooms_manifest.yaml"
SOURCES = ("shapenet", "folder", "procedural")
#: The classes the toolkit has procedural families and a protocol role for, per protocol.
KNOWN_CLASSES = ("background", "table", "monitor", "bottle", "mug", "can", "keyboard", "cap")
ROOM_CLASSES = ("background", "bowl", "cap", "cereal_box", "coffee_mug", "coffee_table", "office_chair", "soda_can",
                "sofa", "table")
PROTOCOL_CLASSES = {"shapenet-scene": KNOWN_CLASSES, "rgbd-scenes": ROOM_CLASSES}
#: Each protocol's manifest and the environment variable that names another.
PROTOCOL_MANIFESTS = {"shapenet-scene": ("SCENEGEN_MANIFEST", DEFAULT_PATH),
                      "rgbd-scenes": ("SCENEGEN_ROOMS_MANIFEST", ROOMS_PATH)}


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


def manifest_path(protocol: str = "shapenet-scene") -> Path:
    variable, default = PROTOCOL_MANIFESTS[protocol]
    return Path(os.environ.get(variable, default))


def load_manifest(path: Path | str | None = None, protocol: str = "shapenet-scene") -> Manifest:
    """The manifest at ``path`` (default: the protocol's), checked against the protocol's classes."""
    path = Path(path) if path is not None else manifest_path(protocol)
    known = PROTOCOL_CLASSES[protocol]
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
    classes = [_parse_class(path, i, entry, known) for i, entry in enumerate(data["classes"])]
    _check_unique(path, classes, known)
    return Manifest(path, tuple(sorted(classes, key=lambda c: c.id)))


def _parse_class(path: Path, index: int, entry, known: tuple[str, ...]) -> ClassSpec:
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

    if name not in known:
        raise ManifestError(f"{where}: unknown class name (field 'name'); known: {', '.join(known)}")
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
    if name == "background" and cid != 0:
        raise ManifestError(f"{where}: field 'id' of background must be 0")
    if name == "background" and "sources" not in entry:  # nothing drawn: the empty space around the scene
        return ClassSpec(0, name, tuple(color))
    size = need("size")
    if not isinstance(size, (int, float)) or isinstance(size, bool) or not size > 0:
        raise ManifestError(f"{where}: field 'size' must be a positive number of metres, got {size!r}")
    # a synset is needed only where ShapeNet is a source (it has no cereal box, and no room)
    wanted = isinstance(entry.get("sources"), list) and "shapenet" in entry["sources"]
    synset = need("synset") if wanted else entry.get("synset", "")
    if (wanted or synset != "") and not (isinstance(synset, str) and len(synset) == 8 and synset.isdigit()):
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


def _check_unique(path: Path, classes: list[ClassSpec], known: tuple[str, ...]) -> None:
    for field in ("id", "name"):
        seen = set()
        for c in classes:
            value = getattr(c, field)
            if value in seen:
                raise ManifestError(f"{path}: field '{field}' {value!r} appears twice")
            seen.add(value)
    missing = sorted(set(known) - {c.name for c in classes})
    if missing:
        raise ManifestError(f"{path}: no entry for class '{missing[0]}'")
