"""Exporting a scene to USD (``scene.usda``) with usd-core.

The stage is in metres, Z-up, with ``/World`` as default prim:

* ``/World/Objects/<name>``: an Xform per object whose ``xformOp:transform`` is
  its pose times its scale, with one Mesh child per part (points in the source's
  units, display colour in sRGB); labelled with ``SemanticsLabelsAPI`` (taxonomy
  ``class``, the class name) and custom attributes ``scenegen:classId``,
  ``scenegen:instanceId``, ``scenegen:source``, ``scenegen:modelId``.
* ``/World/Camera``: its transform is time-sampled, time code k = frame k;
  focal length and apertures (and aperture offsets for the principal point)
  reproduce K. USD cameras look down -Z with +Y up, i.e. OpenGL axes.
* ``/World/Lights``: the point lights (SphereLight) and the ambient level as a
  custom attribute.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, Vt

from .compose import SceneSpec
from .geometry import CV_TO_GL

#: Film units per pixel: USD only needs focal length and apertures in the same unit.
PIXEL_PITCH = 0.01
FRAMES_PER_SECOND = 30.0


def camera_apertures(K: np.ndarray, width: int, height: int) -> dict[str, float]:
    """USD camera attributes that reproduce K (OpenCV, pixel centres at integers) for a width x height image."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    pitch_y = PIXEL_PITCH * fx / fy  # non-square pixels stretch the vertical film
    return {
        "focalLength": fx * PIXEL_PITCH,
        "horizontalAperture": width * PIXEL_PITCH,
        "verticalAperture": height * pitch_y,
        # The film window is centred on the offset; the image centre in pixel-centre coordinates is (W-1)/2.
        "horizontalApertureOffset": ((width - 1) / 2 - cx) * PIXEL_PITCH,
        "verticalApertureOffset": (cy - (height - 1) / 2) * pitch_y,
    }


def _matrix(m: np.ndarray) -> Gf.Matrix4d:
    return Gf.Matrix4d(np.asarray(m, dtype=np.float64).T.tolist())  # USD matrices act on row vectors


def write_scene_usd(path: Path, spec: SceneSpec, K: np.ndarray, width: int, height: int) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(len(spec.camera_poses) - 1, 0))
    stage.SetTimeCodesPerSecond(FRAMES_PER_SECOND)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Scope.Define(stage, "/World/Objects")
    for obj in spec.objects:
        xf = UsdGeom.Xform.Define(stage, f"/World/Objects/obj_{obj.instance_id:02d}_{obj.class_name}")
        xf.AddTransformOp().Set(_matrix(obj.pose @ np.diag([obj.scale, obj.scale, obj.scale, 1.0])))
        prim = xf.GetPrim()
        labels = UsdSemantics.LabelsAPI.Apply(prim, "class")
        labels.CreateLabelsAttr().Set(Vt.TokenArray([obj.class_name]))
        for name, kind, value in (("classId", Sdf.ValueTypeNames.Int, obj.class_id),
                                  ("instanceId", Sdf.ValueTypeNames.Int, obj.instance_id),
                                  ("source", Sdf.ValueTypeNames.String, obj.asset.source),
                                  ("modelId", Sdf.ValueTypeNames.String, obj.asset.model_id)):
            prim.CreateAttribute(f"scenegen:{name}", kind, custom=True).Set(value)
        for k, part in enumerate(obj.asset.parts):
            mesh = UsdGeom.Mesh.Define(stage, f"{xf.GetPath()}/part_{k}")
            mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(part.mesh.vertices.astype(np.float32)))
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(part.mesh.faces), 3, np.int32)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(part.mesh.faces.reshape(-1).astype(np.int32)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateDoubleSidedAttr(bool(part.double_sided))
            srgb = np.clip(np.asarray(part.color[:3]), 0, 1) ** (1 / 2.2)
            mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*srgb.tolist())]))
    UsdGeom.Scope.Define(stage, "/World/Lights")
    for k, light in enumerate(spec.lights):
        sphere = UsdLux.SphereLight.Define(stage, f"/World/Lights/point_{k}")
        sphere.CreateIntensityAttr(float(light.energy))
        sphere.CreateColorAttr(Gf.Vec3f(*light.color))
        sphere.AddTranslateOp().Set(Gf.Vec3d(*np.asarray(light.position, dtype=float).tolist()))
    world.GetPrim().CreateAttribute("scenegen:ambient", Sdf.ValueTypeNames.Float, custom=True).Set(spec.ambient)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    for name, value in camera_apertures(K, width, height).items():
        cam.GetPrim().GetAttribute(name).Set(float(value))
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 20.0))
    op = cam.AddTransformOp()
    for t, pose in enumerate(spec.camera_poses):
        op.Set(_matrix(pose @ CV_TO_GL), Usd.TimeCode(t))
    stage.GetRootLayer().Save()
