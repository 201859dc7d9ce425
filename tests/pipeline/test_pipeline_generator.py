"""Generator end to end: structure, frames, reproducibility; the GF field stages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from pipeline_scenes import sphere_mesh

from model.geometry.frames import GF_SCALE
from model.pipeline.field import LatentField, extract_hand_mesh, meshing_bounds
from model.pipeline.generator import Generator, GeneratorConfig
from model.pipeline.refine import RefineConfig
from model.pipeline.results import GenerationResult, GraspMetrics

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def analytic_generator(analytic_net: torch.nn.Module) -> Generator:
    # The analytic field is fp32 grid lookups: no bf16; a 96-point grid keeps it quick.
    cfg = GeneratorConfig(bf16=False, resolution=96)
    return Generator(analytic_net, {"config": {"data": {"object_points": 128}}}, config=cfg)


@pytest.fixture(scope="module")
def result(analytic_generator: Generator, object_cloud: np.ndarray) -> GenerationResult:
    return analytic_generator.generate(object_cloud, num_grasps=2, seed=5, refine=True,
                                       object_mesh=sphere_mesh())


def test_generate_structure_and_quality(result: GenerationResult, analytic_net) -> None:
    assert len(result.grasps) == 2 and result.failed == 0
    assert [g.seed for g in result.grasps] == [5, 6]
    for key in ("encode", "decode_mesh", "fit", "refine", "metrics", "total"):
        assert result.timings[key] >= 0.0
    hand_v = analytic_net.hand_vertices
    for grasp in result.grasps:
        assert grasp.hand.vertices.shape == (hand_v.shape[0], 3)
        assert grasp.hand.joints.shape == (21, 3)
        assert grasp.hand.params.hand_pose.shape == (45,)
        assert len(grasp.gf_hand_parts) == len(grasp.gf_hand_vertices)
        assert set(np.unique(grasp.gf_hand_parts)) == set(range(6))
        # the analytic field is the true hand: the fit lands within 4 mm (mean, one way)
        assert grasp.hand.fit_error_m < 0.004
        assert isinstance(grasp.metrics, GraspMetrics)
        assert isinstance(grasp.metrics_before_refine, GraspMetrics)
        assert grasp.metrics.in_contact
        assert grasp.metrics.penetration_depth_cm < 0.4


def test_outputs_follow_the_input_frame(analytic_generator: Generator, object_cloud: np.ndarray,
                                        result: GenerationResult) -> None:
    offset = np.array([10.0, -3.0, 2.5])
    v, f = sphere_mesh()
    moved = analytic_generator.generate(object_cloud + offset, num_grasps=1, seed=5,
                                        refine=True, object_mesh=(v + offset, f))
    a, b = result.grasps[0], moved.grasps[0]
    assert np.allclose(moved.object_centre - result.object_centre, offset, atol=1e-9)
    assert np.allclose(b.gf_hand_vertices - offset, a.gf_hand_vertices, atol=1e-4)
    assert np.allclose(b.hand.params.transl - offset, a.hand.params.transl, atol=1e-3)
    assert np.allclose(b.hand.joints - offset, a.hand.joints, atol=1e-3)
    assert b.metrics.in_contact == a.metrics.in_contact
    assert abs(b.metrics.penetration_depth_cm - a.metrics.penetration_depth_cm) < 1e-5  # 0.1 um
    assert np.array_equal(a.hand.vertices, result.grasps[0].hand.vertices)


def test_same_seed_same_grasp(analytic_generator: Generator, object_cloud: np.ndarray,
                              result: GenerationResult) -> None:
    # grasp 1 of seed 5 is reproducible alone with seed 6: the field's hand bit for bit; the
    # fitted hand comes from one batched fit, whose padding changes float rounding only
    alone = analytic_generator.generate(object_cloud, num_grasps=1, seed=6, refine=True,
                                        object_mesh=sphere_mesh())
    assert np.array_equal(alone.grasps[0].gf_hand_vertices, result.grasps[1].gf_hand_vertices)
    assert np.abs(alone.grasps[0].hand.vertices - result.grasps[1].hand.vertices).max() < 2e-3
    # and the same request twice is the same, bit for bit
    again = analytic_generator.generate(object_cloud, num_grasps=1, seed=6, refine=True,
                                        object_mesh=sphere_mesh())
    assert np.array_equal(again.grasps[0].hand.vertices, alone.grasps[0].hand.vertices)


def test_loop_threads_leave_the_grasp_and_the_callers_threads_alone(
        analytic_generator: Generator, object_cloud: np.ndarray) -> None:
    """The fit and refinement on one torch thread (``loop_threads``, default 1) give the
    grasp of the caller's two threads, and the caller's setting is restored."""
    import dataclasses

    cfg = analytic_generator.config
    torch.set_num_threads(2)
    try:
        hands = []
        for loop_threads in (None, 1):
            analytic_generator.config = dataclasses.replace(cfg, loop_threads=loop_threads)
            res = analytic_generator.generate(object_cloud, num_grasps=1, seed=6, refine=True)
            assert torch.get_num_threads() == 2
            hands.append(res.grasps[0].hand.vertices)
    finally:
        analytic_generator.config = cfg
        torch.set_num_threads(1)
    assert np.abs(hands[0] - hands[1]).max() < 1e-5


def test_adaptive_mesh_matches_dense_with_fewer_queries(analytic_net, object_cloud) -> None:
    """Adaptive vs the paper's dense two-stage grid on the same field (64 points/axis)."""
    from model.metrics.reconstruction import chamfer_distance_cm2

    latent = analytic_net.sample_latent(torch.zeros(1, 4), 1, 0)[0]
    centred = object_cloud - object_cloud.mean(0)
    dense_f = LatentField(analytic_net, latent, bf16=False)
    dense = extract_hand_mesh(dense_f, (np.full(3, -1.0), np.full(3, 1.0)), "dense", 64)
    ours_f = LatentField(analytic_net, latent, bf16=False)
    ours = extract_hand_mesh(ours_f, (np.full(3, -1.0), np.full(3, 1.0)), "adaptive", 64)
    assert chamfer_distance_cm2(dense.vertices / 3.0, ours.vertices / 3.0) < 1e-6
    assert dense.num_queries / ours.num_queries > 6  # 8.4x at 64 points; >15x at 128
    # the box around the object (what the generator uses) keeps the surface to within
    # the grid spacing (2.7 mm at 64 points) and needs fewer queries still
    box_f = LatentField(analytic_net, latent, bf16=False)
    boxed = extract_hand_mesh(box_f, meshing_bounds(centred * 3.0), "adaptive", 64)
    assert chamfer_distance_cm2(dense.vertices / 3.0, boxed.vertices / 3.0) < 0.05
    assert boxed.num_queries < 1.2 * ours.num_queries


def test_hand_level_meshes_the_hand_sdfs_level_set(analytic_generator: Generator) -> None:
    """``GeneratorConfig.hand_level_m``: the decoded hand lies where the hand SDF equals
    it (metres), outside the zero level set."""
    import dataclasses

    net, cfg = analytic_generator.net, analytic_generator.config
    latent = net.sample_latent(torch.zeros(1, 4), 1, 0)
    bounds = (np.full(3, -1.0), np.full(3, 1.0))
    sdf_m = {}
    try:
        for level in (0.0, 0.004):
            analytic_generator.config = dataclasses.replace(cfg, hand_level_m=level)
            d = analytic_generator.decode_grasp(latent[0], bounds, seed=0)
            lf = LatentField(net, latent[0], bf16=False)
            sdf_m[level] = lf.evaluate(d.vertices_m * GF_SCALE).hand_sdf / GF_SCALE
    finally:
        analytic_generator.config = cfg
    assert abs(float(np.median(sdf_m[0.0]))) < 5e-4
    assert abs(float(np.median(sdf_m[0.004])) - 0.004) < 5e-4


def test_from_checkpoint_info(tiny_checkpoint: Path) -> None:
    gen = Generator.from_checkpoint(tiny_checkpoint)
    info = gen.info
    assert info["task"] == "grasp_synthesis"
    assert info["hand_model"]["sha256"] == gen.hand.sha256
    assert info["evaluation"] == {"note": "test fixture"}
    assert gen.num_object_points == 128


def test_refinement_sdf_cloud_is_bounded(analytic_net: torch.nn.Module,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """A large cloud (a mesh upload is sampled to GF_MAX_POINTS) builds the object SDF
    from at most ``object_sdf_points`` points: its normal orientation is quadratic."""
    from model.geometry.sampling import sample_surface

    v, f = sphere_mesh()
    big = sample_surface(v, f, 9000, 4)[0]
    cfg = GeneratorConfig(bf16=False, resolution=64, object_sdf_points=1500)
    gen = Generator(analytic_net, {"config": {"data": {"object_points": 128}}}, config=cfg)
    sizes: list[int] = []
    original = gen.object_sdf

    def recording(centred_points, latent):  # type: ignore[no-untyped-def]
        sizes.append(len(centred_points))
        return original(centred_points, latent)

    monkeypatch.setattr(gen, "object_sdf", recording)
    res = gen.generate(big, num_grasps=1, seed=2, refine=True)
    assert sizes and max(sizes) == 1500
    assert len(res.grasps) == 1
    # Same seed, same subset: the same grasp again.
    again = gen.generate(big, num_grasps=1, seed=2, refine=True)
    np.testing.assert_array_equal(res.grasps[0].hand.vertices, again.grasps[0].hand.vertices)


def test_hold_test_redraws_grasps_that_drop_the_object(analytic_net: torch.nn.Module,
                                                       object_cloud: np.ndarray) -> None:
    # The analytic scene's hand lies over the sphere, palm down (-z). Under gravity -z the
    # sphere falls away from the first attempts, so each grasp is drawn again; under
    # gravity +z the sphere is pressed into the palm and the first attempt holds.
    results = {}
    for name, gravity in (("down", (0.0, 0.0, -9.8)), ("up", (0.0, 0.0, 9.8))):
        # RefineConfig's own 40 steps (not GENERATOR_REFINE's 28): with those, this
        # scene's first grasp already holds the sphere under -z, and the test checks the
        # redraws, not the refinement.
        cfg = GeneratorConfig(bf16=False, resolution=96, hold_test=True, hold_attempts=2,
                              hold_gravity=gravity, refine=RefineConfig())
        gen = Generator(analytic_net, {"config": {"data": {"object_points": 128}}}, config=cfg)
        results[name] = gen.run(object_cloud, num_grasps=2, seed=5, refine=True,
                                object_mesh=sphere_mesh())
    down, up = results["down"].result, results["up"].result
    assert [g.attempts for g in down.grasps] == [2, 2]
    assert down.timings["attempts"] == 4.0 and down.timings["hold"] > 0.0
    assert [g.attempts for g in up.grasps] == [1, 1]
    assert all(g.hold_cm < 2.0 for g in up.grasps)
    # the request's own switch overrides the config: without the test, the first draws
    gen_off = Generator(analytic_net, {"config": {"data": {"object_points": 128}}},
                        config=GeneratorConfig(bf16=False, resolution=96, hold_test=True,
                                               refine=RefineConfig()))
    off = gen_off.generate(object_cloud, num_grasps=2, seed=5, refine=True,
                           object_mesh=sphere_mesh(), hold_test=False)
    assert [g.attempts for g in off.grasps] == [1, 1] and "hold" not in off.timings
    # the kept attempt is the one that moved the object least: never worse than the first
    # draw scored alone, and another hand exactly where a second draw did better (which
    # draw that is depends on the machine's floating point: all of them drop the sphere)
    first_cfg = GeneratorConfig(bf16=False, resolution=96, hold_test=True, hold_attempts=1,
                                hold_gravity=(0.0, 0.0, -9.8), refine=RefineConfig())
    first = Generator(analytic_net, {"config": {"data": {"object_points": 128}}},
                      config=first_cfg).generate(object_cloud, num_grasps=2, seed=5,
                                                 refine=True, object_mesh=sphere_mesh())
    for a, b, c in zip(first.grasps, down.grasps, off.grasps, strict=True):
        assert np.allclose(a.hand.vertices, c.hand.vertices)  # first draw = no test
        assert b.hold_cm is not None and a.hold_cm is not None and b.hold_cm <= a.hold_cm
        assert np.allclose(a.hand.vertices, b.hand.vertices) == (b.hold_cm == a.hold_cm)
    # a hand deeper than hold_max_depth_m in the cloud fails whatever the simulation says:
    # with a bound no hand can meet (-1 m), the grasps that held at once are drawn again
    sunk_cfg = GeneratorConfig(bf16=False, resolution=96, hold_test=True, hold_attempts=2,
                               hold_gravity=(0.0, 0.0, 9.8), hold_max_depth_m=-1.0)
    sunk = Generator(analytic_net, {"config": {"data": {"object_points": 128}}},
                     config=sunk_cfg).generate(object_cloud, num_grasps=2, seed=5,
                                               refine=True, object_mesh=sphere_mesh())
    assert [g.attempts for g in sunk.grasps] == [2, 2]


def test_hold_key_puts_sunk_hands_last() -> None:
    from types import SimpleNamespace

    from model.pipeline.generator import _hold_key

    held_sunk = SimpleNamespace(sunk=True, hold_cm=0.1)
    dropped = SimpleNamespace(sunk=False, hold_cm=9.0)
    untested = SimpleNamespace(sunk=False, hold_cm=None)
    order = sorted([held_sunk, untested, dropped], key=_hold_key)  # type: ignore[arg-type]
    assert order == [dropped, untested, held_sunk]


def test_hold_test_off_by_default_and_validated(analytic_net: torch.nn.Module,
                                                result: GenerationResult) -> None:
    assert all(g.hold_cm is None and g.attempts == 1 for g in result.grasps)
    assert "hold" not in result.timings
    with pytest.raises(ValueError, match="hold_attempts"):
        Generator(analytic_net, {}, config=GeneratorConfig(hold_test=True, hold_attempts=0))


def test_evaluation_reports_first_attempts_and_the_hold_column(
        analytic_net: torch.nn.Module) -> None:
    from model.pipeline.evaluation import HOLD_COLUMN, EvalObject, evaluate_grasp_synthesis

    cfg = GeneratorConfig(bf16=False, resolution=96, hold_test=True, hold_attempts=2)
    gen = Generator(analytic_net, {"config": {"data": {"object_points": 128}}}, config=cfg)
    v, f = sphere_mesh()
    report = evaluate_grasp_synthesis(gen, [EvalObject("sphere", v, f.astype(np.int64), [])],
                                      samples_per_object=2, simulate=False)
    assert report["columns"] == ["GT", "Baseline", "GF", "GF + refinement", HOLD_COLUMN]
    for column in ("GF", "GF + refinement", HOLD_COLUMN):
        assert report["table"][column]["count"] == 2
    kept = [g for g in report["grasps"] if g["column"] == HOLD_COLUMN]
    assert all(g["attempts"] == 2 and g["hold_cm"] is not None for g in kept)


def test_flushed_subnormals_is_scoped() -> None:
    from model.pipeline.field import flushed_subnormals

    tiny = torch.tensor([1e-40])
    assert float((tiny * 1.0)[0]) != 0.0  # subnormals live outside the block
    with flushed_subnormals():
        assert float((tiny * 1.0)[0]) == 0.0
    assert float((tiny * 1.0)[0]) != 0.0  # and again after it


def test_decoder_calls_are_padded_to_a_few_row_counts_with_the_same_values(
        tiny_checkpoint: Path) -> None:
    """LatentField pads every decoder call to a multiple of PAD_ROWS (oneDNN builds a
    primitive per row count); the real rows' values are bit-identical, and the query count
    is the real points'."""
    from model.checkpoint import load_checkpoint
    from model.pipeline import field as F

    net = load_checkpoint(tiny_checkpoint).model.eval()
    with torch.no_grad():
        latent = net.sample_latent(net.encode_object(torch.rand(1, 128, 3) - 0.5), 1, 0)[0]
    lf = LatentField(net, latent, chunk_size=1024, bf16=True)
    seen: list[int] = []
    original = lf._decode_rows
    lf._decode_rows = lambda p, parts: (seen.append(len(p)), original(p, parts))[1]  # type: ignore[method-assign]
    pts = torch.rand(1024, 3) - 0.5
    for n in (1, 7, F.PAD_ROWS, F.PAD_ROWS + 1, 1000):
        padded = lf._decode(pts[:n])
        exact = original(pts[:n], True)
        assert set(padded) == set(exact)
        for key in exact:
            assert torch.equal(padded[key], exact[key]), (n, key)
    assert all(r % F.PAD_ROWS == 0 for r in seen), seen
    assert lf.num_queries == 1 + 7 + F.PAD_ROWS + F.PAD_ROWS + 1 + 1000


def test_the_fit_follows_the_decoded_joint_head(analytic_generator: Generator,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """``_decode_fit_refine`` hands a decoded grasp's joint-head keypoints (``_Decoded.joints``)
    to the fit, and none when the field gave none; a mesh and keypoints of a known hand fit
    back to it."""
    import model.pipeline.generator as gen_module

    hand = analytic_generator.hand
    with torch.no_grad():
        out = hand(hand_pose=hand.hands_mean.detach().reshape(1, 45).float())
    verts = out.vertices[0].numpy().astype(np.float32)
    joints = out.joints[0].double().numpy()
    frame = (np.eye(3), out.joints16[0, 0].double().numpy())  # rest hand: no rotation
    seen: list = []
    real_fit = gen_module.fit_hand

    def spy(*args, **kwargs):
        seen.append(kwargs.get("keypoints"))
        return real_fit(*args, **kwargs)

    monkeypatch.setattr(gen_module, "fit_hand", spy)
    bounds = (np.full(3, -1.0), np.full(3, 1.0))
    for use in (True, False):
        def decoded(latent, box, seed, mode=None, use=use):
            return gen_module._Decoded(seed, verts, np.asarray(hand.faces),
                                       np.asarray(hand.vertex_parts), 0, 0, 0.0, frame,
                                       joints if use else None)

        monkeypatch.setattr(analytic_generator, "decode_grasp", decoded)
        cand = analytic_generator._decode_fit_refine(torch.zeros(1, 8), [3], bounds, False,
                                                     None, {})[0]
        assert cand is not None
        err = np.linalg.norm(cand.fit_joints.double().numpy() - joints, axis=1).mean()
        assert err < 0.003, err
    assert seen[0] is not None and seen[0].shape == (1, 21, 3)
    np.testing.assert_array_equal(seen[0][0], joints)
    assert seen[1] is None


def test_hold_world_decomposes_with_vhacd_for_the_hold_test_and_clusters_for_the_prescreen(
        analytic_generator: Generator, object_cloud: np.ndarray, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``hold_decomposition="auto"`` gives the hold test's world V-HACD (no convex parts of
    its own) and a prescreen-only world ``cluster_hulls``'s parts; the explicit settings
    override both, and the Generator refuses anything else."""
    import dataclasses

    import model.metrics.simulation as simulation

    seen: list[object] = []

    class World:
        def __init__(self, *args: object, convex_parts: object = None, **kwargs: object):
            seen.append(convex_parts)

    monkeypatch.setattr(simulation, "ObjectSimulation", World)
    centre, centred, code, latent = analytic_generator.encode_object(object_cloud, 0)
    sdf = analytic_generator.object_sdf(centred, latent)
    gravity = np.array([0.0, 0.0, -9.8])
    expect = {("auto", True): False, ("auto", False): True, ("vhacd", False): False,
              ("clusters", True): True}
    for (method, hold), clusters in expect.items():
        gen = Generator(analytic_generator.net, {"config": {"data": {"object_points": 128}}},
                        config=dataclasses.replace(analytic_generator.config,
                                                   hold_decomposition=method))
        seen.clear()
        gen._hold_world(sdf, str(tmp_path), gravity, {}, hold)
        assert len(seen) == 1 and (seen[0] is not None) == clusters, (method, hold)
        if clusters:
            assert 1 <= len(seen[0]) <= gen.config.hold_max_hulls
    with pytest.raises(ValueError, match="hold_decomposition"):
        Generator(analytic_generator.net, {}, config=GeneratorConfig(hold_decomposition="x"))


def test_hold_test_simulates_the_coarse_hand_when_asked(
        analytic_net: torch.nn.Module, object_cloud: np.ndarray,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``hold_test_faces`` > 0 hands the hold test's world the fitted hand's coarse mesh
    (``HandModel.coarse_mesh``: the same hand on a vertex subset); 0 the full hand."""
    from types import SimpleNamespace

    import model.metrics.simulation as simulation

    shapes: list[tuple[int, int]] = []

    class World:
        def __init__(self, *args: object, **kwargs: object) -> None:
            pass

        def displacement(self, hand: np.ndarray, faces: np.ndarray) -> SimpleNamespace:
            assert faces.max() < len(hand)
            shapes.append((len(hand), len(faces)))
            return SimpleNamespace(displacement_cm=0.5)

        def close(self) -> None:
            pass

    monkeypatch.setattr(simulation, "ObjectSimulation", World)
    for faces in (0, 900):
        cfg = GeneratorConfig(bf16=False, resolution=96, hold_test=True, hold_attempts=2,
                              hold_test_faces=faces)
        gen = Generator(analytic_net, {"config": {"data": {"object_points": 128}}}, config=cfg)
        shapes.clear()
        res = gen.generate(object_cloud, num_grasps=1, seed=5, refine=False)
        assert res.grasps[0].hold_cm == 0.5 and res.grasps[0].attempts == 1
        ids, coarse = gen.hand.coarse_mesh(faces) if faces else (
            np.arange(gen.hand.num_vertices), np.asarray(gen.hand.faces))
        assert shapes and set(shapes) == {(len(ids), len(coarse))}
