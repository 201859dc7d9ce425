"""Parametric hand models (MANO parameterisation) on one LBS layer.

``load_hand_model()`` gives the bundled open right hand; ``load_hand_model(path)``
loads a MANO-format ``.pkl`` (restricted unpickler, no chumpy) or a project
``.npz``. See :mod:`model.hand.model` for parameters and outputs.
"""

from model.hand.model import (
    KEYPOINT_NAMES,
    PART_NAMES,
    HandModel,
    HandOutput,
    load_hand_arrays,
    load_hand_model,
)

__all__ = ["KEYPOINT_NAMES", "PART_NAMES", "HandModel", "HandOutput", "load_hand_arrays",
           "load_hand_model"]
