"""The semantic classes, as ``assets_manifest.yaml`` defines them (read once per process, on first use)."""
from __future__ import annotations

from functools import lru_cache

from .manifest import ClassSpec, Manifest, load_manifest

#: The six classes that stand on the table (the table itself is class "table"); their roles are fixed.
TABLETOP_CLASSES: tuple[str, ...] = ("bottle", "can", "cap", "keyboard", "monitor", "mug")


@lru_cache(maxsize=None)
def manifest() -> Manifest:
    return load_manifest()


def classes() -> tuple[ClassSpec, ...]:
    """All classes, background first, ordered by id."""
    return manifest().classes


def class_spec(name: str) -> ClassSpec:
    return manifest().by_name()[name]
