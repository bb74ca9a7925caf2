"""The sim's ground classes, told apart by their true (μ, ν).

Each class of ground in the sim has one true traction (sim/src/surface.rs,
``SurfaceClass::traction``), so a true (μ, ν) names its class: short grass (0.95, 0.90), tall
grass (0.75, 0.65), mud (0.30, 0.40), gravel (0.85, 0.75) and concrete (1.0, 1.0). A value within
``TOLERANCE`` of no class (a boundary between two, sampled bilinearly) is "boundary". Trunks
and walls (0, 0) are never under the robot, so they have no class here.
"""

from __future__ import annotations

import numpy as np

# The sim's true traction per ground class (sim/src/surface.rs, `SurfaceClass::traction`).
CLASSES = {"short grass": (0.95, 0.90), "tall grass": (0.75, 0.65), "mud": (0.30, 0.40), "gravel": (0.85, 0.75), "concrete": (1.0, 1.0)}
TOLERANCE = 0.02


def classify(trav: np.ndarray) -> np.ndarray:
    """(N, 2) true (μ, ν) → (N,) class names, "boundary" where no class is within tolerance."""
    names = np.full(len(trav), "boundary", dtype=object)
    for name, pair in CLASSES.items():
        names[np.abs(trav - np.array(pair)).max(axis=1) < TOLERANCE] = name
    return names
