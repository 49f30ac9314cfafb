"""Asset libraries over folders of real meshes, and the composite that picks a source per class.

* ``shapenet``: a ShapeNetCore v2 tree, ``<root>/<synset>/<model_id>/models/model_normalized.obj``
  (Y-up, front -Z, unit diagonal, not centred; made Z-up, bottom-centred and scaled by the composer).
* ``folder``: ``<root>/<class name>/**/<file>.{obj,ply,stl,glb,gltf,off}``, Z-up unless told Y-up.

The main process scans the sources once (``select_assets``): each candidate is
loaded, unreadable or empty files are skipped with a warning and counted, and at
most the manifest's ``paper_instances`` models are kept per class. The result is
a plain dict (recorded in dataset.json and handed to the render workers), so
every process sees the same models in the same splits.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

from ..config import AssetConfig
from ..errors import UserError
from ..manifest import ClassSpec
from .base import SPLITS, Asset, AssetCache, pick_split, split_ids
from .meshfile import MESH_SUFFIXES, AssetLoadError, load_parts
from .procedural import SOURCE as PROCEDURAL, ProceduralLibrary

log = logging.getLogger("scenegen.assets")


class AssetSelectionError(UserError, ValueError):
    """A class has no usable shapes."""


@dataclass
class ClassAssets:
    source: str
    root: str | None
    up: str
    train: list[str]  # model ids (for file sources: paths relative to root)
    test: list[str]
    val: list[str] = field(default_factory=list)  # only when the dataset has val scenes


@dataclass
class Selection:
    classes: dict[str, ClassAssets]
    skipped: list[dict] = field(default_factory=list)  # {class, source, model_id, reason}

    def to_dict(self) -> dict:
        # an empty val pool is left out: a dataset without val scenes records what it always did
        return {"classes": {k: {f: ids for f, ids in asdict(v).items() if f != "val" or ids}
                            for k, v in self.classes.items()}, "skipped": self.skipped}

    @classmethod
    def from_dict(cls, data: dict) -> "Selection":
        return cls({k: ClassAssets(**v) for k, v in data["classes"].items()}, list(data.get("skipped", [])))


def shapenet_candidates(root: Path, spec: ClassSpec) -> list[str]:
    """Model ids under ``root/<synset>/`` that have a models/model_normalized.obj, sorted."""
    synset = Path(root) / spec.synset
    if not synset.is_dir():
        return []
    return sorted(p.name for p in synset.iterdir() if (p / "models" / "model_normalized.obj").is_file())


def shapenet_file(root: str, spec: ClassSpec, model_id: str) -> Path:
    return Path(root) / spec.synset / model_id / "models" / "model_normalized.obj"


def folder_candidates(root: Path, spec: ClassSpec) -> list[str]:
    """Mesh files under ``root/<class name>/`` (any depth), as sorted relative paths."""
    folder = Path(root) / spec.name
    if not folder.is_dir():
        return []
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.suffix.lower() in MESH_SUFFIXES
                  and p.is_file())


def _file_of(source: str, root: str, spec: ClassSpec, model_id: str) -> Path:
    return shapenet_file(root, spec, model_id) if source == "shapenet" else Path(root) / spec.name / model_id


def _scan(source: str, root: str, up: str, spec: ClassSpec, skipped: list[dict], progress: bool) -> list[str]:
    """Candidates that load, in order, until ``paper_instances`` are found."""
    ids = shapenet_candidates(Path(root), spec) if source == "shapenet" else folder_candidates(Path(root), spec)
    good: list[str] = []
    for model_id in tqdm(ids, desc=f"check {source}/{spec.name}", unit="mesh", disable=not progress or not ids,
                         leave=False):
        if len(good) >= spec.paper_instances:
            break
        try:
            load_parts(_file_of(source, root, spec, model_id), up, log)
            good.append(model_id)
        except AssetLoadError as e:
            log.warning("skipping %s", e)
            skipped.append({"class": spec.name, "source": source, "model_id": model_id, "reason": str(e)})
    return good


def select_assets(specs: list[ClassSpec], cfg: AssetConfig, progress: bool = False, val: bool = False) -> Selection:
    """For each class, the first source of its manifest list that yields at least two usable models
    (one per split; three with ``val``), with its train and test (and val) model ids."""
    roots = {"shapenet": (cfg.shapenet_root, "y"), "folder": (cfg.assets_dir, cfg.assets_up)}
    for name, (root, _) in roots.items():
        if root is not None and not Path(root).is_dir():
            flag = "--shapenet-root" if name == "shapenet" else "--assets-dir"
            raise AssetSelectionError(f"{flag} {root} is not a folder")
    chosen: dict[str, ClassAssets] = {}
    skipped: list[dict] = []
    for spec in specs:
        if not spec.sources:  # background with nothing to draw (the table-top protocol)
            continue
        for source in spec.sources:
            if source == PROCEDURAL:
                pools = [ProceduralLibrary().model_ids(spec.name, s) for s in SPLITS if val or s != "val"]
                chosen[spec.name] = ClassAssets(PROCEDURAL, None, "z", *pools)
                break
            root, up = roots[source]
            if root is None:
                continue
            good = _scan(source, root, up, spec, skipped, progress)
            need = 3 if val else 2
            if len(good) >= need:
                chosen[spec.name] = ClassAssets(source, str(root), up, *split_ids(good, val))
                break
            if good:
                log.warning("%s has only %d usable %s model(s); splits %s need %d", source, len(good), spec.name,
                            "/".join(SPLITS[:need]), need)
        else:
            raise AssetSelectionError(f"class {spec.name} has no usable shapes from its sources "
                                      f"({', '.join(spec.sources)}); add models or allow 'procedural' in the manifest")
    return Selection(chosen, skipped)


class SelectedLibrary:
    """The AssetLibrary of a Selection: model ids per split, assets loaded on demand (small LRU)."""

    def __init__(self, selection: Selection, specs: dict[str, ClassSpec]):
        self.selection = selection
        self.specs = specs
        self._procedural = ProceduralLibrary()
        self._cache = AssetCache()

    def model_ids(self, class_name: str, split: str) -> list[str]:
        chosen = self.selection.classes[class_name]
        return pick_split(chosen.train, chosen.test, chosen.val, split)

    def load(self, class_name: str, model_id: str) -> Asset:
        chosen = self.selection.classes[class_name]
        if chosen.source == PROCEDURAL:
            return self._procedural.load(class_name, model_id)
        path = _file_of(chosen.source, chosen.root, self.specs[class_name], model_id)
        return self._cache.get((class_name, model_id),
                               lambda: Asset(class_name, model_id, chosen.source, load_parts(path, chosen.up, log)))
