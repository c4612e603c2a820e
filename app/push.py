"""The push spring's one piece of reasoning: how much of a push the arm cannot follow.

A force f at the end effector reaches the joints as τ = J_posᵀ f. Writing J_pos = U Σ Vᵀ,
the part of f along a left-singular direction u_i with σ_i ≈ 0 gives no torque at all: at
the iiwa's stretched home pose (rank 1) only a push along x does anything. The dashboard
uses this to say so instead of silently doing nothing (issue 12, item 5).
"""

from __future__ import annotations

import numpy as np

SINGULAR_REL = 0.02  # σ_i below this fraction of σ_max counts as "cannot move that way"


def unmovable_fraction(J_pos: np.ndarray, force: np.ndarray, rel: float = SINGULAR_REL) -> float:
    """‖P f‖ / ‖f‖ with P the projector on the singular directions of `J_pos` (3×n, m/rad):
    0 when the end effector can move along `force` [N], 1 when it cannot at all. A zero
    force gives 0."""
    f = np.asarray(force, dtype=float).reshape(3)
    magnitude = float(np.linalg.norm(f))
    if magnitude == 0.0:
        return 0.0
    U, sigma, _ = np.linalg.svd(np.asarray(J_pos, dtype=float), full_matrices=True)
    s = np.zeros(3)
    s[: len(sigma)] = sigma
    stuck = U[:, s < rel * max(float(s.max()), 1e-12)]
    return float(np.linalg.norm(stuck.T @ f) / magnitude)
