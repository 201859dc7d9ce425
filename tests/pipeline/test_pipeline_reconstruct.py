"""Reconstructor on a tiny two-sphere checkpoint written by the test (tests/tiny_recon.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tiny_recon import (
    HAND_CENTRE_M,
    HAND_RADIUS_M,
    OBJECT_CENTRE_M,
    OBJECT_RADIUS_M,
    sphere_scene_image,
    write_tiny_recon_checkpoint,
)

from model.pipeline.fitting import FitConfig
from model.pipeline.image_io import foreground_box, square_box
from model.pipeline.reconstruct import Reconstructor, ReconstructorConfig, as_rgb_array
from model.pipeline.results import RECONSTRUCTION_FRAME

FAST = ReconstructorConfig(resolution=40, object_resolution=None,
                           fit=FitConfig(num_inits=1, rigid_steps=5, full_steps=5))


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_recon_checkpoint(tmp_path_factory.mktemp("recon") / "tiny.safetensors")


def test_reconstruct_meshes_both_spheres_in_the_hand_root_frame(tiny_checkpoint: Path) -> None:
    rec = Reconstructor.from_checkpoint(tiny_checkpoint, config=FAST)
    res = rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=3)
    assert res.frame == RECONSTRUCTION_FRAME and "hand root" in res.frame
    # Hand: sphere r = 4 cm at +3 cm x; object: r = 3.5 cm at +9 cm x (metres, ±5 mm).
    for verts, centre, radius in ((res.hand_vertices, HAND_CENTRE_M, HAND_RADIUS_M),
                                  (res.object_vertices, OBJECT_CENTRE_M, OBJECT_RADIUS_M)):
        assert len(verts) > 500
        assert np.abs(verts.mean(axis=0) - centre).max() < 0.005
        assert abs(np.linalg.norm(verts - centre, axis=1).mean() - radius) < 0.005
    assert res.hand_parts.shape == (len(res.hand_vertices),)
    assert set(np.unique(res.hand_parts)) <= set(range(6))
    assert res.hand is not None and res.hand.joints.shape == (21, 3)
    assert res.hand.vertices.shape[1] == 3 and np.isfinite(res.hand.fit_error_m)
    # The spheres overlap by 1.5 cm: a lens of ~12.3 cm³ (coarse grid and 0.5 cm voxels).
    assert res.metrics is not None and res.metrics.in_contact
    assert 5.0 < res.metrics.intersection_volume_cm3 < 20.0
    assert res.metrics.penetration_depth_cm > 0.2
    for stage in ("preprocess", "encode", "hand_mesh", "object_mesh", "fit", "metrics", "total"):
        assert res.timings[stage] >= 0.0
    assert res.model["task"] == "hand_object_reconstruction"
    assert rec.info["task"] == "hand_object_reconstruction"


def test_reconstruct_fits_the_hand_to_the_joint_head(tmp_path: Path) -> None:
    """With a joint head, the fitted hand's joints follow its keypoints (here a posed hand
    the sphere does not show); without it, the fit follows the sphere only."""
    import torch

    from model.hand import load_hand_model

    hand = load_hand_model()
    with torch.no_grad():
        out = hand(torch.tensor([[0.3, -0.4, 1.2]]), hand.hands_mean[None])
    joints = (out.joints[0] - out.joints16[0, 0]).numpy().astype(np.float64)  # root at 0
    path = write_tiny_recon_checkpoint(tmp_path / "head.safetensors", joints_m=joints)
    fit = FitConfig(num_inits=1, rigid_steps=20, full_steps=20, keypoint_weight=20.0)
    errors = {}
    for use in (True, False):
        rec = Reconstructor.from_checkpoint(
            path, config=ReconstructorConfig(resolution=32, fit=fit, joint_head=use, refine=False,
                                             metrics=False))
        res = rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=0)
        assert res.hand is not None
        errors[use] = float(np.linalg.norm(res.hand.joints - joints, axis=1).mean())
        if use:
            head = rec.predicted_joints(rec.encode(rec.preprocess(sphere_scene_image())[0]))
            assert head is not None and np.allclose(head, joints, atol=1e-5)
    assert errors[True] < 0.01 < 0.03 < errors[False], errors


def test_object_level_shrinks_the_object_surface(tiny_checkpoint: Path) -> None:
    """``object_level_m`` meshes the object where its SDF equals that level: -1 cm on the
    3.5 cm sphere leaves a 2.5 cm one."""
    from dataclasses import replace

    rec = Reconstructor.from_checkpoint(tiny_checkpoint,
                                        config=replace(FAST, object_level_m=-0.01, metrics=False))
    res = rec.reconstruct(sphere_scene_image(), fit_hand=False)
    radius = np.linalg.norm(res.object_vertices - OBJECT_CENTRE_M, axis=1).mean()
    assert abs(radius - (OBJECT_RADIUS_M - 0.01)) < 0.004, radius
    # unbounded (no ball around the root): the same surface, meshed in the whole GF cube
    rec.config = replace(rec.config, object_radius_m=None)
    res = rec.reconstruct(sphere_scene_image(), fit_hand=False)
    radius = np.linalg.norm(res.object_vertices - OBJECT_CENTRE_M, axis=1).mean()
    assert abs(radius - (OBJECT_RADIUS_M - 0.01)) < 0.004, radius


def test_hand_level_grows_the_hand_surface(tiny_checkpoint: Path) -> None:
    """``hand_level_m`` meshes the hand where its SDF equals that level: +5 mm on the 4 cm
    sphere gives a 4.5 cm one."""
    from dataclasses import replace

    rec = Reconstructor.from_checkpoint(tiny_checkpoint,
                                        config=replace(FAST, hand_level_m=0.005, metrics=False))
    res = rec.reconstruct(sphere_scene_image(), fit_hand=False)
    radius = np.linalg.norm(res.hand_vertices - HAND_CENTRE_M, axis=1).mean()
    assert abs(radius - (HAND_RADIUS_M + 0.005)) < 0.003, radius
    assert rec.info["config"]["hand_level_m"] == 0.005


def test_coarse_first_stage_finds_the_same_surfaces(tiny_checkpoint: Path) -> None:
    """The default first meshing stage (a 33³ grid, only for the box the second stage
    re-grids) gives the surfaces of the paper's full-resolution first stage."""
    from dataclasses import replace

    from scipy.spatial import cKDTree

    image = sphere_scene_image()
    coarse = Reconstructor.from_checkpoint(tiny_checkpoint, config=replace(FAST, metrics=False))
    assert coarse.config.first_stage_resolution == 33
    full = Reconstructor.from_checkpoint(
        tiny_checkpoint, config=replace(FAST, metrics=False, first_stage_resolution=None))
    a, b = (r.reconstruct(image, fit_hand=False) for r in (coarse, full))
    for va, vb, centre in ((a.hand_vertices, b.hand_vertices, HAND_CENTRE_M),
                           (a.object_vertices, b.object_vertices, OBJECT_CENTRE_M)):
        assert len(va) > 500 and len(vb) > 500
        # Both second stages re-grid nearly the same box (~2.5 mm spacing at resolution 40):
        # the same sphere to 0.5 mm in radius, every vertex within a cell of the other mesh.
        ra, rb = (np.linalg.norm(v - centre, axis=1).mean() for v in (va, vb))
        assert abs(ra - rb) < 0.0005, (ra, rb)
        for d in (cKDTree(vb).query(va)[0], cKDTree(va).query(vb)[0]):
            assert d.max() < 0.003, d.max()


def test_object_resolution_meshes_the_object_alone_coarser(tiny_checkpoint: Path) -> None:
    """``object_resolution`` sets the object mesh's second-stage grid only: the hand mesh
    stays the same, the object is the same sphere from fewer vertices."""
    from dataclasses import replace

    image = sphere_scene_image()
    base = replace(FAST, resolution=48, metrics=False)
    a, b = (Reconstructor.from_checkpoint(tiny_checkpoint, config=cfg).reconstruct(
        image, fit_hand=False) for cfg in (base, replace(base, object_resolution=32)))
    np.testing.assert_array_equal(a.hand_vertices, b.hand_vertices)
    assert len(b.object_vertices) < 0.6 * len(a.object_vertices)
    radius = np.linalg.norm(b.object_vertices - OBJECT_CENTRE_M, axis=1).mean()
    assert abs(radius - OBJECT_RADIUS_M) < 0.004, radius


def test_refinement_takes_the_fitted_hand_out_of_the_object(tiny_checkpoint: Path) -> None:
    """The hand sphere overlaps the object sphere by 1.5 cm, so the hand fitted to it sinks
    into the object; refined against the object mesh it sinks far less."""
    from dataclasses import replace

    fit = FitConfig(num_inits=1, rigid_steps=20, full_steps=20)
    depth, volume = {}, {}
    for refine in (False, True):
        rec = Reconstructor.from_checkpoint(
            tiny_checkpoint, config=replace(FAST, fit=fit, refine=refine))
        res = rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=0)
        assert res.fitted_metrics is not None and res.hand is not None
        assert ("refine" in res.timings) == refine
        depth[refine] = res.fitted_metrics.penetration_depth_cm
        volume[refine] = res.fitted_metrics.intersection_volume_cm3
    assert depth[False] > 0.5 and depth[True] < 0.5 * depth[False], depth
    assert volume[True] < 0.2 * volume[False], volume  # measured: 2.33 -> 0.34 cm, 36.5 -> 1.9 cm³
    # Refining afterwards (the evaluation's GF-MANO+R row) gives the same hand.
    rec = Reconstructor.from_checkpoint(tiny_checkpoint, config=replace(FAST, fit=fit))
    inline = rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=0)
    after = rec.refine_result(rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=0,
                                              refine=False), seed=0)
    assert inline.hand is not None and after.hand is not None
    assert np.allclose(inline.hand.vertices, after.hand.vertices, atol=1e-6)
    assert after.fitted_metrics == inline.fitted_metrics and "refine" in after.timings
    # A config for one call (the evaluation's refinement variants): the model's own config
    # gives the same hand; no optimisation steps and no push-out leave the fitted hand deeper.
    unrefined = rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=0, refine=False)
    same = rec.refine_result(unrefined, seed=0, config=rec.config.refine_config)
    assert same.hand is not None and np.allclose(same.hand.vertices, after.hand.vertices,
                                                 atol=1e-6)
    idle = rec.refine_result(unrefined, seed=0, config=replace(
        rec.config.refine_config, steps=0, push_out_iters=0, snap_gap_m=0.0))
    assert idle.fitted_metrics is not None and after.fitted_metrics is not None
    assert (idle.fitted_metrics.penetration_depth_cm
            > after.fitted_metrics.penetration_depth_cm), (idle.fitted_metrics,
                                                          after.fitted_metrics)


def test_reconstruct_without_fit_and_same_seed_same_output(tiny_checkpoint: Path) -> None:
    rec = Reconstructor.from_checkpoint(tiny_checkpoint, config=FAST)
    image = sphere_scene_image()
    a = rec.reconstruct(image, fit_hand=False)
    b = rec.reconstruct(image, fit_hand=False)
    assert a.hand is None and a.fitted_metrics is None
    np.testing.assert_array_equal(a.hand_vertices, b.hand_vertices)


def test_preprocess_crops_the_foreground_box() -> None:
    image = sphere_scene_image(size=96)
    box = foreground_box(image)
    assert box is not None
    # Disc x 38.4±14.4, y 48±14.4; square x 48..67, y 38..57 (pixels).
    assert box == pytest.approx((24.0, 34.0, 67.0, 63.0), abs=1.5)
    x0, y0, x1, y1 = square_box(box, 1.3)
    assert x1 - x0 == pytest.approx(1.3 * 43.0, abs=2.0) and x1 - x0 == pytest.approx(y1 - y0)
    assert foreground_box(np.full((32, 32, 3), 7, np.uint8)) is None


def test_as_rgb_array_converts_modes() -> None:
    from PIL import Image

    grey = np.full((20, 30), 100, np.uint8)
    assert as_rgb_array(grey).shape == (20, 30, 3)
    rgba = np.zeros((20, 30, 4), np.float32)
    rgba[..., 0] = 1.0
    out = as_rgb_array(rgba)
    assert out.dtype == np.uint8 and out[0, 0].tolist() == [255, 0, 0]
    assert as_rgb_array(Image.new("P", (5, 6))).shape == (6, 5, 3)
    with pytest.raises(ValueError):
        as_rgb_array(np.zeros((4, 4, 2)))


def test_known_object_variant_needs_the_object(tmp_path: Path) -> None:
    path = write_tiny_recon_checkpoint(tmp_path / "ko.safetensors", known_object=True, steps=5)
    rec = Reconstructor.from_checkpoint(path, config=FAST)
    assert rec.needs_object and rec.info["config"]["known_object"] is True
    with pytest.raises(ValueError, match="object"):
        rec.reconstruct(sphere_scene_image(), fit_hand=False)
    pts = np.random.default_rng(0).normal(size=(200, 3)) * 0.03 + 5.0  # any origin
    lat_a = rec.encode(rec.preprocess(sphere_scene_image())[0], pts, seed=1)
    lat_b = rec.encode(rec.preprocess(sphere_scene_image())[0], pts - 5.0, seed=1)
    # Centred internally: the object's placement does not change the code.
    np.testing.assert_allclose(lat_a.numpy(), lat_b.numpy(), atol=1e-5)


def test_from_checkpoint_refuses_a_grasp_checkpoint(tmp_path: Path) -> None:
    from model.checkpoint import save_checkpoint
    from model.config import load_config
    from model.nets import build_model

    cfg = load_config("gf-grasp-cpu")
    cfg["model"].update(object_dim=8, hand_latent_dim=8, encoder={"hidden_dim": 8,
                                                                  "num_blocks": 1})
    cfg["model"]["decoder"] = {"width": 16, "num_layers": 2, "skip_layer": 0}
    path = save_checkpoint(tmp_path / "g.safetensors", build_model(cfg), {"config": cfg})
    with pytest.raises(ValueError, match="not an image"):
        Reconstructor.from_checkpoint(path)


def test_crop_resize_fills_outside_with_the_background() -> None:
    from model.pipeline.image_io import crop_resize, project_points, tight_box

    image = np.zeros((40, 40, 3), np.uint8)
    image[:] = (10, 200, 30)
    image[10:20, 10:20] = (250, 0, 0)
    crop = np.asarray(crop_resize(image, (-20.0, -20.0, 20.0, 20.0), 20))
    assert crop.shape == (20, 20, 3)
    assert crop[2, 2].tolist() == [10, 200, 30]  # outside the image: border colour
    assert crop[15, 15].tolist() == [250, 0, 0]  # pixel (15, 15) of the image
    # Projection: a point 1 m ahead on the optical axis lands on the principal point.
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    uv = project_points([[0, 0, 1.0], [0.1, 0, 1.0], [0, 0, -1.0]], K, np.eye(4))
    np.testing.assert_allclose(uv, [[32, 24], [42, 24]])  # behind the camera: dropped
    assert tight_box(uv) == (32.0, 24.0, 42.0, 24.0)


def test_object_is_read_as_outside_beyond_object_radius(tiny_checkpoint: Path) -> None:
    """The object sphere reaches 12.5 cm from the root: a 7 cm bound cuts it there (and
    closes it on the ball), the default 25 cm bound leaves it whole."""
    cut = ReconstructorConfig(resolution=40, object_radius_m=0.07, metrics=False)
    res = Reconstructor.from_checkpoint(tiny_checkpoint, config=cut).reconstruct(
        sphere_scene_image(), fit_hand=False)
    dist = np.linalg.norm(res.object_vertices, axis=1)
    assert len(dist) > 100 and dist.max() < 0.07 + 0.01
    whole = Reconstructor.from_checkpoint(
        tiny_checkpoint, config=ReconstructorConfig(resolution=40, metrics=False)
    ).reconstruct(sphere_scene_image(), fit_hand=False)
    assert ReconstructorConfig().object_radius_m == 0.25
    assert np.linalg.norm(whole.object_vertices, axis=1).max() > 0.12


def test_default_fit_weighs_the_joint_head_over_the_surface(tmp_path: Path) -> None:
    """The default fit (``RECON_FIT``: keypoint weight 16) follows the joint head more
    closely than a weight of 1 when the field's hand surface (a sphere here) disagrees
    with it; on 20 val images of gf-recon-v1 the heavier weight fitted better joints
    (2.21 against 2.30 cm, docs/MODEL_CARD.md, session 18)."""
    from dataclasses import replace

    import torch

    from model.hand import load_hand_model
    from model.pipeline.reconstruct import RECON_FIT

    hand = load_hand_model()
    with torch.no_grad():
        out = hand(torch.tensor([[0.3, -0.4, 1.2]]), hand.hands_mean[None])
    joints = (out.joints[0] - out.joints16[0, 0]).numpy().astype(np.float64)
    path = write_tiny_recon_checkpoint(tmp_path / "head.safetensors", joints_m=joints)
    default = ReconstructorConfig().fit
    assert default.keypoint_weight == RECON_FIT["keypoint_weight"] > 1.0
    errors = {}
    for weight in (default.keypoint_weight, 1.0):
        fit = replace(default, keypoint_weight=weight)
        rec = Reconstructor.from_checkpoint(
            path, config=ReconstructorConfig(resolution=32, fit=fit, refine=False, metrics=False))
        res = rec.reconstruct(sphere_scene_image(), fit_hand=True, seed=0)
        assert res.hand is not None
        errors[weight] = float(np.linalg.norm(res.hand.joints - joints, axis=1).mean())
    assert errors[default.keypoint_weight] < errors[1.0], errors
    assert errors[default.keypoint_weight] < 0.01, errors


def test_object_mesh_reads_the_shared_first_stage_from_the_memo(
        tiny_checkpoint: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Hand and object are meshed in one cube, so the object's first stage (the 33³ grid)
    is answered by the field's memo: no second decode of it, and the same object mesh as
    decoding it again."""
    from model.pipeline import field as field_module

    rec = Reconstructor.from_checkpoint(tiny_checkpoint, config=FAST)
    assert rec._hand_half_gf() == rec._object_half_gf()
    seen: list[field_module.LatentField] = []
    real_init = field_module.LatentField.__init__

    def spy(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        real_init(self, *args, **kwargs)
        seen.append(self)

    monkeypatch.setattr(field_module.LatentField, "__init__", spy)
    image = sphere_scene_image()
    res = rec.reconstruct(image, fit_hand=False, seed=0)
    assert seen[-1].memo_hits == 33 ** 3
    monkeypatch.setattr(field_module, "MEMO_MAX_POINTS", 0)
    again = rec.reconstruct(image, fit_hand=False, seed=0)
    assert seen[-1].memo_hits == 0
    np.testing.assert_array_equal(res.object_vertices, again.object_vertices)
    np.testing.assert_array_equal(res.hand_vertices, again.hand_vertices)


def test_overlapped_object_meshing_gives_the_same_result(
        tiny_checkpoint: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With two or more torch threads the object is meshed in a second thread during the
    fit, each half on half the threads (the count is process-wide): the same meshes and
    fitted hand as one after the other, and the caller's thread count is restored."""
    import dataclasses

    import torch

    image = sphere_scene_image()
    before = torch.get_num_threads()
    stage = Reconstructor._object_stage
    seen: list[int] = []  # the process-wide count the object half runs on

    def recording(self: Reconstructor, lf: object, seed: int | None):
        seen.append(torch.get_num_threads())
        return stage(self, lf, seed)

    monkeypatch.setattr(Reconstructor, "_object_stage", recording)
    try:
        results = {}
        for threads, overlap in ((2, False), (2, True), (4, True)):
            torch.set_num_threads(threads)
            cfg = dataclasses.replace(FAST, overlap=overlap)
            results[threads, overlap] = Reconstructor.from_checkpoint(
                tiny_checkpoint, config=cfg).reconstruct(image, fit_hand=True, seed=5)
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(before)
    assert seen == [2, 1, 2]
    serial, overlapped = results[2, False], results[2, True]
    np.testing.assert_array_equal(results[4, True].object_vertices, serial.object_vertices)
    assert "object_mesh_wait" in overlapped.timings
    assert "object_mesh_wait" not in serial.timings
    np.testing.assert_array_equal(serial.object_vertices, overlapped.object_vertices)
    np.testing.assert_array_equal(serial.hand_vertices, overlapped.hand_vertices)
    assert serial.hand is not None and overlapped.hand is not None
    np.testing.assert_allclose(serial.hand.vertices, overlapped.hand.vertices, atol=1e-6)
    np.testing.assert_allclose(serial.hand.joints, overlapped.hand.joints, atol=1e-6)


def test_crop_ensemble_decodes_the_mean_latent_of_its_crops(
        tiny_checkpoint: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``crop_ensemble`` encodes the image in every CROP_ENSEMBLE crop (the mean crop first)
    and decodes the mean of their latents; off, the mean crop's latent alone."""
    import dataclasses

    import torch

    from model.pipeline import reconstruct as recon_module

    image = sphere_scene_image()
    rec = Reconstructor.from_checkpoint(tiny_checkpoint, config=FAST)
    single, box = rec.preprocess(image)
    crops, same_box = rec.preprocess(image, ensemble=True)
    assert single.shape[0] == 1 and crops.shape == (len(recon_module.CROP_ENSEMBLE),
                                                    *single.shape[1:])
    assert same_box == box
    torch.testing.assert_close(crops[:1], single)
    assert not torch.equal(crops[1], crops[0])
    latents = rec.encode(crops)
    assert latents.shape[0] == len(recon_module.CROP_ENSEMBLE)
    seen: list[torch.Tensor] = []
    real_init = recon_module.LatentField.__init__

    def spy(self, net, latent, *args, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(latent.clone())
        real_init(self, net, latent, *args, **kwargs)

    monkeypatch.setattr(recon_module.LatentField, "__init__", spy)
    for ensemble, expected in ((True, latents.mean(0)), (False, rec.encode(single)[0])):
        Reconstructor.from_checkpoint(
            tiny_checkpoint, config=dataclasses.replace(FAST, crop_ensemble=ensemble)
        ).reconstruct(image, fit_hand=False, seed=0)
        torch.testing.assert_close(seen[-1], expected)


def test_crop_ensemble_gives_every_crop_the_same_known_object(tmp_path: Path) -> None:
    import torch

    path = write_tiny_recon_checkpoint(tmp_path / "known.safetensors", known_object=True,
                                       steps=5)
    rec = Reconstructor.from_checkpoint(path, config=FAST)
    pts = np.random.default_rng(0).normal(size=(200, 3)) * 0.03
    crops, _ = rec.preprocess(sphere_scene_image(), ensemble=True)
    latents = rec.encode(crops, pts, seed=1)
    assert latents.shape[0] == len(crops)
    torch.testing.assert_close(latents[3:4], rec.encode(crops[3:4], pts, seed=1))
    object_code = latents[:, -8:]  # tiny_config's known-object code (code_dim 8)
    torch.testing.assert_close(object_code, object_code[:1].expand_as(object_code))
