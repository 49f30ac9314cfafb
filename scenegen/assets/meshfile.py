"""Loading a mesh file (OBJ with its MTL and textures, PLY, STL, GLB/glTF, OFF) into asset parts.

Each geometry of the file becomes a Part: Z-up, winding made consistent (and
outward where the surface is closed), texture coordinates kept per face
corner, the texture image when there is one. Open surfaces are drawn
two-sided in colour too.
"""
from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import trimesh

from ..errors import UserError
from .base import Part, normalise_origin

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
#: Turns Y-up (ShapeNet, glTF) into Z-up: +Y becomes +Z, and ShapeNet's front (-Z) becomes +Y.
Y_UP_TO_Z_UP = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])


class AssetLoadError(UserError, ValueError):
    """A mesh file that cannot be used."""


def missing_textures(path: Path) -> list[str]:
    """Texture files an OBJ's material libraries name that do not exist."""
    path = Path(path)
    if path.suffix.lower() != ".obj":
        return []
    missing = []
    for lib in re.findall(r"^\s*mtllib\s+(.+?)\s*$", path.read_text(errors="replace"), flags=re.M):
        mtl = path.parent / lib
        if not mtl.is_file():
            missing.append(lib)
            continue
        for tex in re.findall(r"^\s*map_Kd\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", mtl.read_text(errors="replace"), flags=re.M):
            if not (mtl.parent / tex).is_file():
                missing.append(tex)
    return missing


def _material_of(geom: trimesh.Trimesh) -> tuple[tuple[float, float, float, float], np.ndarray | None]:
    """(linear RGBA colour, sRGB texture image or None) of a loaded geometry."""
    visual = geom.visual
    image, color = None, None
    material = getattr(visual, "material", None)
    if material is not None:
        image = getattr(material, "image", None)
        if image is None:
            image = getattr(material, "baseColorTexture", None)
        factor = getattr(material, "baseColorFactor", None)
        if factor is None:
            factor = getattr(material, "diffuse", None)
        if factor is not None:
            color = np.asarray(factor, dtype=np.float64)[:4] / 255.0
    elif visual.kind in ("vertex", "face"):
        color = np.asarray(visual.main_color, dtype=np.float64) / 255.0
    if image is not None and getattr(visual, "uv", None) is None:
        image = None  # a texture needs coordinates
    if color is None or image is not None:
        color = np.ones(4) if image is not None else np.array([0.7, 0.7, 0.7, 1.0])
    srgb = np.clip(color[:3], 0, 1)
    rgba = (*(srgb ** 2.2), float(color[3]) if len(color) > 3 else 1.0)  # MTL/glTF factors are sRGB
    tex = None if image is None else np.asarray(image.convert("RGB"), dtype=np.uint8)
    return tuple(float(v) for v in rgba), tex


def _part_of(geom: trimesh.Trimesh) -> Part:
    color, tex = _material_of(geom)
    uv = None
    if tex is not None:
        uv = np.asarray(geom.visual.uv, dtype=np.float64)[geom.faces].copy()  # (F, 3, 2)
    solid = trimesh.Trimesh(geom.vertices.copy(), geom.faces.copy(), process=False)
    solid.merge_vertices(merge_tex=True, merge_norm=True)  # weld UV seams so the topology is seen
    before = solid.faces.copy()
    trimesh.repair.fix_winding(solid)  # consistent winding: labels and normals without holes
    if solid.is_watertight:
        trimesh.repair.fix_inversion(solid)  # closed surfaces face outwards
    flipped = ~(solid.faces == before).all(axis=1)
    if uv is not None and flipped.any():
        uv[flipped] = uv[flipped][:, ::-1]  # corners follow their reversed faces
    return Part(solid, color, 0.0, 0.6, double_sided=not solid.is_watertight, texture=tex, uv=uv)


def load_parts(path: Path | str, up: str = "z", log: logging.Logger | None = None) -> list[Part]:
    """Parts of a mesh file, Z-up with the origin at the bottom centre, in the file's units.

    up: "z" (the file is Z-up already) or "y" (Y-up, like ShapeNet and glTF). Raises AssetLoadError
    for an unreadable or empty file. Missing textures are logged and the parts render untextured.
    """
    path = Path(path)
    if up not in ("z", "y"):
        raise ValueError(f"up must be 'z' or 'y', got {up!r}")
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as e:  # trimesh raises many kinds for bad files
        raise AssetLoadError(f"{path}: unreadable ({type(e).__name__}: {e})") from None
    geoms = loaded.dump(concatenate=False) if isinstance(loaded, trimesh.Scene) else [loaded]
    geoms = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not geoms:
        raise AssetLoadError(f"{path}: no triangles")
    for tex in missing_textures(path):
        (log or logging.getLogger(__name__)).warning("%s: texture %s is missing; rendering it untextured", path, tex)
    parts = [_part_of(g) for g in geoms]
    if up == "y":
        for p in parts:
            p.mesh.apply_transform(Y_UP_TO_Z_UP)
    extent = np.ptp(np.concatenate([p.mesh.vertices for p in parts]), axis=0)
    if not np.isfinite(extent).all() or extent.max() <= 0:
        raise AssetLoadError(f"{path}: degenerate geometry (extent {extent.tolist()})")
    return normalise_origin(parts)
