"""The models a service process serves: every checkpoint of the model directory, loaded once.

A *generator* is anything with ``generate(object_points, num_grasps, seed, refine,
object_mesh)`` and an
``info`` dict (the interface of :class:`model.pipeline.generator.Generator`); an image
checkpoint (``model.type: gf_image``) loads as a
:class:`model.pipeline.reconstruct.Reconstructor` instead (``reconstruct(image, ...)``,
``info["task"] == "hand_object_reconstruction"``), served by ``POST /reconstruct``. The app factory
takes a ``generator_factory(path, hand_model_path, threads)``; production uses
``Generator.from_checkpoint``. Nothing here invents a model: no checkpoint, no readiness.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from model.pipeline.results import GenerationResult

log = logging.getLogger("service.registry")


class GraspGenerator(Protocol):
    """What the service needs from a loaded grasp-synthesis checkpoint."""

    @property
    def info(self) -> dict[str, Any]: ...

    def generate(self, object_points: np.ndarray, num_grasps: int, seed: int,
                 refine: bool = True,
                 object_mesh: tuple[np.ndarray, np.ndarray] | None = None,
                 hold_test: bool | None = None,
                 gravity: tuple[float, float, float] | None = None) -> GenerationResult:
        ...


GeneratorFactory = Callable[[Path, Path | None, int], GraspGenerator]


def default_generator_factory(path: Path, hand_model_path: Path | None,
                              threads: int) -> GraspGenerator:
    """``model.pipeline.generator.Generator.from_checkpoint`` (imported when first used).

    ``hand_model_path`` (``GF_HAND_MODEL``) replaces the bundled open hand; ``threads`` is
    unused here because every worker thread sets its own torch thread count.
    """
    from model.checkpoint import read_metadata
    from model.hand import load_hand_model
    from model.pipeline.generator import Generator, GeneratorConfig
    from model.pipeline.reconstruct import is_image_checkpoint

    hand = load_hand_model(hand_model_path) if hand_model_path is not None else None
    if is_image_checkpoint(read_metadata(path)):
        from model.pipeline.reconstruct import Reconstructor

        return Reconstructor.from_checkpoint(path, hand=hand)  # type: ignore[return-value]
    # The pre-refinement metrics double the metrics' cost of a request; the service reports
    # the metrics of the hand it returns (``graspfield eval`` measures before and after).
    # The hold test is on (a request can turn it off: ``hold_test``).
    return Generator.from_checkpoint(path, hand=hand,
                                     config=GeneratorConfig(metrics_before_refine=False,
                                                            hold_test=True))


@dataclass
class LoadedModel:
    """One served checkpoint."""

    name: str
    checkpoint: Path
    generator: GraspGenerator
    info: dict[str, Any]


@dataclass
class ModelRegistry:
    """Loaded models by name, plus why anything failed to load.

    Attributes
    ----------
    models : name -> LoadedModel, in checkpoint-file order; the first is the default
    errors : one line per checkpoint (or directory) that could not be served
    """

    model_dir: Path
    models: dict[str, LoadedModel] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    loaded: bool = False

    @property
    def default(self) -> LoadedModel | None:
        return next(iter(self.models.values()), None)

    def load(self, factory: GeneratorFactory, hand_model_path: Path | None,
             threads: int) -> None:
        """Load every ``*.safetensors`` of ``model_dir`` (blocking; run off the event loop)."""
        self.models.clear()
        self.errors.clear()
        if not self.model_dir.is_dir():
            self.errors.append(f"model directory {self.model_dir} does not exist")
        else:
            paths = sorted(self.model_dir.glob("*.safetensors"))
            if not paths:
                self.errors.append(f"no checkpoint (*.safetensors) in {self.model_dir}")
            for path in paths:
                self._load_one(path, factory, hand_model_path, threads)
        self.loaded = True

    def warm_up(self, runs: int) -> float:
        """Run ``runs`` one-grasp generations per grasp model on a synthetic box cloud.

        Blocking; run it on the worker thread that will serve. Measured on the 2-core
        machine: the first requests of a fresh process took 3.5 and 2.9 s, the third and
        later 2.0-1.9 s (fit 1.9 -> 0.6 s) for the same body. Only the project's
        :class:`model.pipeline.generator.Generator` is warmed (not test doubles).
        Returns the seconds spent.
        """
        import time

        from model.pipeline.generator import Generator

        start = time.perf_counter()
        rng = np.random.default_rng(0)
        cloud = rng.uniform(-0.04, 0.04, (2000, 3))  # an 8 cm box's surface
        axis = rng.integers(0, 3, len(cloud))
        cloud[np.arange(len(cloud)), axis] = rng.choice([-0.04, 0.04], len(cloud))
        for loaded in self.models.values():
            if isinstance(loaded.generator, Generator):
                for k in range(max(0, int(runs))):
                    # No hold test: it warms no kernels, and its V-HACD would add seconds.
                    loaded.generator.generate(cloud, num_grasps=1, seed=k, refine=True,
                                              hold_test=False)
        return time.perf_counter() - start

    def _load_one(self, path: Path, factory: GeneratorFactory, hand_model_path: Path | None,
                  threads: int) -> None:
        try:
            generator = factory(path, hand_model_path, threads)
            info = dict(generator.info)
        except Exception as exc:  # a bad checkpoint must not take the others down
            log.exception("cannot load checkpoint %s", path)
            self.errors.append(f"{path.name}: {type(exc).__name__}: {exc}")
            return
        name = str(info.get("name") or path.stem)
        if name in self.models:
            self.errors.append(f"{path.name}: model name '{name}' already used by "
                               f"{self.models[name].checkpoint.name}")
            return
        self.models[name] = LoadedModel(name=name, checkpoint=path, generator=generator,
                                        info=info)
        log.info("loaded model %s from %s", name, path)

    def not_ready_reasons(self) -> list[str]:
        """Empty when every checkpoint found is loaded; else why the service is not ready."""
        if not self.loaded:
            return ["models are loading"]
        if self.errors:
            return list(self.errors)
        if not self.models:
            return [f"no model loaded from {self.model_dir}"]
        return []
