"""The semantic classes of the ShapeNet Scene protocol (ids and colours as in PROTOCOL.md)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    color: tuple[int, int, int]
    size: float  # real-world longest side, metres (0 for background)


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "background", (0, 0, 0), 0.0),
    SemanticClass(1, "table", (255, 0, 0), 1.0),
    SemanticClass(2, "monitor", (0, 255, 0), 0.4),
    SemanticClass(3, "bottle", (0, 0, 255), 0.2),
    SemanticClass(4, "mug", (255, 255, 0), 0.2),
    SemanticClass(5, "can", (255, 0, 255), 0.2),
    SemanticClass(6, "keyboard", (0, 255, 255), 0.4),
    SemanticClass(7, "cap", (188, 0, 0), 0.3),
)

BY_NAME: dict[str, SemanticClass] = {c.name: c for c in CLASSES}

#: The six classes that stand on the table (the table itself is class 1).
TABLETOP_CLASSES: tuple[str, ...] = ("bottle", "can", "cap", "keyboard", "monitor", "mug")
