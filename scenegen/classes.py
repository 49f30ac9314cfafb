"""The semantic classes of each protocol, as its manifest defines them (read once per process, on first use).

``shapenet-scene`` (the default, ``assets_manifest.yaml``): the table-top classes of ShapeNet Scene.
``rgbd-scenes`` (``rooms_manifest.yaml``): RGB-D Scenes v2's classes, numbered as DA-RNN's code numbers them.
"""
from __future__ import annotations

from functools import lru_cache

from .manifest import PROTOCOL_CLASSES, ClassSpec, Manifest, load_manifest

PROTOCOLS: tuple[str, ...] = tuple(PROTOCOL_CLASSES)
#: The six classes that stand on the table (the table itself is class "table"); their roles are fixed.
TABLETOP_CLASSES: tuple[str, ...] = ("bottle", "can", "cap", "keyboard", "monitor", "mug")
#: The small objects that stand on the room protocol's tables.
ROOM_OBJECTS: tuple[str, ...] = ("bowl", "cap", "cereal_box", "coffee_mug", "soda_can")


@lru_cache(maxsize=None)
def manifest(protocol: str = "shapenet-scene") -> Manifest:
    return load_manifest(protocol=protocol)


def classes(protocol: str = "shapenet-scene") -> tuple[ClassSpec, ...]:
    """All classes of a protocol, background first, ordered by id."""
    return manifest(protocol).classes


def class_spec(name: str, protocol: str = "shapenet-scene") -> ClassSpec:
    return manifest(protocol).by_name()[name]
