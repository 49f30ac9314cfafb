"""Rendering the four passes of a frame with pyrender.

Per frame there are two draws of one pyrender scene:

* colour: shaded with point and ambient lights, 4x MSAA (anti-aliased RGB);
* labels: pyrender's SEG pass with multisampling off, drawing two-sided copies
  of every mesh with colour (class id, instance id, 0). Its depth buffer is the
  stored depth, so depth, class and instance agree pixel for pixel and carry no
  anti-aliasing blend. Two-sided copies are needed because pyrender culls back
  faces in SEG passes regardless of material or flags, which leaves holes where
  a mesh's winding is inconsistent or its inside is visible (a mug).

The colour pass uses scenegen's own fragment shader (``shaders/lit.frag``),
cheaper than pyrender's PBR one on Mesa's CPU rasteriser; pyrender's vertex
shader and its other programs are used as they are.

Import this module only after ``scenegen.gl.activate``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyrender
import pyrender.renderer
import trimesh
from pyrender.shader_program import ShaderProgramCache

#: pyrender binds at most MAX_N_LIGHTS lights of a kind (4), the nearest first; the protocol has up to 6.
#: Its renderer reads this module global whenever it sizes the light arrays.
MAX_POINT_LIGHTS = 8
pyrender.renderer.MAX_N_LIGHTS = max(pyrender.renderer.MAX_N_LIGHTS, MAX_POINT_LIGHTS)

from .compose import SceneSpec
from .geometry import CV_TO_GL


@dataclass
class FramePasses:
    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32, metres, planar z; 0 = no surface
    label: np.ndarray  # (H, W) uint8 class id
    instance: np.ndarray  # (H, W) uint8 instance id


LIT_SHADER = Path(__file__).parent / "shaders" / "lit.frag"


class _ShaderCache(ShaderProgramCache):
    """pyrender's shader cache with the colour pass's mesh.frag swapped for LIT_SHADER."""

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        if fragment_shader == "mesh.frag":
            fragment_shader = str(LIT_SHADER)  # absolute: os.path.join keeps it as it is
        return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)


class _OrderedScene(pyrender.Scene):
    """A pyrender.Scene that hands its mesh and light nodes out sorted by name.

    pyrender keeps nodes in sets, ordered by memory address, and draws meshes
    and sums lights in that order: depth ties and the last bit of a pixel's
    light sum would then change from run to run, and "same seed, same bytes"
    would not hold.
    """

    @property
    def mesh_nodes(self):
        return sorted(self._mesh_nodes, key=lambda n: n.name)

    @property
    def light_nodes(self):
        return sorted(self._point_light_nodes | self._spot_light_nodes | self._directional_light_nodes,
                      key=lambda n: n.name)


def two_sided(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with every face also present with reversed winding."""
    faces = np.concatenate([mesh.faces, mesh.faces[:, ::-1]])
    return trimesh.Trimesh(mesh.vertices.copy(), faces, process=False)


def corner_normals(mesh: trimesh.Trimesh, crease_deg: float = 30.0, chunk: int = 20000) -> np.ndarray:
    """(F, 3, 3) shading normals per face corner: the normals of the faces around the corner's vertex
    that turn less than ``crease_deg`` from the corner's own face, weighted by their angle at that
    vertex (so the result does not depend on how a surface is triangulated). Smooth on curves,
    sharp on edges."""
    fn = mesh.face_normals
    angles = mesh.face_angles  # (F, 3) interior angle at each corner
    around = mesh.vertex_faces  # (V, max degree), padded with -1
    cos = np.cos(np.radians(crease_deg))
    out = np.empty((len(mesh.faces), 3, 3))
    for start in range(0, len(mesh.faces), chunk):
        faces = mesh.faces[start:start + chunk]
        adj = around[faces]  # (f, 3, D)
        valid = adj >= 0
        adj = np.where(valid, adj, 0)
        own = fn[start:start + len(faces)][:, None, None, :]
        keep = valid & ((fn[adj] * own).sum(-1) > cos)
        corner = (mesh.faces[adj] == faces[:, :, None, None]).argmax(-1)  # where the vertex sits in each face
        weight = angles[adj, corner] * keep
        n = (fn[adj] * weight[..., None]).sum(axis=2)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        out[start:start + len(faces)] = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), own[:, :, 0])
    return out


def _colour_primitive(part) -> pyrender.Primitive:
    """A non-indexed pyrender primitive of a part: corners carry their own normals and UVs."""
    mesh = part.mesh
    positions = mesh.vertices[mesh.faces].reshape(-1, 3)
    normals = corner_normals(mesh).reshape(-1, 3)
    texture, uv = None, None
    if part.texture is not None and part.uv is not None:
        texture = pyrender.Texture(source=np.ascontiguousarray(part.texture), source_channels="RGB")
        uv = part.uv.reshape(-1, 2)
    material = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=part.color, metallicFactor=part.metallic, roughnessFactor=part.roughness,
        doubleSided=part.double_sided, baseColorTexture=texture)
    return pyrender.Primitive(positions=positions.astype(np.float32), normals=normals.astype(np.float32),
                              texcoord_0=None if uv is None else uv.astype(np.float32), material=material)


def _scaled_pose(pose: np.ndarray, scale: float) -> np.ndarray:
    return pose @ np.diag([scale, scale, scale, 1.0])


class FrameRenderer:
    """One OpenGL context rendering frames of one scene at a time (not thread-safe)."""

    def __init__(self, width: int, height: int, K: np.ndarray, znear: float = 0.05, zfar: float = 20.0):
        self.width, self.height = width, height
        # pyrender puts the principal point on pixel corners; +0.5 moves pixel centres to integer (u, v).
        self.camera = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, znear=znear, zfar=zfar)
        self._renderer = pyrender.OffscreenRenderer(width, height)
        # pyrender has no public hook for shaders; its Renderer keeps the cache here.
        self._renderer._renderer._program_cache = _ShaderCache()
        self._scene: pyrender.Scene | None = None
        self._color_meshes: list[pyrender.Mesh] = []
        self._seg_meshes: list[pyrender.Mesh] = []
        self._seg_map: dict = {}

    @staticmethod
    def _meshes_for(asset) -> tuple[pyrender.Mesh, pyrender.Mesh]:
        """(colour mesh with one primitive per part, two-sided label mesh) of an asset."""
        # One mesh, so parts draw in a fixed order: pyrender orders nodes by distance and then by set
        # iteration (memory addresses), which would make depth ties between parts differ run to run.
        colour = pyrender.Mesh(primitives=[_colour_primitive(part) for part in asset.parts])
        seg = pyrender.Mesh.from_trimesh(two_sided(asset.mesh()), smooth=False)
        return colour, seg

    def set_scene(self, spec: SceneSpec) -> None:
        # Meshes are made afresh per scene and dropped with it (pyrender frees their GL buffers when the
        # next scene no longer holds them): nothing accumulates over thousands of frames.
        scene = _OrderedScene(ambient_light=np.full(3, spec.ambient), bg_color=[*spec.background, 1.0])
        self._color_meshes, self._seg_meshes, self._seg_map = [], [], {}
        for obj in spec.objects:
            pose = _scaled_pose(obj.pose, obj.scale)
            colour, seg = self._meshes_for(obj.asset)
            scene.add(colour, pose=pose, name=f"colour_{obj.instance_id:03d}")
            self._color_meshes.append(colour)
            node = scene.add(seg, pose=pose, name=f"label_{obj.instance_id:03d}")
            self._seg_meshes.append(seg)
            self._seg_map[node] = (obj.class_id, obj.instance_id, 0)
        for k, light in enumerate(spec.lights):
            pose = np.eye(4)
            pose[:3, 3] = light.position
            scene.add(pyrender.PointLight(color=np.asarray(light.color), intensity=light.intensity), pose=pose,
                      name=f"light_{k:03d}")
        self._camera_node = scene.add(self.camera, pose=np.eye(4))
        self._scene = scene

    def render(self, cam_to_world: np.ndarray) -> FramePasses:
        """All passes for a camera-to-world pose (4, 4) in OpenCV axes."""
        if self._scene is None:
            raise RuntimeError("set_scene first")
        self._scene.set_pose(self._camera_node, cam_to_world @ CV_TO_GL)
        self._show(colour=True)
        color, _ = self._renderer.render(self._scene)
        self._show(colour=False)
        seg, depth = self._renderer.render(self._scene, flags=pyrender.RenderFlags.SEG, seg_node_map=self._seg_map)
        return FramePasses(np.ascontiguousarray(color), depth.astype(np.float32, copy=False),
                           np.ascontiguousarray(seg[..., 0]), np.ascontiguousarray(seg[..., 1]))

    def _show(self, colour: bool) -> None:
        for m in self._color_meshes:
            m.is_visible = colour
        for m in self._seg_meshes:
            m.is_visible = not colour

    def close(self) -> None:
        self._renderer.delete()
