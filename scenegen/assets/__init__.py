"""Asset libraries: the shapes scenes are built from."""
from .base import SPLITS, Asset, AssetLibrary, Part
from .procedural import ProceduralLibrary

__all__ = ["SPLITS", "Asset", "AssetLibrary", "Part", "ProceduralLibrary"]
