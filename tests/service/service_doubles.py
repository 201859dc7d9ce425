"""TEST DOUBLE of ``model.pipeline.generator.Generator`` for the service tests.

It is not a grasp model and never pretends to be one: ``info["version"]`` is
``"test-double"``. It does compute real geometry from its input so responses have the
true shapes, frames and units: each "grasp" is the bundled open hand, randomly rotated,
with its palm placed 1 cm outside a random object point (away from the object centre);
per-finger contact is measured against the cloud (5 mm). Penetration and intersection
volume are not measured (0.0).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from model.checkpoint import read_metadata
from model.hand import PART_NAMES, load_hand_model
from model.pipeline.results import FittedHand, GenerationResult, Grasp, GraspMetrics, HandParams
from service.core.config import Settings

_HAND = load_hand_model()
_LOCK = threading.Lock()


class HandPlacingDouble:
    """``Generator``-shaped double (see module docstring).

    Parameters
    ----------
    checkpoint : a ``.safetensors`` file with graspfield metadata (its name and evaluation
        table become ``info``)
    delay_s : sleep inside ``generate`` (concurrency and time-limit tests)
    fail : raise inside ``generate`` (500 tests)
    """

    def __init__(self, checkpoint: Path, hand_model_path: Path | None = None, threads: int = 1,
                 delay_s: float = 0.0, fail: bool = False) -> None:
        meta = read_metadata(checkpoint)
        self.threads = threads
        self.delay_s = delay_s
        self.fail = fail
        self.calls: list[dict[str, Any]] = []
        self._info = {
            "name": meta.get("name", checkpoint.stem), "version": "test-double",
            "task": "grasp_synthesis",
            "hand_model": {"name": _HAND.name, "sha256": _HAND.sha256},
            "config": {"double": True, "threads": threads},
            "evaluation": meta.get("evaluation", {}),
        }

    @property
    def info(self) -> dict[str, Any]:
        return dict(self._info)

    def generate(self, object_points: np.ndarray, num_grasps: int, seed: int,
                 refine: bool = True,
                 object_mesh: tuple[np.ndarray, np.ndarray] | None = None,
                 hold_test: bool | None = None,
                 gravity: tuple[float, float, float] | None = None) -> GenerationResult:
        start = time.perf_counter()
        call: dict[str, Any] = {
            "n": len(object_points), "num_grasps": num_grasps, "seed": seed, "refine": refine,
            "hold_test": hold_test, "gravity": gravity,
            "thread": threading.current_thread().name, "torch_threads": torch.get_num_threads(),
            "points": np.array(object_points), "start": start,
            "object_mesh": object_mesh}
        with _LOCK:
            self.calls.append(call)
        if self.fail:
            raise RuntimeError("double asked to fail")
        if self.delay_s:
            time.sleep(self.delay_s)
        call["end"] = time.perf_counter()
        points = np.asarray(object_points, dtype=np.float64)
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        rng = np.random.default_rng(seed)
        grasp_seeds = rng.integers(0, 2**31, size=num_grasps)
        tree = cKDTree(points)
        grasps = [self._grasp(int(s), points, centre, tree) for s in grasp_seeds]
        total = time.perf_counter() - start
        return GenerationResult(grasps=grasps, timings={"encode": 0.0, "fit": total,
                                                        "total": total},
                                model={"name": self._info["name"], "version": "test-double"},
                                object_centre=centre, failed=0)

    def _grasp(self, seed: int, points: np.ndarray, centre: np.ndarray, tree: cKDTree) -> Grasp:
        rng = np.random.default_rng(seed)
        anchor = points[rng.integers(len(points))]
        outward = anchor - centre
        outward /= max(np.linalg.norm(outward), 1e-9)
        orient = torch.as_tensor(rng.normal(scale=0.6, size=(1, 3)), dtype=torch.float32)
        with torch.no_grad():
            rest = _HAND(global_orient=orient)
        palm = rest.vertices[0].numpy()[_HAND.vertex_parts == 0].mean(axis=0)
        transl = (anchor + 0.01 * outward - palm).astype(np.float32)
        with torch.no_grad():
            out = _HAND(global_orient=orient, transl=torch.as_tensor(transl[None]))
        vertices = out.vertices[0].numpy().astype(np.float64)
        distance, _ = tree.query(vertices)
        per_finger = {name: bool((distance[_HAND.vertex_parts == k] < 0.005).any())
                      for k, name in enumerate(PART_NAMES)}
        metrics = GraspMetrics(in_contact=any(per_finger.values()), per_finger=per_finger,
                               fingers_in_contact=sum(per_finger[n] for n in PART_NAMES[1:]),
                               penetration_depth_cm=0.0, intersection_volume_cm3=0.0)
        gf_vertices = vertices + rng.normal(scale=5e-4, size=vertices.shape)
        hand = FittedHand(
            params=HandParams(global_orient=orient[0].numpy(), hand_pose=np.zeros(45),
                              betas=np.zeros(10), transl=transl),
            vertices=vertices, faces=_HAND.faces, joints=out.joints[0].numpy(),
            fit_error_m=float(np.linalg.norm(gf_vertices - vertices, axis=1).mean()))
        return Grasp(seed=seed, gf_hand_vertices=gf_vertices, gf_hand_faces=_HAND.faces,
                     gf_hand_parts=_HAND.vertex_parts, hand=hand, metrics=metrics,
                     metrics_before_refine=metrics)


def write_checkpoint(path: Path, name: str, evaluation: dict[str, float] | None = None) -> Path:
    """A real (tiny) safetensors file with a graspfield metadata record."""
    import json

    from safetensors.torch import save_file

    meta = {"format_version": 1, "name": name, "config": {"model": {"kind": "double"}},
            "evaluation": evaluation or {"contact_ratio_pct": 50.0}}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({"w": torch.zeros(1)}, str(path), metadata={"graspfield": json.dumps(meta)})
    return path


def box_points(size_m: float = 0.08, n: int = 2000, seed: int = 0) -> np.ndarray:
    """(n, 3) points on the surface of an axis-aligned box of side ``size_m`` (metres),
    centred at (0.1, -0.2, 0.3) so that frame handling is visible."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.5, 0.5, size=(n, 3))
    axis = rng.integers(0, 3, size=n)
    points[np.arange(n), axis] = np.sign(points[np.arange(n), axis]) * 0.5
    return points * size_m + np.array([0.1, -0.2, 0.3])


def make_settings(model_dir: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {"model_dir": model_dir, "workers": 1, "torch_threads": 1,
                              "queue": 8, "max_points": 3000, "timeout_s": 30.0}
    values.update(overrides)
    return Settings(**values)


def double_factory(**kwargs: Any) -> Callable[[Path, Path | None, int], HandPlacingDouble]:
    doubles: list[HandPlacingDouble] = []

    def factory(path: Path, hand: Path | None, threads: int) -> HandPlacingDouble:
        double = HandPlacingDouble(path, hand, threads, **kwargs)
        doubles.append(double)
        return double

    factory.doubles = doubles  # type: ignore[attr-defined]
    return factory
