"""Importer: format round trips, units, URDF scale/origin, repair or rejection with reasons."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from training.data.importer import ImportResult, MeshImportError, import_folder, import_mesh
from training.data.novel_objects import URDF_MESH_SCALE, make_novel_object, write_novel_objects
from training.data.objects import make_object


@pytest.fixture(scope="module")
def mug():
    return make_object("mug", 2)


def _volume(obj) -> float:
    return obj.to_trimesh().volume


@pytest.mark.parametrize("fmt", ["obj", "ply", "stl", "off", "glb"])
def test_each_format_round_trips(tmp_path, mug, fmt):
    path = tmp_path / f"mug.{fmt}"
    mug.to_trimesh().export(path)
    obj = import_mesh(path)
    mesh = obj.to_trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.body_count == 1
    assert len(obj.faces) == len(mug.faces)
    assert np.allclose(obj.extents, mug.extents, atol=1e-6)
    assert _volume(obj) == pytest.approx(_volume(mug), rel=1e-5)
    assert mesh.euler_number == 0  # the handle survives the trip
    assert obj.params["repairs"] == [] and obj.object_id == path.name


def test_units_and_target_extent(tmp_path, mug):
    path = tmp_path / "mug_mm.stl"
    trimesh.Trimesh(mug.vertices * 1000.0, mug.faces).export(path)
    assert np.allclose(import_mesh(path, units="mm").extents, mug.extents, atol=1e-6)
    with pytest.raises(MeshImportError, match=r"mug_mm\.stl: largest extent .* outside"):
        import_mesh(path)  # read as metres it is 10 m wide
    scaled = import_mesh(path, target_extent=0.2)
    assert scaled.extents.max() == pytest.approx(0.2, abs=1e-6)
    ratio = scaled.extents / mug.extents
    assert np.allclose(ratio, ratio[0], rtol=1e-4)  # uniform scale


def _write_urdf(path: Path, mesh_file: str, scale: str, rpy: str = "0 0 0") -> None:
    path.write_text(
        f"""<?xml version="1.0"?>
<robot name="thing"><link name="base">
  <visual><origin xyz="0.3 0 0" rpy="{rpy}"/>
    <geometry><mesh filename="{mesh_file}" scale="{scale}"/></geometry></visual>
</link></robot>"""
    )


def test_urdf_scale_and_origin_are_applied(tmp_path):
    box = make_object("box", 1)
    (tmp_path / "meshes").mkdir()
    trimesh.Trimesh(box.vertices * 2.0, box.faces).export(tmp_path / "meshes" / "box.obj")
    _write_urdf(tmp_path / "half.urdf", "package://thing/meshes/box.obj", "0.5 0.5 0.5")
    obj = import_mesh(tmp_path / "half.urdf")
    assert np.allclose(obj.extents, box.extents, atol=1e-6)
    assert _volume(obj) == pytest.approx(_volume(box), rel=1e-5)
    _write_urdf(
        tmp_path / "aniso.urdf", "meshes/box.obj", "0.5 0.25 0.3", rpy="1.5707963267948966 0 0"
    )
    obj = import_mesh(tmp_path / "aniso.urdf")
    # scale first (x*0.5, y*0.25, z*0.3) in the mesh frame, then roll 90 deg swaps y and z
    expected = box.extents * 2.0 * np.array([0.5, 0.25, 0.3])
    assert np.allclose(obj.extents, expected[[0, 2, 1]], atol=1e-6)


def test_urdf_with_missing_mesh_is_rejected(tmp_path):
    _write_urdf(tmp_path / "ghost.urdf", "meshes/nothing.stl", "1 1 1")
    with pytest.raises(
        MeshImportError, match=r"ghost\.urdf: referenced mesh .*nothing\.stl.* not found"
    ):
        import_mesh(tmp_path / "ghost.urdf")


def test_small_hole_is_filled(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    path = tmp_path / "holey.ply"
    trimesh.Trimesh(sphere.vertices, sphere.faces[1:]).export(path)  # one triangle missing
    obj = import_mesh(path)
    mesh = obj.to_trimesh()
    assert mesh.is_watertight and mesh.body_count == 1
    assert any("filled holes" in r for r in obj.params["repairs"])
    assert mesh.volume == pytest.approx(sphere.volume, rel=1e-3)


def test_large_hole_is_remeshed(tmp_path):
    cylinder = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    keep = cylinder.triangles_center[:, 2] < 0.049  # drop the whole top cap
    path = tmp_path / "cup_no_lid.obj"
    trimesh.Trimesh(cylinder.vertices, cylinder.faces[keep]).export(path)
    obj = import_mesh(path)
    mesh = obj.to_trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.body_count == 1
    assert any(r.startswith("remeshed (open)") for r in obj.params["repairs"])
    assert len(obj.faces) <= 5000
    assert mesh.volume == pytest.approx(cylinder.volume, rel=0.05)


def test_bad_files_are_rejected_with_the_file_named(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    good = tmp_path / "good.stl"
    sphere.export(good)
    data = sphere.export(file_type="ply")
    (tmp_path / "truncated.ply").write_bytes(data[: len(data) // 2])
    (tmp_path / "notes.obj").write_text("this is a shopping list, not a mesh\neggs\nmilk\n")
    (tmp_path / "empty.off").write_bytes(b"")
    flat = trimesh.Trimesh(
        [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], [[0, 1, 2], [1, 3, 2]]
    )
    flat.export(tmp_path / "sheet.stl")
    (tmp_path / "readme.txt").write_text("ignored: not a mesh suffix")

    for name, reason in [
        ("truncated.ply", "cannot parse as PLY"),
        ("notes.obj", "contains no triangles"),
        ("empty.off", "empty file"),
        ("sheet.stl", "flat mesh"),
    ]:
        with pytest.raises(MeshImportError) as error:
            import_mesh(tmp_path / name)
        assert str(error.value).startswith(str(tmp_path / name) + ": ")
        assert reason in error.value.reason

    result = import_folder(tmp_path)
    assert isinstance(result, ImportResult)
    assert [o.object_id for o in result.accepted] == ["good.stl"]
    rejected = dict(result.rejected)
    assert sorted(Path(p).name for p in rejected) == [
        "empty.off",
        "notes.obj",
        "sheet.stl",
        "truncated.ply",
    ]
    assert "cannot parse as PLY" in rejected[str(tmp_path / "truncated.ply")]


def test_novel_objects_import_end_to_end(tmp_path):
    files = write_novel_objects(tmp_path, seed=3)
    suffixes = {f.suffix for f in files}
    assert {".obj", ".ply", ".stl", ".off", ".glb", ".urdf"} <= suffixes
    result = import_folder(tmp_path)
    assert result.rejected == []
    by_id = {o.object_id: o for o in result.accepted}
    # the URDF's mesh is imported once, through the URDF
    assert "meshes/rock.stl" not in by_id and "rock.urdf" in by_id
    assert len(result.accepted) == 7
    for object_id, obj in by_id.items():
        original = make_novel_object(Path(object_id).stem, seed=3)
        # extents match without sorting: GLB node transforms and URDF rpy were applied
        assert np.allclose(obj.extents, original.extents, atol=2e-6), object_id
        assert _volume(obj) == pytest.approx(_volume(original), rel=1e-5)
    assert URDF_MESH_SCALE != 1.0
