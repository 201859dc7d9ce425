"""Geometry: the project's one place for SDFs, sampling, voxels and transforms.

Modules (import them directly; this package imports nothing heavy):

- :mod:`model.geometry.sdf` -- exact signed distance to triangle meshes
  (:func:`signed_distance`, :func:`closest_surface`, :class:`MeshSDF`) and a
  differentiable torch grid (:class:`SDFGrid`).
- :mod:`model.geometry.sampling` -- surface samples, DeepSDF-style SDF
  queries, random and farthest-point subsampling.
- :mod:`model.geometry.voxels` -- inside tests, solid voxelisation on a world
  lattice, intersection volume.
- :mod:`model.geometry.transforms` -- axis-angle, quaternions, 6D rotations,
  uniform random rotations, OpenCV look-at, rigid transforms (torch/numpy).
- :mod:`model.geometry.units` -- metres <-> cm / mm, cm² and cm³ for metrics.
- :mod:`model.geometry.frames` -- the GF frame (metres × ``GF_SCALE``) and the
  SDF clamp δ.
- :mod:`model.geometry.meshing` -- field -> mesh extraction.
- :mod:`model.geometry.render` -- rendering.

Conventions: metres; SDF negative inside; every stochastic function takes a
``seed``.
"""
