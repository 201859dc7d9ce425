"""Inference pipeline: field -> mesh -> hand fit -> refinement.

- :mod:`model.pipeline.field`: evaluating one latent's field (chunks, bf16), meshing box.
- :mod:`model.pipeline.fitting`: per-part Chamfer fit of the hand model.
- :mod:`model.pipeline.refine`: contact/penetration refinement against the object.
- :mod:`model.pipeline.generator`: :class:`Generator` (grasp synthesis end to end).
- :mod:`model.pipeline.evaluation`: grasp metrics, the Table-1 evaluation, the benchmark.
- :mod:`model.pipeline.energy`: the shared differentiable energy terms and optimiser.
- :mod:`model.pipeline.results`: result types shared with the service.

Submodules are imported lazily by their users (``from model.pipeline.generator import
Generator``) so that importing the package stays cheap.
"""
