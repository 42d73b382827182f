"""The evaluated methods: a next-view rule and a grasp choice each, on the same loop (Sec. V).

Methods, on the same simulator, grounding and grasp generator (``METHODS``):

==================  ===================================  ===========================
name                next view                            grasp choice
==================  ===================================  ===========================
apeg                joint occlusion-semantic (V_os)      the RL policy (argmax)
joint_confidence    joint (V_os)                         most confident candidate
breyer_nbv          occlusion only (V_occ)               most confident candidate
random_nbv          a random candidate view              most confident candidate
fixed_view          stays at the start view              most confident candidate
scan6               6 fixed views fused before a grasp   most confident candidate
==================  ===================================  ===========================

``scan6`` visits ``SCAN_VIEWS`` views spread over the view table (``scan_views``).
"""

from __future__ import annotations

import numpy as np

METHODS = {  # name -> (next-view rule index into loop.NBV_MODES, grasp choice, scan)
    "apeg": (0, "policy", False),
    "joint_confidence": (0, "confidence", False),
    "breyer_nbv": (1, "confidence", False),
    "random_nbv": (2, "confidence", False),
    "fixed_view": (3, "confidence", False),
    "scan6": (3, "confidence", True),
}
SCAN_VIEWS = 6


def scan_views(view_pos: np.ndarray, start: int, count: int = SCAN_VIEWS) -> np.ndarray:
    """``count`` views spread over the view table by farthest-point selection from ``start``."""
    chosen = [start]
    d = np.linalg.norm(view_pos - view_pos[start], axis=1)
    while len(chosen) < min(count, len(view_pos)):
        nxt = int(np.argmax(d))
        chosen.append(nxt)
        d = np.minimum(d, np.linalg.norm(view_pos - view_pos[nxt], axis=1))
    return np.asarray(chosen, np.int32)
