"""USDZ for AR Quick Look and headsets: a UsdPreviewSurface reading the baked albedo (Quick Look
ignores displayColor), Y up, metersPerUnit set, packaged the ARKit way and checked with
usd-core's UsdValidation."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import trimesh


def _define_material(stage, texture_name: str | None):
    from pxr import Sdf, UsdShade

    material = UsdShade.Material.Define(stage, "/Model/Materials/Albedo")
    surface = UsdShade.Shader.Define(stage, "/Model/Materials/Albedo/PreviewSurface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.8)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    reader = UsdShade.Shader.Define(stage, "/Model/Materials/Albedo/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2" if texture_name else "UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st" if texture_name else "displayColor")
    diffuse = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture_name is None:
        diffuse.ConnectToSource(reader.ConnectableAPI(), "result")
        return material
    texture = UsdShade.Shader.Define(stage, "/Model/Materials/Albedo/Texture")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture_name)
    texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        reader.CreateOutput("result", Sdf.ValueTypeNames.Float2))
    diffuse.ConnectToSource(texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    return material


def write_usdz(mesh: trimesh.Trimesh, path: Path, metres_per_unit: float = 1.0) -> None:
    """`mesh` is y-up, its coordinates in units of `metres_per_unit`; textured (TextureVisuals with
    per-vertex UVs) or with vertex colours."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdUtils, Vt

    textured = mesh.visual.kind == "texture" and getattr(mesh.visual.material, "baseColorTexture", None) is not None
    with tempfile.TemporaryDirectory(prefix="c2m-usdz-") as scratch:
        layer_path = Path(scratch) / "model.usdc"
        stage = Usd.Stage.CreateNew(str(layer_path))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, metres_per_unit)
        root = UsdGeom.Xform.Define(stage, "/Model")
        stage.SetDefaultPrim(root.GetPrim())
        usd_mesh = UsdGeom.Mesh.Define(stage, "/Model/Mesh")
        vertices = np.asarray(mesh.vertices, np.float32)
        usd_mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(vertices))
        usd_mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, np.int32)))
        usd_mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.faces, np.int32).ravel()))
        usd_mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.vertex_normals, np.float32)))
        usd_mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        usd_mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        usd_mesh.CreateExtentAttr([Gf.Vec3f(*map(float, mesh.bounds[0])), Gf.Vec3f(*map(float, mesh.bounds[1]))])
        primvars = UsdGeom.PrimvarsAPI(usd_mesh)
        texture_name = None
        if textured:
            texture_name = "albedo.png"
            mesh.visual.material.baseColorTexture.convert("RGB").save(Path(scratch) / texture_name)
            st = primvars.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
            st.Set(Vt.Vec2fArray.FromNumpy(np.asarray(mesh.visual.uv, np.float32)))
        else:
            colours = np.asarray(mesh.visual.vertex_colors, np.float32)[:, :3] / 255.0
            display = primvars.CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.vertex)
            display.Set(Vt.Vec3fArray.FromNumpy(colours))
        material = _define_material(stage, texture_name)
        UsdShade.MaterialBindingAPI.Apply(usd_mesh.GetPrim()).Bind(material)
        stage.GetRootLayer().Save()
        packaged = Path(scratch) / "model.usdz"
        if not UsdUtils.CreateNewARKitUsdzPackage(Sdf.AssetPath(str(layer_path)), str(packaged)):
            raise RuntimeError("usd-core could not package the USDZ")
        shutil.move(packaged, path)


def validation_errors(path: Path) -> list[str]:
    """Every error (not warning) that usd-core's registered validators report on the file."""
    from pxr import Usd, UsdValidation

    stage = Usd.Stage.Open(str(path))
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    found = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetValidator().GetMetadata().name}: {e.GetMessage()}" for e in found
            if e.GetType() == UsdValidation.ValidationErrorType.Error]

