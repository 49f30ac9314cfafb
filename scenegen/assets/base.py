"""The asset-library interface: where the shapes of a scene come from.

A library hands out :class:`Asset` objects by class name and model id. Meshes
are Z-up with the origin at the centre of the bottom face of their bounding
box, in the source's own units; the scene composer scales them to the class's
real-world size. Train, test and val scenes draw from disjoint model-id pools.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable, Hashable, Protocol, Sequence

import numpy as np
import trimesh

SPLITS = ("train", "test", "val")


def split_ids(ids: Sequence[str], val: bool = False) -> tuple[list[str], list[str], list[str]]:
    """Sorted ids as (train, test, val): the first half (rounded up) train, the rest test; with ``val`` the
    rest is halved again, its first half (rounded up) test and the others val. No model is in two pools."""
    ids = sorted(ids)
    n_train = (len(ids) + 1) // 2
    rest = ids[n_train:]
    n_test = (len(rest) + 1) // 2 if val else len(rest)
    return ids[:n_train], rest[:n_test], rest[n_test:]


def pick_split(train: Sequence[str], test: Sequence[str], val: Sequence[str], split: str) -> list[str]:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {SPLITS}")
    return list({"train": train, "test": test, "val": val}[split])


class AssetCache:
    """A small LRU of loaded assets. Small on purpose: a dataset touches hundreds of models, each one
    cached holds its meshes and trimesh's derived caches, and making one again takes milliseconds."""

    def __init__(self, size: int = 16):
        self.size = size
        self._items: OrderedDict[Hashable, "Asset"] = OrderedDict()

    def get(self, key: Hashable, make: Callable[[], "Asset"]) -> "Asset":
        if key in self._items:
            self._items.move_to_end(key)
            return self._items[key]
        asset = self._items[key] = make()
        while len(self._items) > self.size:
            self._items.popitem(last=False)
        return asset


@dataclass
class Part:
    """One piece of an asset with a single material."""

    mesh: trimesh.Trimesh
    color: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)  # linear RGBA in [0, 1]
    metallic: float = 0.0
    roughness: float = 0.6
    double_sided: bool = False  # draw back faces in colour too (open or badly wound meshes)
    texture: np.ndarray | None = None  # (H, W, 3) uint8 sRGB image, multiplied by ``color``
    uv: np.ndarray | None = None  # (F, 3, 2) texture coordinates per face corner (v = 0 at the image bottom)


@dataclass
class Asset:
    class_name: str
    model_id: str
    source: str
    parts: list[Part] = field(default_factory=list)

    def mesh(self) -> trimesh.Trimesh:
        """All parts as one mesh (for geometry: footprints, distances)."""
        return trimesh.util.concatenate([p.mesh for p in self.parts])

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds over all parts."""
        b = np.array([p.mesh.bounds for p in self.parts])
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])


class AssetLibrary(Protocol):
    """Anything that can list and load shapes per class."""

    def model_ids(self, class_name: str, split: str) -> Sequence[str]:
        """The model ids of ``class_name`` that scenes of ``split`` may use."""

    def load(self, class_name: str, model_id: str) -> Asset:
        """The asset, deterministic for a given (class_name, model_id)."""


def normalise_origin(parts: list[Part]) -> list[Part]:
    """Move parts so that the bottom centre of their joint bounding box is the origin."""
    bounds = Asset("", "", "", parts).bounds
    shift = -np.array([(bounds[0, 0] + bounds[1, 0]) / 2, (bounds[0, 1] + bounds[1, 1]) / 2, bounds[0, 2]])
    for p in parts:
        p.mesh.apply_translation(shift)
    return parts
