"""``Generator``: object point cloud -> diverse grasps (GF mesh, fitted hand, metrics).

Pipeline per call (all grasps of a call share the object stages):

1. ``encode``: centre the cloud (``object_centre``), subsample it to the encoder's point
   count (seeded), scale to the GF frame, object code; one latent per grasp, grasp ``k``
   drawn with seed ``seed + k`` so any grasp is reproducible alone.
2. ``decode_mesh``: adaptive two-stage meshing of each latent's hand SDF in a box around
   the object (bf16 autocast, 4k-point chunks); part labels at the mesh vertices.
3. ``fit``: per-part Chamfer fit of the hand model, all grasps and initialisations batched.
4. ``refine`` (optional): penetration + contact refinement against the cloud's SDF
   (:mod:`model.pipeline.refine`).
5. ``hold`` (optional, ``GeneratorConfig.hold_test``): the physics check of each grasp
   against the surface reconstructed from the cloud (pybullet, the obman protocol of
   :mod:`model.metrics.simulation`); a grasp the object slides out of is drawn again
   (stages 2-4, a bounded number of times) and the attempt that held best is kept.
6. ``metrics``: contact, penetration depth, intersection volume against the object mesh
   (the caller's, or the surface reconstructed from the cloud).

Everything returned is in the caller's frame, metres.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from model.geometry.frames import GF_SCALE
from model.geometry.sampling import random_subsample
from model.geometry.shape import AXIS_FLIPS
from model.hand import HandModel, load_hand_model
from model.metrics.solid import Solid
from model.pipeline.field import (
    LatentField,
    extract_hand_mesh,
    hand_frame_bounds,
    latent_hand_frame,
    latent_hand_joints,
    meshing_bounds,
    vertex_parts,
)
from model.pipeline.fitting import FitConfig, fit_hand
from model.pipeline.refine import CloudSDF, RefineConfig, estimate_normals, orient_normals, refine_hands
from model.pipeline.results import FittedHand, GenerationResult, Grasp, HandParams
from model.runtime import torch_threads, with_precision

MIN_HAND_VERTICES = 50


GENERATOR_REFINE = {"steps": 28, "lr_scale": 2.0}
"""The Generator's refinement, over :class:`RefineConfig`'s 40 steps at 1.5x: 28 steps at 2x,
20 unseen procedural objects x 2 grasps, the same fitted hands (``scripts/ab_refine.py --set
steps=28 --set lr_scale=2.0``, session 23): contact 100 % both, fingers in contact 4.45
both, simulation 1.74 against 1.79 cm (held 68 against 65 %; median 1.40 / 0.94), volume
1.64 against 1.98 cm³, depth 0.32 against 0.31 cm; the refinement 0.35 against 0.46 s of a
grasp (12 test objects, paired)."""


@dataclass
class GeneratorConfig:
    """Inference settings.

    Attributes
    ----------
    resolution : grid points per axis of the second meshing stage (and of the first when
        ``first_stage_resolution`` is None; paper: 128, which ``graspfield bench`` keeps;
        ``mode="dense"`` uses this value for both grids). 96 (session 23): 24 % fewer
        queries (106,564 against 140,731 per hand, 4 test latents), the mesh 0.0063 cm²
        (max 0.0071) from the dense two-stage 128³ mesh against 0.0042 at 128 (the
        acceptance's tolerance is 0.01), and on 20 unseen procedural objects x 2 grasps
        (``scripts/ab_refine.py --gen-set resolution=96``) fit error 3.71 against 3.73 mm,
        after refinement simulation 2.01 against 1.94 cm (median 0.97 / 1.11; held 68 %
        both), volume 2.05 against 1.92 cm³ (within this measure's noise). 64 (session 24,
        the Reconstructor's): 44 % fewer queries than 96 (60.7k against 108.9k, 3 test
        latents), the mesh 0.011 cm² (max 0.013) from the dense two-stage 128³ mesh against
        0.006 at 96 (~10.7k vertices against ~24.4k); on the same 40 unseen grasps fit error
        3.73 against 3.71 mm, after refinement simulation 2.05 against 2.26 cm (median 1.24
        / 1.35; held 65 / 70 %), depth 0.36 against 0.34 cm, volume 1.90 against 2.14 cm³;
        one grasp 0.84x the time (16 test objects x 2 rounds, paired, decode + mesh 0.53
        against 0.94 s). 80 gave 0.98x. ``graspfield generate --resolution 128`` gives the
        finer GF mesh
    initial_resolution : cells per axis of the coarsest adaptive grid (>= 32)
    first_stage_resolution : grid points per axis of the adaptive first stage, which only
        finds the hand's cube (None: ``resolution``, as the paper); see ``extract_mesh``
    first_stage_initial_resolution : cells per axis of that first stage's start grid (None:
        ``initial_resolution``); 16 gave the very meshes of 32 (same vertices on 24 latents
        of six test objects) with 19 % fewer queries: the first stage's box is already the
        hand's box placed by the latent's frame
    mode : "adaptive" (ours) or "dense" (the paper's two 128³ grids)
    frame_tries, palm_reach_m, frame_max_depth_m : hand-frame fields: prior draws per
        grasp until the palm centre is within ``palm_reach_m`` (metres) of the object cloud
        and the mean-pose hand in the frame sinks at most ``frame_max_depth_m`` into the
        object's cloud SDF (see draw_latent)
    sampler : "auto" (the checkpoint's grasp bank if it has one, else its Gaussian prior),
        "bank" (refused for a checkpoint without a bank) or "gaussian"; see draw_latent
    bank_neighbours, bank_min_fingers, bank_contact_m, bank_max_depth_m : bank sampling:
        the draw screens the ``bank_neighbours`` (None: the checkpoint's ``bank_k``) bank
        grasps of the objects most like the cloud (shape descriptor), carried over by the
        principal axes, each grasp's own hand placed in its frame against the object's
        cloud SDF, and picks by seed among those with at least ``bank_min_fingers``
        fingers within ``bank_contact_m`` of the surface that sink at most
        ``bank_max_depth_m`` (see ``_bank_candidates``). 4 fingers against 3 (bundled v1.4, 20
        unseen procedural objects x 3 grasps, ``scripts/ab_refine.py --gen-set``):
        simulation 4.56 -> 3.55 cm (median 2.47 -> 1.68), fingers in contact 3.58 ->
        4.08, volume 1.19 -> 1.52 cm³; 5 fingers: 4.29 cm (more draws fall back); 64
        neighbours instead of 16 (3 fingers): 4.74 cm
    bank_support_vertices, bank_support_cos, bank_support_m : the screen's support rule,
        with gravity (``hold_gravity`` or the call's ``gravity``): among the eligible,
        prefer candidates whose whole stored hand, placed, has at least
        ``bank_support_vertices`` vertices within ``bank_support_m`` of the surface where
        the surface faces down (outward normal · gravity direction > ``bank_support_cos``):
        a hand under the object as well as around it. 0 turns it off; where no candidate
        has such support the rule is dropped. Offline on the val split (30 objects x 10
        eligible candidates, the GF fitted hand simulated on the true mesh,
        ``/work/data/diag14`` in session 14): the 74 % it keeps moved the object 2.08 cm
        against 3.12 cm for all (each half of the objects alone: 1.91 / 2.24); the
        strongest single predictor among contact counts, fingers, depth, palm, thumb
        opposition and a friction-cone LP
    bank_whole_depth, bank_whole_max_depth_m : also screen the whole stored hand (rebuilt
        from its stored pose) to sink at most ``bank_whole_max_depth_m`` into the cloud
        (where none passes: the shallowest quarter): the stored
        points are a subset of the hand and missed fingers 15-26 mm through a flat test box.
        Val split (30 objects x 5, GF column, same seeds; support rule on): without this
        screen simulation 2.04 cm, volume 2.65 cm³; at 5 mm 2.32 cm, 2.31 cm³; at 10 mm
        2.18 cm, 2.39 cm³ (``runs/eval14/val_*``)
    loop_threads, loop_threads_batch : torch threads for the hand fit and the refinement
        when at most ``loop_threads_batch`` grasps are fitted together (None: the caller's
        setting). Their steps are many small ops, where a second thread adds
        synchronisation and no throughput: one grasp on 2 cores, 12 test objects, same
        outputs bit for bit: fit 0.51 -> 0.40 s, refinement 0.30 -> 0.21 s, the grasp
        1.46 -> 1.26 s (16 objects in the host's fast state: 1.35 -> 1.28 s). From 4
        grasps together the second thread pays in the refinement (8 grasps: 0.48 s on two
        threads, 0.63 s on one)
    bf16 : bfloat16 for the decoder; None (the default): where the hardware computes it
        natively, float32 elsewhere (:func:`model.runtime.resolve_bf16`; emulated bfloat16
        made a grasp 4-5x slower on an AVX2-only CPU)
    int8 : the decoder's hidden layers as dynamic int8 matmuls (fp32 path only; see
        ``LatentField``); None (the default): where bfloat16 is off on an x86 CPU
        (:func:`model.runtime.resolve_int8`, ``GF_INT8`` overrides). Session 30, 2-core AVX2
        EPYC: decode + mesh 0.50 -> 0.43 s, one grasp paired -0.06 to -0.10 s; Table 1 (200
        test grasps, with the stride-4 trace, paired against session 29's fp32) GF
        simulation 1.98 -> 1.92 cm (-0.06 +- 0.13), GF + refinement 1.96 -> 1.93, hold test
        1.33 -> 1.36 (+0.03 +- 0.08), volume and depth within noise (docs/PIPELINE.md,
        "int8 decoder")
    chunk_size : points per decoder call
    lipschitz : assumed gradient bound of the hand SDF for adaptive meshing; 0.25 gave
        the very mesh of 1.0 (same vertices, same Chamfer to the dense mesh) on six test
        objects of the bundled checkpoint with 30 % fewer queries (the field is tanh-clamped,
        its gradient is well under 1 away from the surface)
    hand_level_m : the hand is meshed where its SDF equals this (metres; positive: outside
        the zero level set, as ``ReconstructorConfig.hand_level_m``). 0 (the default): at +1
        mm, 20 unseen procedural objects x 2 grasps unrefined (``scripts/ab_refine.py
        --no-refine --gen-set hand_level_m=0.001``), the fitted hands touched with 4.4
        fingers against 3.5 but sank 0.78 against 0.54 cm (volume 5.2 against 2.3 cm³),
        simulation 2.59 against 2.36 cm
    joint_head : for fields with a joint head (``model.decoder.part_joints``), also fit the
        hand to the 21 keypoints the head regresses from the latent
        (:func:`~model.pipeline.field.latent_hand_joints`), weighed by the fit's
        ``keypoint_weight`` (``frame_fit``: 4). The field's mesh alone leaves the fingers
        loose: its thin fingertips are partly missing (true hand to mesh 5-8 mm on the thumb
        and little finger), and the Chamfer fit then bends those fingers, so the fitted hand
        lay 7.4 mm (mean vertex distance) from the true hand that the latent encodes, though
        the mesh lay within 1.8 mm of it. Session 26, bundled v1.7, posterior means of 30
        training grasps with their own objects (``scripts/fit_fidelity.py --split train
        --grasps 30``): 7.5 -> 3.1 mm, simulation 2.77 -> 1.17 cm (the true hands 0.99),
        fingers in contact 2.9 -> 4.2; keypoint weight 1: 3.6 mm, 16: 3.0 mm. The GF column's
        bank draws on 8 test objects x 5 (true-mesh simulation,
        ``scripts/gf_column_stages.py``): the fitted hand 7.3 -> 3.1 mm from the bank hand it
        was drawn from, simulation 2.79 -> 2.41 cm (the bank hands 2.30), depth 0.51 -> 0.39
        cm, fingers 3.1 -> 4.0. Table 1 (the README's command, 200 test grasps): GF column
        simulation 3.24 -> 2.40 cm, depth 0.58 -> 0.46 cm, volume 2.62 -> 2.14 cm³. The
        fit is ~4 % slower (0.98 against 0.95 s median, the host's slow state)
    fit, refine : stage settings; ``frame_fit`` replaces ``fit`` for hand-frame fields,
        whose latent gives the wrist frame to start from (one start: mean fit error
        4.26 mm against 4.23 mm with two, in 77 % of the time, six test objects). 10 + 90
        steps at 1.5x the learning rates: known hands (16, from a wrist frame 8 degrees
        and 5 mm off) fit back to a mean joint error of 0.188 cm (max 0.244) against
        0.201 (0.299) with 15 + 120 at 1x; on 15 test objects of the bundled checkpoint
        the fit error is 3.84 mm against 3.86 mm, in 62 % of the time. Session 23: 10 + 70
        steps at 2x (the default) against 10 + 90 at 1.5x, 20 unseen procedural objects x 2
        grasps (``scripts/ab_refine.py --gen-set frame_fit.full_steps=90 --gen-set
        frame_fit.lr_scale=1.5``): fit error 3.73 against 3.69 mm; after refinement
        simulation 1.94 against 1.98 cm (median 1.11 / 1.51, within this measure's noise),
        volume 1.92 against 2.30 cm³, contact 100 % both; the fit 0.64 against 0.84 s of a
        grasp (12 test objects, paired, AVX-512 machine in its slow state). Known hands
        from a wrist frame 8 degrees and 5 mm off: mean joint error 0.191 against 0.184 cm
        (max 0.271 / 0.244, 12 hands); 10 + 60 steps reached 0.282 cm max
    object_sdf_points : cloud points the refinement's object SDF is built from (a seeded
        subset of larger clouds; the dataset's and the evaluation's clouds have 3,000). Its
        normal orientation compares every pair of points, so its cost grows with the
        square of the cloud: a 30,000-point cloud (a mesh upload sampled to GF_MAX_POINTS)
        took 7-8 s where 3,000 points take 0.2 s
    part_queries : part-head queries per GF hand mesh (the other vertices take their
        nearest queried vertex's label); None queries every vertex
    metrics : compute per-grasp metrics
    metrics_before_refine : also measure the fitted hand before refinement (evaluation's
        GF column; the service turns it off to halve the metrics' cost)
    hold_test : the physics check after refinement: each grasp's hand is held fixed
        against the object surface reconstructed from the cloud (the caller gives no
        mesh to it: the refinement's cloud SDF, marching cubes, V-HACD) under gravity
        ``hold_gravity`` (m/s², caller's frame), and the object's displacement is
        simulated as in the evaluation (35 steps); see ``Grasp.hold_cm``
    hold_attempts : draws per grasp at most (>= 1): a grasp that moves the object more
        than ``hold_max_cm`` is drawn again with the attempt's seed (``seed`` then
        ``seed + ATTEMPT_STRIDE * a``; bank: the ``a``-th next eligible candidate), and
        the attempt with the smallest displacement is kept. Every attempt costs decode,
        fit and refinement again, so a request costs at most this many times as much.
        Val split (20 objects x 5 grasps, bundled v1.4): 3 draws 1.72 cm (1.71 draws per
        grasp, 3 % of grasps still drop the object), 5 draws 1.26 cm (2.08, 0 %)
    hold_max_cm : displacement (cm) under which a grasp is taken as holding
    hold_max_depth_m : a refined hand deeper than this (metres) in the cloud's SDF fails
        the test whatever the simulation says, and is kept only when every attempt sank:
        a hand through the object locks it in place in pybullet. Test split, session 14
        (v1.7, support rule): three kept grasps of one 14 x 13 x 5 cm box went 25 mm
        through it (85 cm³ each, "holding" at 0.6-1.4 cm), a third of the column's volume
    hold_shifts, hold_shift_m : the test's score is the mean displacement over the hand as
        placed and ``hold_shifts`` copies shifted by ``hold_shift_m`` (0, 2 or 4: ± one or
        both horizontal axes, perpendicular to gravity): the reconstructed surface is a few
        millimetres off the true one, and a grasp that holds only at one exact placement
        often does not hold the real object. A draw whose unshifted hand already drops
        the object (> 4x ``hold_max_cm``) skips the shifted copies. On the val split (20
        objects x 5 grasps, 3 draws, the same draws scored each way): true-mesh
        displacement 1.76-1.98 cm with the unshifted hand alone, 1.53-1.63 cm with 4
        shifts of 1.5 mm
    hold_prescreen : with a grasp bank that stores its hands' poses (``graspfield fit-prior
        --bank`` from session 10 on), each draw first simulates the whole stored hands of up
        to this many eligible candidates (unshifted, no decoding) in the hold test's world
        (the surface reconstructed from the cloud) and decodes the first that holds (see
        ``_bank_prescreened``); with or without the hold test (session 27); 0 or 1: off;
        None (the default, session 29): 8 without the hold test, off with it
        (:meth:`Generator.prescreen_count`). Session 29, Table 1's command (200 test
        grasps, paired against off), with the 900-face screening hand and
        ``hold_decomposition="clusters"``: GF column simulation 2.35 -> 1.98 cm (-0.37 +-
        0.12), volume 2.17 -> 2.19 cm³, depth 0.46 -> 0.47 cm; GF + refinement 2.29 ->
        1.96 cm (-0.33 +- 0.10); with the hold test it does harm: hold column 1.33 ->
        1.46 cm (+0.13 +- 0.08), volume 2.76 -> 3.25 cm³ (+0.50 +- 0.46), because the hold
        test already redraws what drops the object, hence off there. Session 27 (full
        hand, V-HACD): GF 2.35 -> 1.90 cm (-0.46 +- 0.16), one grasp 1.31 -> 1.53 s; 20
        unseen procedural objects x 2 unrefined (``scripts/ab_refine.py --no-refine
        --gen-set hold_prescreen=8``) 1.91 -> 1.58 cm
    hold_prescreen_faces : the prescreen simulates the stored hands with the hand
        model's template decimated to at most this many faces
        (``HandModel.coarse_mesh``; 900 -> 445 vertices and 886 of the 3,734 faces), 0:
        the full hand. pybullet's collision detection is most of a simulation's cost
        (2.2 ms a step with the full hand): one prescreen simulation 0.08-0.10 s with the
        full hand, 0.04 s at 900 faces (session 28). The simulation is chaotic (a 0.2 mm
        jitter of the full hand keeps a displacement rank correlation of only 0.67; the
        900-face hand 0.58), so the coarse hand screens nearly as well: Table 1's GF
        column with ``hold_prescreen=8`` read 2.09 cm at 900 faces against 1.90 cm with
        the full hand (paired +0.19 +- 0.13) and 2.35 cm without the prescreen (-0.27 +-
        0.11). The hold test itself always simulates the full fitted hand
    hold_test_faces : the hold test simulates each fitted hand decimated to at most this
        many faces (``HandModel.coarse_mesh``), 0 (the default): the full hand. Session 29,
        Table 1's hold column (200 test grasps, paired against 0): 900 faces 1.33 -> 1.52
        cm (+0.20 +- 0.09), volume 2.76 -> 2.52 cm³, the hold stage 5.1 -> 2.3 s an
        object (2.81 -> 2.34 s a grasp); 400 faces 1.64 cm (+0.31 +- 0.11), 2.11 s a grasp.
        A cheaper but noisier test: off by default
    hold_vhacd_resolution : V-HACD voxel budget of the reconstructed surface (the
        evaluation uses 100,000 on true meshes; 20,000 took 0.6 s instead of 4.4 s on a
        bowl's 15,000-face cloud surface)
    hold_decomposition : how the hold test's world (and the prescreen's) splits the
        surface reconstructed from the cloud into convex parts: ``"vhacd"`` (pybullet's
        V-HACD at ``hold_vhacd_resolution``), ``"clusters"``
        (``model.metrics.simulation.cluster_hulls``: recursive 2-means on the surface,
        split where a hull exceeds the cloud SDF's occupied cells) or ``"auto"`` (the
        default): V-HACD for the hold test, the clusters when only the prescreen uses the
        world. On the 40 objects of Table 1, V-HACD took 0.03 s on convex objects and
        0.3-2.5 s (40-85 hulls) on concave ones, mean 0.47 s; the clusters 5-200 ms
        (median 40 ms) with comparable hull volumes (session 28). They screen as well
        (GF column with the prescreen: 1.98 cm with the clusters, session 29; 2.09 cm with
        V-HACD, session 28; same 200 grasps, unpaired), but predict the true mesh's
        outcome worse for the hold test: Table 1's hold column 1.33 -> 1.53 cm (paired
        +0.20 +- 0.07; volume 2.76 -> 2.58 cm³), for 2.81 -> 2.57 s a grasp (session 29)
    hold_max_hulls : at most this many convex parts with ``hold_decomposition="clusters"``
    """

    resolution: int = 64
    initial_resolution: int = 32
    first_stage_resolution: int | None = 64
    first_stage_initial_resolution: int | None = 16
    mode: str = "adaptive"
    frame_tries: int = 8
    sampler: str = "auto"
    bank_neighbours: int | None = None
    bank_min_fingers: int = 4
    bank_contact_m: float = 0.006
    bank_max_depth_m: float = 0.005
    bank_support_vertices: int = 5
    bank_support_cos: float = 0.7
    bank_support_m: float = 0.006
    bank_whole_depth: bool = True
    bank_whole_max_depth_m: float = 0.01
    loop_threads: int | None = 1
    loop_threads_batch: int = 2
    palm_reach_m: float = 0.05
    frame_max_depth_m: float = 0.01
    bf16: bool | None = None
    int8: bool | None = None
    chunk_size: int = 4096
    lipschitz: float = 0.25
    hand_level_m: float = 0.0
    fit: FitConfig = field(default_factory=FitConfig)
    joint_head: bool = True
    frame_fit: FitConfig = field(default_factory=lambda: FitConfig(
        num_inits=1, rigid_steps=10, full_steps=70, perturb_deg=20.0, lr_scale=2.0,
        keypoint_weight=4.0))
    refine: RefineConfig = field(default_factory=lambda: RefineConfig(**GENERATOR_REFINE))
    metrics: bool = True
    metrics_before_refine: bool = True
    part_queries: int | None = 8000
    object_sdf_points: int = 3000
    hold_test: bool = False
    hold_attempts: int = 5
    hold_max_cm: float = 2.0
    hold_max_depth_m: float = 0.01
    hold_shifts: int = 4
    hold_shift_m: float = 0.0015
    hold_prescreen: int | None = None
    hold_prescreen_faces: int = 900
    hold_test_faces: int = 0
    hold_gravity: tuple[float, float, float] = (0.0, 0.0, -9.8)
    hold_vhacd_resolution: int = 20_000
    hold_decomposition: str = "auto"
    hold_max_hulls: int = 32


SAMPLERS = ("auto", "bank", "gaussian")
HOLD_DECOMPOSITIONS = ("auto", "clusters", "vhacd")
DEFAULT_PRESCREEN = 8  # stored hands a bank draw screens without the hold test (hold_prescreen)
ATTEMPT_STRIDE = 7_000_003
"""Seed offset between a grasp's hold-test attempts (Gaussian draws: seed + stride * a)."""


@dataclass
class _Decoded:
    seed: int
    vertices_m: NDArray[np.float32]  # object-centric metres
    faces: NDArray[np.int32]
    parts: NDArray[np.int64]
    num_queries: int  # meshing queries
    part_queries: int  # part-head queries at the mesh vertices
    mesh_seconds: float
    frame: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None  # R, wrist (m)
    joints: NDArray[np.float64] | None = None  # (21, 3) joint head, OpenPose order (m)


class _BankCandidates(NamedTuple):
    latents: torch.Tensor  # (C, latent_dim)
    eligible: NDArray[np.int64]  # (M,) rows the draws pick from
    hands_m: NDArray[np.float64] | None  # (C, P, 3) stored hands placed in the cloud


@dataclass
class _Candidate:
    """One attempt of one grasp after decode, fit and (optional) refinement; object-centric
    metres."""

    decoded: _Decoded
    params: Any  # HandParams batch of one (torch), refined if refinement ran
    fit_error: float
    fit_vertices: torch.Tensor  # (V, 3) the fit, before refinement
    fit_joints: torch.Tensor  # (21, 3)
    vertices: torch.Tensor  # (V, 3) the returned hand
    joints: torch.Tensor  # (21, 3)
    hold_cm: float | None = None
    sunk: bool = False  # the hold test found it deeper than hold_max_depth_m in the cloud


@dataclass
class RunOutput:
    """:meth:`Generator.run`: the result plus the fitted hands before refinement.

    Attributes
    ----------
    result : GenerationResult
    fitted_vertices : (G, V, 3) metres, caller's frame (same order as ``result.grasps``)
    fitted_joints : (G, 21, 3) metres, caller's frame
    """

    result: GenerationResult
    fitted_vertices: NDArray[np.float64]
    fitted_joints: NDArray[np.float64]


class Generator:
    """Grasp synthesis from a GF-VAE checkpoint.

    Parameters
    ----------
    net : GraspingFieldVAE (eval mode)
    metadata : checkpoint metadata record
    hand : HandModel, optional (default: the bundled open hand)
    config : GeneratorConfig, optional
    """

    def __init__(self, net: torch.nn.Module, metadata: dict[str, Any] | None = None,
                 hand: HandModel | None = None, config: GeneratorConfig | None = None) -> None:
        self.net = net.eval()
        self.metadata = dict(metadata or {})
        self.hand = hand or load_hand_model()
        self.config = with_precision(config or GeneratorConfig(), self.net)
        if self.config.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, "
                             f"got {self.config.sampler!r}")
        if int(self.config.hold_attempts) < 1:
            raise ValueError(f"hold_attempts must be >= 1, got {self.config.hold_attempts}")
        if int(self.config.hold_shifts) not in (0, 2, 4):
            raise ValueError(f"hold_shifts must be 0, 2 or 4, got {self.config.hold_shifts}")
        if self.config.hold_prescreen is not None and int(self.config.hold_prescreen) < 0:
            raise ValueError(f"hold_prescreen must be None or >= 0, got "
                             f"{self.config.hold_prescreen}")
        if self.config.hold_decomposition not in HOLD_DECOMPOSITIONS:
            raise ValueError(f"hold_decomposition must be one of "
                             f"{', '.join(HOLD_DECOMPOSITIONS)}, got "
                             f"{self.config.hold_decomposition!r}")
        if self.config.sampler == "bank" and not getattr(self.net, "has_bank", False):
            raise ValueError("this checkpoint has no grasp bank (graspfield fit-prior --bank)")
        data_cfg = (self.metadata.get("config") or {}).get("data", {})
        self.num_object_points = int(data_cfg.get("object_points", 1024))

    @classmethod
    def from_checkpoint(cls, path: str | Path, hand: HandModel | None = None,
                        config: GeneratorConfig | None = None) -> Generator:
        """Load a GF-VAE checkpoint (safetensors, never unpickled)."""
        from model.checkpoint import load_checkpoint

        loaded = load_checkpoint(path)
        if not hasattr(loaded.model, "decode") or not hasattr(loaded.model, "sample_latent"):
            raise ValueError(f"{path}: not a grasping-field checkpoint")
        gen = cls(loaded.model, loaded.metadata, hand, config)
        gen.checkpoint_path = str(path)
        return gen

    @property
    def sampler(self) -> str:
        """The sampler draws use: "bank" (a grasp bank), "gaussian" (hand-frame fields'
        fitted priors) or "prior" (the network's own)."""
        if self.config.sampler != "gaussian" and getattr(self.net, "has_bank", False):
            return "bank"
        return "gaussian" if getattr(self.net, "has_frame", False) else "prior"

    @property
    def info(self) -> dict[str, Any]:
        """Name, version, task, hand model, config summary and evaluation table."""
        meta = self.metadata
        cfg = meta.get("config") or {}
        model_cfg = cfg.get("model", {})
        return {
            "name": Path(getattr(self, "checkpoint_path", "graspfield")).stem,
            "version": meta.get("code_version", "unknown"),
            "task": "grasp_synthesis",
            "hand_model": {"name": (meta.get("hand_model") or {}).get("name", self.hand.name),
                           "sha256": (meta.get("hand_model") or {}).get("sha256")},
            "config": {"object_dim": model_cfg.get("object_dim"),
                       "hand_latent_dim": model_cfg.get("hand_latent_dim"),
                       "decoder_width": (model_cfg.get("decoder") or {}).get("width"),
                       "object_points": self.num_object_points,
                       "training_steps": meta.get("training_steps"),
                       "mode": self.config.mode, "resolution": self.config.resolution,
                       "bf16": self.config.bf16, "int8": self.config.int8,
                       "sampler": self.sampler},
            "evaluation": meta.get("evaluation", {}),
        }

    # ------------------------------------------------------------------ stages
    def prepare_object(self, object_points: ArrayLike, seed: int
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], torch.Tensor]:
        """Centre and subsample the cloud; returns centre, centred cloud (m), encoder input."""
        pts = np.asarray(object_points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 16:
            raise ValueError(f"object_points must be (N >= 16, 3), got {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("object_points contains NaN or infinite values")
        centre = pts.mean(0)  # the surface-point centroid, as in the training data
        centred = pts - centre
        rng = np.random.default_rng(seed)
        n = self.num_object_points
        idx = rng.choice(len(centred), n, replace=len(centred) < n)
        enc = torch.as_tensor(centred[idx] * GF_SCALE, dtype=torch.float32)[None]
        return centre, centred, enc

    def encode_object(self, object_points: ArrayLike, seed: int
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], torch.Tensor,
                                 torch.Tensor]:
        """A request's object state: centre (3,) m, centred cloud (N, 3) m, object code
        (1, object_dim) and the object's own latent (latent_dim,): the first prior draw of
        ``seed`` with the hand code zeroed, so the object SDF does not depend on which
        grasps were drawn (``object_sdf(centred, latent)``)."""
        centre, centred, enc = self.prepare_object(object_points, seed)
        with torch.no_grad():
            code = self.net.encode_object(enc)
            object_latent = self.net.sample_latent(code, 1, seed)[0].clone()
            object_latent[: int(self.net.hand_latent_dim)] = 0.0
        return centre, centred, code, object_latent

    def _palm_local_gf(self) -> torch.Tensor:
        """Palm centre of the mean-pose hand in its wrist frame, GF units (cached)."""
        self._mean_hand_local_gf()
        return self._palm_local

    def _mean_hand_local_gf(self) -> torch.Tensor:
        """Every 4th vertex of the mean-pose hand in its wrist frame, (V/4, 3) GF units."""
        if not hasattr(self, "_hand_local"):
            with torch.no_grad():
                rest = self.hand(hand_pose=self.hand.hands_mean.detach().reshape(1, 45).float())
            palm = torch.as_tensor(np.asarray(self.hand.vertex_parts) == 0)
            local = (rest.vertices[0] - rest.joints16[0, 0]).detach()
            self._palm_local = (local[palm].mean(0) * GF_SCALE).float()
            self._hand_local = (local[::4] * GF_SCALE).float()
        return self._hand_local

    def draw_latent(self, object_code: torch.Tensor, centred_points: NDArray[np.float64],
                    seed: int, object_sdf: CloudSDF | None = None) -> torch.Tensor:
        """One decoder latent for grasp seed ``seed``, (1, latent_dim).

        Checkpoints with a grasp bank (unless ``config.sampler`` is "gaussian"): see
        :meth:`_bank_candidates`. Hand-frame fields: up to ``config.frame_tries`` prior draws (seeds ``seed``,
        ``seed + 1_000_003``, ...); the first whose palm centre lies within
        ``config.palm_reach_m`` of the object cloud — and, given ``object_sdf``, whose
        mean-pose hand placed in the frame sinks at most ``config.frame_max_depth_m`` into
        the object — is kept. Else the in-reach draw that sinks least, else the closest: a
        bounded, deterministic rejection of frames the prior put away from or through the
        object. Other fields (and ``frame_tries = 1``): the prior draw of ``seed``.
        """
        decoder = getattr(self.net, "decoder", None)
        tries = max(1, int(self.config.frame_tries))
        if self.sampler == "bank":
            gravity = np.asarray(self.config.hold_gravity, np.float64)
            return self._bank_pick(self._bank_candidates(object_code, centred_points,
                                                         object_sdf, gravity=gravity), seed)
        if getattr(decoder, "frame_head", None) is None or tries == 1:
            return self.net.sample_latent(object_code, 1, seed)
        from scipy.spatial import cKDTree

        tree = cKDTree(centred_points)
        best, best_key = None, (np.inf, np.inf)
        for t in range(tries):
            latent = self.net.sample_latent(object_code, 1, seed + 1_000_003 * t)
            rot, wrist = latent_hand_frame(self.net, latent)  # type: ignore[misc]
            palm = (rot @ self._palm_local_gf() + wrist).double().numpy() / GF_SCALE
            d = float(tree.query(palm)[0])
            depth = 0.0
            if object_sdf is not None:
                template = (self._mean_hand_local_gf() @ rot.T + wrist) / GF_SCALE
                with torch.no_grad():
                    depth = max(0.0, -float(object_sdf(template[None].float()).min()))
            reach = d <= self.config.palm_reach_m
            # Sort key: in reach first, then least sunk (in reach) or closest (out of reach).
            key = (0.0, depth) if reach else (1.0, d)
            if key < best_key:
                best, best_key = latent, key
            if reach and depth <= self.config.frame_max_depth_m:
                break
        assert best is not None
        return best

    def _bank_candidates(self, object_code: torch.Tensor, centred_points: NDArray[np.float64],
                         object_sdf: CloudSDF | None, whole_hands: bool = False,
                         gravity: NDArray[np.float64] | None = None) -> _BankCandidates:
        """The grasp bank's candidate latents for a cloud and the rows a draw picks from.

        The ``bank_neighbours`` (None: the checkpoint's ``bank_k``) bank grasps whose
        objects' shape descriptors are nearest to the cloud's
        (:func:`model.geometry.shape.shape_descriptor`) are each rotated into the cloud
        by the principal axes, ``A = E_cloud F E_bank^T`` for the four proper axis flips
        ``F``: wrist frame ``(A R, A w)``. Each candidate's own hand (stored vertices,
        part-labelled) is placed in its frame and measured with the object's cloud SDF:
        fingers (thumb..little) with a vertex within ``bank_contact_m`` of the surface,
        and the deepest vertex. Eligible: those with >= ``bank_min_fingers`` fingers
        sinking <= ``bank_max_depth_m``; if none qualifies, the best quarter by (fingers,
        depth); without an SDF, all. With stored hand poses, the eligible are then
        narrowed to those whose whole stored hand sinks at most ``bank_whole_max_depth_m``
        (else the shallowest quarter; ``bank_whole_depth``) and, given ``gravity`` (any
        length, the cloud's frame), to those whose whole hand supports the object from
        below (the config's ``bank_support_*``) where any does. A latent is
        ``[bank z, carried frame, object_code]``.

        Returns
        -------
        _BankCandidates
            latents (C, latent_dim), eligible (M,) row indices into them (:meth:`_bank_pick`)
            and each candidate's whole stored hand placed in the cloud (C, V, 3)
            object-centric metres (only with ``whole_hands``, for the pre-screen; None
            without an SDF or without stored hand poses, ``fit-prior --bank`` before
            session 10)
        """
        from model.geometry.shape import shape_descriptor
        from model.nets.decoder import frame_vector, rot6d_columns_to_matrix

        cfg = self.config
        net: Any = self.net
        desc, axes = shape_descriptor(centred_points)
        k = min(int(cfg.bank_neighbours or int(net.bank_k)), len(net.bank_z))
        dist = torch.linalg.vector_norm(net.bank_shape.double() - torch.as_tensor(desc), dim=1)
        near = dist.topk(k, largest=False).indices  # (k,)
        stored = net.bank_frame[near].float()  # frame_vector layout: [p, R[:, 0], R[:, 1]]
        # Gram-Schmidt in float32, as the decoder's frame head reads the stored frame.
        bank_rot = rot6d_columns_to_matrix(stored[:, 3:9]).double()
        bank_wrist = stored[:, :3].double()
        align = (torch.as_tensor(axes)[None, None] @ torch.as_tensor(AXIS_FLIPS)[None]
                 @ net.bank_axes[near].double().transpose(1, 2)[:, None])  # (k, 4, 3, 3)
        rot = (align @ bank_rot[:, None]).reshape(-1, 3, 3)
        wrist = (align @ bank_wrist[:, None, :, None]).reshape(-1, 3)
        source = near.repeat_interleave(_FLIPS)
        frames = frame_vector(rot.float(), wrist.float())
        latents = torch.cat([net.bank_z[source].float(), frames,
                             object_code.detach().float().cpu().expand(len(source), -1)], dim=1)
        latents = latents.to(device=object_code.device, dtype=object_code.dtype)
        if object_sdf is None or not net.bank_hand.shape[1]:
            return _BankCandidates(latents, np.arange(len(latents)), None)
        with torch.no_grad():
            hands = net.bank_hand[source].float()
            world = (hands @ rot.float().transpose(1, 2) + wrist.float()[:, None, :]) / GF_SCALE
            sdf = object_sdf(world).double().numpy()  # (k * 4, P) metres
        parts = net.bank_hand_parts.numpy()
        touching = sdf <= cfg.bank_contact_m
        fingers = np.stack([touching[:, parts == f].any(1) for f in range(1, 6)], 1).sum(1)
        depth = np.maximum(0.0, -sdf.min(1))
        ok = np.flatnonzero((fingers >= cfg.bank_min_fingers) & (depth <= cfg.bank_max_depth_m))
        if not len(ok):
            order = np.lexsort((depth, -fingers))  # most fingers, then shallowest
            ok = order[: max(1, len(order) // 4)]
        screen = len(ok) > 1 and (cfg.bank_whole_depth or gravity is not None)
        whole = None
        if (whole_hands or screen) and len(net.bank_hand_pose) == len(net.bank_z):
            # The whole stored hands: the hand model at zero global orientation, minus its
            # wrist joint, is the hand in its wrist frame.
            pose = net.bank_hand_pose[source].float()
            with torch.no_grad():
                rest = self.hand(torch.zeros(len(source), 3), pose[:, :45], pose[:, 45:])
                local = (rest.vertices - rest.joints16[:, :1]).double()
            whole = (local @ rot.transpose(1, 2) + wrist[:, None, :] / GF_SCALE).numpy()
        if whole is not None and screen:
            whole_sdf, normal = _placed_sdf(whole[ok], object_sdf)
            if cfg.bank_whole_depth:
                # The stored points are a subset of the hand: the whole hand can sink where
                # they do not (a 14 x 13 x 5 cm test box: 15-26 mm through it).
                # Where none is that shallow, the shallowest quarter.
                sunk = -whole_sdf.min(1)
                shallow = sunk <= max(cfg.bank_whole_max_depth_m,
                                      float(np.sort(sunk)[(len(sunk) - 1) // 4]))
                ok, whole_sdf, normal = ok[shallow], whole_sdf[shallow], normal[shallow]
            if gravity is not None and int(cfg.bank_support_vertices) > 0 and len(ok) > 1:
                count = _support_counts(whole_sdf, normal, np.asarray(gravity, np.float64),
                                        cfg.bank_support_m, cfg.bank_support_cos)
                if (count >= cfg.bank_support_vertices).any():
                    ok = ok[count >= cfg.bank_support_vertices]
        return _BankCandidates(latents, ok, whole if whole_hands else None)

    @staticmethod
    def _bank_pick(candidates: _BankCandidates, seed: int, attempt: int = 0,
                   taken: set[int] | None = None) -> torch.Tensor:
        """The eligible candidate of ``seed``, (1, latent_dim). The pick depends on the
        seed alone (a grasp stays reproducible alone), and any ``m`` consecutive seeds pick
        the ``m`` eligible candidates once each (:func:`_spread_pick`), so a request's
        grasps repeat only when fewer qualify than grasps were asked for. Hold-test
        attempt ``a`` of the seed takes the candidate ``a * max(1, m // 4)`` places after
        it (mod ``m``): a quarter of the list away, another source grasp, not one of the
        same grasp's neighbouring axis flips (on the val split the adjacent candidate
        failed the test with the first far more often than one two places on).

        ``taken`` (hold-test retries, ``attempt >= 1``): bank source grasps already drawn
        in this request (row // 4, the four axis flips of one stored grasp). The retry
        steps on from its position to the first candidate of another source grasp and adds
        that source to ``taken``; where every eligible source is taken it keeps its own
        position. Without this, retries of different grasps of one request converge on the
        one candidate that holds (bundled v1.7, a pear, 4 grasps: 3 were the same grasp).
        A retry then depends on the request's other grasps; first attempts never do."""
        latents, ok = candidates.latents, candidates.eligible
        pos = _attempt_position(len(ok), seed, attempt)
        if taken is not None:
            pos = _untaken_position(ok, pos, taken if attempt >= 1 else set())
            taken.add(int(ok[pos]) // _FLIPS)
        return latents[[int(ok[pos])]]

    def prescreen_count(self, hold_test: bool) -> int:
        """How many stored hands a bank draw screens (``config.hold_prescreen``; None: 8
        without the hold test, 0 with it); 0 or 1: no prescreen."""
        value = self.config.hold_prescreen
        if value is None:
            return 0 if hold_test else DEFAULT_PRESCREEN
        return int(value)

    def _simulated_hand(self, max_faces: int) -> tuple[Any, NDArray[np.int64]]:
        """(vertex rows, faces) of the hand a physics test simulates: the coarse mesh of
        at most ``max_faces`` faces (``HandModel.coarse_mesh``), or for 0 the full hand."""
        if int(max_faces) > 0:
            return self.hand.coarse_mesh(int(max_faces))
        return slice(None), np.asarray(self.hand.faces)

    def _bank_prescreened(self, candidates: _BankCandidates, seed: int, attempt: int,
                          score: Any, screens: int) -> torch.Tensor:
        """:meth:`_bank_pick` with a physics pre-screen of the stored hands: from the
        pick's position, the first of at most ``screens`` eligible candidates whose
        own stored hand, placed in its carried frame, holds the reconstructed object
        (``score(row)`` <= ``hold_max_cm``), else the one that moved it least. Costs one
        simulation per screened candidate and no decoding."""
        latents, ok = candidates.latents, candidates.eligible
        m = len(ok)
        start = _attempt_position(m, seed, attempt)
        best_row, best_score = int(ok[start]), np.inf
        for j in range(min(m, max(1, screens))):
            row = int(ok[(start + j) % m])
            value = float(score(row))
            if value < best_score:
                best_row, best_score = row, value
            if value <= self.config.hold_max_cm:
                break
        return latents[[best_row]]

    def decode_grasp(self, latent: torch.Tensor, bounds: tuple[NDArray, NDArray], seed: int,
                     mode: str | None = None, resolution: int | None = None) -> _Decoded:
        """Mesh one latent's hand surface (object-centric metres) with part labels
        (``mode`` and ``resolution``: None takes the config's)."""
        cfg = self.config
        lf = LatentField(self.net, latent, cfg.chunk_size, cfg.bf16, int8=bool(cfg.int8))
        mesh = extract_hand_mesh(lf, bounds, mode=mode or cfg.mode,  # type: ignore[arg-type]
                                 resolution=resolution or cfg.resolution,
                                 initial_resolution=cfg.initial_resolution,
                                 lipschitz=cfg.lipschitz,
                                 first_stage_resolution=cfg.first_stage_resolution,
                                 first_stage_initial_resolution=cfg.first_stage_initial_resolution,
                                 level=float(cfg.hand_level_m) * GF_SCALE)
        parts = vertex_parts(lf, mesh.vertices, cfg.part_queries)
        gf_frame = latent_hand_frame(self.net, latent)
        frame = None if gf_frame is None else (gf_frame[0].double().numpy(),
                                               gf_frame[1].double().numpy() / GF_SCALE)
        gf_joints = latent_hand_joints(self.net, latent) if cfg.joint_head else None
        joints = None if gf_joints is None else gf_joints.double().numpy() / GF_SCALE
        return _Decoded(seed, (mesh.vertices / GF_SCALE).astype(np.float32), mesh.faces, parts,
                        mesh.num_queries, lf.num_queries - mesh.num_queries,
                        float(mesh.timings["total"]), frame, joints)

    def object_sdf(self, centred_points: NDArray[np.float64], latent: torch.Tensor) -> CloudSDF:
        """The refinement's object SDF: cloud distances signed by the network (see refine)."""
        lf = LatentField(self.net, latent, self.config.chunk_size, self.config.bf16,
                         int8=bool(self.config.int8))

        def network_sdf_m(x: NDArray[np.float64]) -> NDArray[np.float32]:
            return lf.evaluate(np.asarray(x) * GF_SCALE).object_sdf / GF_SCALE

        normals = orient_normals(centred_points, estimate_normals(centred_points), network_sdf_m)
        return CloudSDF(centred_points, normals)

    # ------------------------------------------------------------------ API
    def generate(self, object_points: ArrayLike, num_grasps: int = 8, seed: int = 0,
                 refine: bool = True, object_mesh: tuple[ArrayLike, ArrayLike] | None = None,
                 hold_test: bool | None = None, gravity: ArrayLike | None = None,
                 ) -> GenerationResult:
        """Sample grasps for one object.

        Parameters
        ----------
        object_points : (N, 3) float, metres, caller's frame
            Object surface samples (N >= 16; subsampled to the encoder's count).
        num_grasps : int
            Number of latent draws; grasp ``k`` uses seed ``seed + k``.
        seed : int
        refine : bool
            Run the refinement; metrics are reported before and after.
        object_mesh : ((V, 3), (F, 3)), optional
            The object's mesh in the caller's frame (metres) for the metrics; without it
            the metrics use the surface reconstructed from the cloud. The hold test never
            uses it (it sees what the network sees: the cloud).
        hold_test : bool, optional
            Run the physics hold test (None: ``config.hold_test``).
        gravity : (3,) float, optional
            Direction of gravity for the hold test in the caller's frame (any length; None:
            ``config.hold_gravity``); scaled to 9.8 m/s².

        Returns
        -------
        GenerationResult
            Grasps in the caller's frame; ``timings`` per stage in seconds.
        """
        return self.run(object_points, num_grasps, seed, refine, object_mesh, hold_test,
                        gravity).result

    def run(self, object_points: ArrayLike, num_grasps: int = 8, seed: int = 0,
            refine: bool = True, object_mesh: tuple[ArrayLike, ArrayLike] | None = None,
            hold_test: bool | None = None, gravity: ArrayLike | None = None,
            ) -> RunOutput:
        """:meth:`generate`, also returning the fitted hands before refinement (for eval)."""
        from model.pipeline.evaluation import grasp_metrics

        if num_grasps < 1:
            raise ValueError(f"num_grasps must be >= 1, got {num_grasps}")
        cfg = self.config
        hold = cfg.hold_test if hold_test is None else bool(hold_test)
        hold_gravity = np.asarray(cfg.hold_gravity if gravity is None else gravity, np.float64)
        norm = float(np.linalg.norm(hold_gravity)) if hold_gravity.shape == (3,) else 0.0
        if not (np.isfinite(norm) and norm > 0.0):
            raise ValueError(f"gravity must be a non-zero finite (3,) vector, got {gravity}")
        hold_gravity = hold_gravity / norm * 9.8
        t0 = time.perf_counter()
        timings: dict[str, float] = {}
        centre, centred, code, object_latent = self.encode_object(object_points, seed)
        obj_sdf = None
        sdf_cloud = centred
        if len(centred) > self.config.object_sdf_points:
            sdf_cloud = random_subsample(centred, self.config.object_sdf_points, seed)[0]
        if getattr(self.net, "has_frame", False) and self.config.frame_tries > 1:
            obj_sdf = self.object_sdf(sdf_cloud, object_latent)  # also the refinement's
        sdf_cache = [obj_sdf]

        def cloud_sdf() -> CloudSDF:
            if sdf_cache[0] is None:
                sdf_cache[0] = self.object_sdf(sdf_cloud, object_latent)
            return sdf_cache[0]

        screens = self.prescreen_count(hold)
        want_prescreen = screens > 1  # with or without the hold test
        with torch.no_grad():  # the bank's candidates are the request's, picks per seed
            bank = (self._bank_candidates(code, centred, obj_sdf, whole_hands=want_prescreen,
                                          gravity=hold_gravity)
                    if self.sampler == "bank" else None)
        timings["encode"] = time.perf_counter() - t0
        world: Any = None
        screened: dict[int, float] = {}  # bank row -> its stored hand's displacement (cm)
        taken: set[int] | None = set() if hold else None  # bank sources drawn (retries skip)
        prescreen = want_prescreen and bank is not None and bank.hands_m is not None

        screen_ids, screen_faces = (self._simulated_hand(cfg.hold_prescreen_faces)
                                    if prescreen else (None, None))
        test_ids, test_faces = (self._simulated_hand(cfg.hold_test_faces) if hold
                                else (None, None))

        def stored_hand_score(row: int) -> float:
            if row not in screened:
                t = time.perf_counter()
                screened[row] = (np.inf if world is None else float(world.displacement(
                    bank.hands_m[row][screen_ids], screen_faces).displacement_cm))
                _add(timings, "hold", time.perf_counter() - t)
            return screened[row]

        def draw(k: int, attempt: int) -> torch.Tensor:
            if bank is not None:
                if prescreen:
                    return self._bank_prescreened(bank, seed + k, attempt, stored_hand_score,
                                                  screens)
                return self._bank_pick(bank, seed + k, attempt, taken)
            return self.draw_latent(code, centred, seed + k + ATTEMPT_STRIDE * attempt,
                                    obj_sdf)

        attempts = max(1, int(cfg.hold_attempts)) if hold else 1
        bounds = meshing_bounds(centred * GF_SCALE)
        best: dict[int, _Candidate] = {}
        tries = dict.fromkeys(range(num_grasps), 0)
        pending = list(range(num_grasps))
        with (tempfile.TemporaryDirectory(prefix="gf-hold-") if hold or prescreen
              else contextlib.nullcontext("")) as tmp:
            try:
                if prescreen:
                    world = self._hold_world(cloud_sdf(), tmp, hold_gravity, timings, hold)
                for attempt in range(attempts):
                    if not pending:
                        break
                    with torch.no_grad():
                        latents = torch.cat([draw(k, attempt) for k in pending])
                    cands = self._decode_fit_refine(latents, [seed + k for k in pending],
                                                    bounds, refine, cloud_sdf, timings)
                    if hold and world is None and any(c is not None for c in cands):
                        world = self._hold_world(cloud_sdf(), tmp, hold_gravity, timings,
                                                 hold)
                    t = time.perf_counter()
                    retry = []
                    for k, cand in zip(pending, cands, strict=True):
                        tries[k] += 1
                        if hold and cand is not None and world is not None:
                            cand.hold_cm = self._hold_score(
                                world, cand.vertices.numpy().astype(np.float64)[test_ids],
                                test_faces, hold_gravity)
                            with torch.no_grad():
                                sdf_min = float(cloud_sdf()(cand.vertices[None].float()).min())
                            cand.sunk = -sdf_min > cfg.hold_max_depth_m
                        old = best.get(k)
                        if cand is not None and (old is None or _hold_key(cand) < _hold_key(old)):
                            best[k] = cand
                        held = best.get(k)
                        if held is None or (hold and held.hold_cm is not None
                                            and (held.hold_cm > cfg.hold_max_cm or held.sunk)):
                            retry.append(k)
                    if world is not None:
                        _add(timings, "hold", time.perf_counter() - t)
                    pending = retry
            finally:
                if world is not None:
                    world.close()
        timings["attempts"] = float(sum(tries.values()))
        failed = num_grasps - len(best)

        grasps: list[Grasp] = []
        chosen = [best[k] for k in sorted(best)]
        unrefined = np.zeros((0, self.hand.num_vertices, 3))
        unrefined_joints = np.zeros((0, 21, 3))
        if chosen:
            unrefined = np.stack([c.fit_vertices.numpy() for c in chosen]).astype(np.float64) + centre
            unrefined_joints = (np.stack([c.fit_joints.numpy() for c in chosen]).astype(np.float64)
                                + centre)
            t = time.perf_counter()
            solid = None
            if self.config.metrics:
                if object_mesh is not None:
                    obj_v = np.asarray(object_mesh[0], np.float64) - centre
                    obj_f = np.asarray(object_mesh[1], np.int64)
                else:
                    obj_v, obj_f = cloud_sdf().surface_mesh()
                if len(obj_f):
                    solid = Solid(obj_v, obj_f)  # one AABB tree for every grasp's metrics
            for k, c in zip(sorted(best), chosen, strict=True):
                hand_v = c.vertices.numpy().astype(np.float64)
                metrics = before = None
                if solid is not None:
                    metrics = grasp_metrics(hand_v, self.hand.faces, self.hand.vertex_parts,
                                            obj_v, obj_f, object_solid=solid)
                    if not refine:
                        before = metrics
                    elif self.config.metrics_before_refine:
                        before = grasp_metrics(c.fit_vertices.numpy(), self.hand.faces,
                                               self.hand.vertex_parts, obj_v, obj_f,
                                               object_solid=solid)
                grasp = self._to_caller(c.decoded, c.params, hand_v, c.joints.numpy(),
                                        c.fit_error, centre, metrics, before)
                grasp.hold_cm = c.hold_cm
                grasp.attempts = tries[k]
                grasps.append(grasp)
            timings["metrics"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t0
        info = self.info
        result = GenerationResult(grasps=grasps, timings=timings,
                                  model={"name": str(info["name"]), "version": str(info["version"]),
                                         "task": "grasp_synthesis",
                                         "hand_model": self.hand.name},
                                  object_centre=centre, failed=failed)
        return RunOutput(result, unrefined, unrefined_joints)

    def _decode_fit_refine(self, latents: torch.Tensor, seeds: list[int],
                           bounds: tuple[NDArray, NDArray], refine: bool,
                           cloud_sdf: Any, timings: dict[str, float]
                           ) -> list[_Candidate | None]:
        """Stages 2-4 for a batch of latents (one per seed); None where no hand surface
        was decoded. Adds each stage's seconds to ``timings``."""
        t = time.perf_counter()
        out: list[_Candidate | None] = [None] * len(seeds)
        decoded: list[_Decoded] = []
        index: list[int] = []
        queries = 0
        for j, s in enumerate(seeds):
            # Hand-frame fields: mesh only the box the frame puts the hand in.
            d = self.decode_grasp(latents[j], hand_frame_bounds(self.net, latents[j], bounds), s)
            queries += d.num_queries + d.part_queries
            if len(d.vertices_m) < MIN_HAND_VERTICES or len(np.unique(d.parts)) < 1:
                continue
            decoded.append(d)
            index.append(j)
        _add(timings, "decode_mesh", time.perf_counter() - t)
        _add(timings, "num_queries", float(queries))
        if not decoded:
            return out
        t = time.perf_counter()
        # One batched fit for every grasp (the step cost is mostly per-op overhead, so
        # 4 grasps cost ~1.5x one), each grasp with its own seed for its point subset
        # and initialisations. Alone, a grasp starts from the same state; the batch
        # pads the per-part targets to the widest grasp, which changes float rounding
        # only (measured: fitted vertices within 1 mm of the grasp fitted alone).
        # Hand-frame fields know the wrist frame: start there, with fewer restarts.
        framed = all(d.frame is not None for d in decoded)
        # The field's joint head places the fingers the mesh alone leaves loose (see
        # ``GeneratorConfig.joint_head``).
        keypoints = (np.stack([d.joints for d in decoded])  # type: ignore[misc]
                     if all(d.joints is not None for d in decoded) else None)
        loop_threads = (self.config.loop_threads
                        if len(decoded) <= self.config.loop_threads_batch else None)
        with torch_threads(loop_threads):
            fits = fit_hand(self.hand, [d.vertices_m for d in decoded], [d.parts for d in decoded],
                            self.config.frame_fit if framed else self.config.fit,
                            seed=[d.seed for d in decoded],
                            frames=[d.frame for d in decoded] if framed else None,
                            keypoints=keypoints)
        _add(timings, "fit", time.perf_counter() - t)
        params, vertices, joints = fits.params, fits.vertices, fits.joints
        if refine:
            t = time.perf_counter()
            sdf = cloud_sdf()  # its normals query the network: the caller's threads
            with torch_threads(loop_threads):
                params = refine_hands(self.hand, fits.params, sdf, self.config.refine)[0]
            with torch.no_grad():
                hand_out = self.hand(params.global_orient, params.hand_pose, params.betas,
                                     params.transl)
            vertices, joints = hand_out.vertices, hand_out.joints
            _add(timings, "refine", time.perf_counter() - t)
        for n, j in enumerate(index):
            out[j] = _Candidate(decoded[n], params.select(torch.tensor([n])),
                                float(fits.fit_error_m[n]), fits.vertices[n].detach(),
                                fits.joints[n].detach(), vertices[n].detach(),
                                joints[n].detach())
        return out

    def _hold_score(self, world: Any, hand_v: NDArray[np.float64], faces: NDArray,
                    gravity: NDArray[np.float64]) -> float:
        """Mean simulated displacement (cm) of the object against the hand as placed and
        shifted by ``hold_shift_m`` along ± the horizontal axes (``hold_shifts``)."""
        cfg = self.config
        base = float(world.displacement(hand_v, faces).displacement_cm)
        if not cfg.hold_shifts or base > 4.0 * cfg.hold_max_cm:
            return base
        g = gravity / np.linalg.norm(gravity)
        helper = np.eye(3)[int(np.argmin(np.abs(g)))]
        h1 = np.cross(g, helper)
        h1 /= np.linalg.norm(h1)
        h2 = np.cross(g, h1)
        axes = [h1, h2][: int(cfg.hold_shifts) // 2]
        shifted = [float(world.displacement(hand_v + sign * cfg.hold_shift_m * h,
                                            faces).displacement_cm)
                   for h in axes for sign in (1.0, -1.0)]
        return float(np.mean([base, *shifted]))

    def _hold_world(self, cloud_sdf: CloudSDF, cache_dir: str, gravity: NDArray[np.float64],
                    timings: dict[str, float], hold_test: bool = True) -> Any:
        """The hold test's pybullet world: the cloud's reconstructed surface, decomposed
        into ``cache_dir`` (the call's own temporary directory); None without a surface.
        ``hold_test``: whether the hold test will use it (``hold_decomposition="auto"``
        decomposes with V-HACD then, else with :func:`cluster_hulls`)."""
        from model.metrics.simulation import ObjectSimulation, VhacdParams, cluster_hulls

        t = time.perf_counter()
        verts, faces = cloud_sdf.surface_mesh()
        world = None
        if len(faces):
            verts = verts.astype(np.float64)
            parts = None
            method = self.config.hold_decomposition
            if method == "clusters" or (method == "auto" and not hold_test):
                parts = cluster_hulls(verts, faces, cloud_sdf.inside_points(),
                                      cloud_sdf.grid.spacing,
                                      max_hulls=int(self.config.hold_max_hulls))
            world = ObjectSimulation(
                verts, faces, gravity=tuple(float(g) for g in gravity), cache_dir=cache_dir,
                vhacd_params=VhacdParams(resolution=int(self.config.hold_vhacd_resolution)),
                convex_parts=parts)
        _add(timings, "hold", time.perf_counter() - t)
        return world

    def _to_caller(self, d: _Decoded, params: Any, hand_v: NDArray, joints: NDArray,
                   fit_error: float, centre: NDArray, metrics: Any, before: Any) -> Grasp:
        # Only the translation changes between the object-centric and the caller's frame.
        hp = HandParams.from_tensors(params)
        hp.transl = hp.transl + centre
        hand = FittedHand(params=hp, vertices=hand_v + centre, faces=np.asarray(self.hand.faces),
                          joints=joints.astype(np.float64) + centre, fit_error_m=fit_error)
        return Grasp(seed=d.seed, gf_hand_vertices=d.vertices_m.astype(np.float64) + centre,
                     gf_hand_faces=d.faces, gf_hand_parts=d.parts, hand=hand, metrics=metrics,
                     metrics_before_refine=before)


def _add(timings: dict[str, float], key: str, value: float) -> None:
    timings[key] = timings.get(key, 0.0) + value


def _attempt_position(count: int, seed: int, attempt: int) -> int:
    """Position in a ``count``-long candidate list of the seed's hold-test attempt: the
    seed's :func:`_spread_pick`, then ``attempt`` quarters of the list on (another source
    grasp rather than a neighbouring axis flip of the same one)."""
    return (_spread_pick(count, seed) + int(attempt) * max(1, count // 4)) % max(count, 1)


_FLIPS = len(AXIS_FLIPS)
"""Candidates per bank grasp in ``_bank_candidates``: row // 4 is the stored grasp a
candidate comes from."""


def _untaken_position(eligible: NDArray[np.int64], pos: int, taken: set[int]) -> int:
    """The first position from ``pos`` on (cyclic) whose candidate's source grasp
    (row // ``_FLIPS``) is not in ``taken``; ``pos`` itself when every source is taken."""
    m = len(eligible)
    for j in range(m):
        q = (pos + j) % m
        if int(eligible[q]) // _FLIPS not in taken:
            return q
    return pos


def _placed_sdf(hands_m: NDArray[np.float64], object_sdf: CloudSDF
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The object's cloud SDF (C, V) metres at hands (C, V, 3) metres and its unit
    gradient there (C, V, 3): the outward normal of the nearest surface."""
    x = torch.as_tensor(hands_m, dtype=torch.float32).requires_grad_(True)
    with torch.enable_grad():
        sdf = object_sdf(x)
        (grad,) = torch.autograd.grad(sdf.sum(), x)
    normal = torch.nn.functional.normalize(grad.double(), dim=-1).numpy()
    return sdf.detach().double().numpy(), normal


def _support_counts(sdf: NDArray[np.float64], normal: NDArray[np.float64],
                    gravity: NDArray[np.float64], reach_m: float, cos_min: float
                    ) -> NDArray[np.int64]:
    """Per hand, from :func:`_placed_sdf`'s (C, V) SDF and (C, V, 3) normals: vertices
    within ``reach_m`` of the surface where the outward normal points along gravity by
    more than ``cos_min``: contacts under the object, which bear its weight. (C,) int."""
    g = gravity / max(float(np.linalg.norm(gravity)), 1e-12)
    return ((sdf <= reach_m) & (normal @ g > cos_min)).sum(axis=1)


def _hold_key(cand: _Candidate) -> tuple[bool, float]:
    """Order of attempts: not sunk into the cloud first, then smaller hold-test
    displacement (untested: +inf)."""
    return cand.sunk, (np.inf if cand.hold_cm is None else cand.hold_cm)


def _spread_pick(count: int, seed: int) -> int:
    """Index in ``range(count)`` for ``seed``: ``seed * 7919 mod count``. 7919 is prime, so
    (for ``count`` < 7919) any ``count`` consecutive seeds give ``count`` distinct indices,
    spread over the range rather than adjacent."""
    return int((int(seed) * 7919) % max(int(count), 1))


def default_checkpoint() -> Path:
    """The bundled checkpoint (``model/checkpoints/gf-grasp-v1.safetensors``).

    Raises
    ------
    FileNotFoundError
        When it is not bundled yet (pass a checkpoint path instead).
    """
    path = Path(__file__).resolve().parents[1] / "checkpoints" / "gf-grasp-v1.safetensors"
    if not path.is_file():
        raise FileNotFoundError(f"no bundled checkpoint at {path}; pass --checkpoint")
    return path
