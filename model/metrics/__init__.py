"""Evaluation metrics of the Grasping Field paper, in the paper's units.

Inputs are meshes and points in metres; every output names its unit
(``intersection_volume_cm3``, ``chamfer_distance_cm2``, ...). The same
functions filter the synthetic dataset and score models.

- :mod:`~model.metrics.contact`: contact report per sample, contact ratio (%).
- :mod:`~model.metrics.intersection`: intersection volume (cm³) and depth (cm).
- :mod:`~model.metrics.simulation`: simulation displacement (cm), pybullet.
- :mod:`~model.metrics.reconstruction`: Chamfer (cm²), joint error (cm),
  scale+translation alignment.
- :mod:`~model.metrics.diversity`: k-means entropy and cluster size (HALO).
"""

from model.metrics.contact import PART_NAMES, ContactReport, contact_ratio, contact_report
from model.metrics.diversity import DiversityResult, grasp_diversity
from model.metrics.intersection import intersection_volume_cm3, penetration_depth_cm
from model.metrics.reconstruction import (
    Alignment,
    align_scale_translation,
    chamfer_distance_cm2,
    mean_joint_error_cm,
)
from model.metrics.simulation import (
    ObjectSimulation,
    SimulationResult,
    VhacdParams,
    cluster_hulls,
    convex_decomposition,
    simulation_displacement_cm,
)
from model.metrics.solid import Solid

__all__ = [
    "PART_NAMES",
    "Alignment",
    "ContactReport",
    "DiversityResult",
    "ObjectSimulation",
    "SimulationResult",
    "Solid",
    "VhacdParams",
    "align_scale_translation",
    "chamfer_distance_cm2",
    "cluster_hulls",
    "contact_ratio",
    "contact_report",
    "convex_decomposition",
    "grasp_diversity",
    "intersection_volume_cm3",
    "mean_joint_error_cm",
    "penetration_depth_cm",
    "simulation_displacement_cm",
]
