"""Why a target was not reached: one reason per target, from the servo's own record.

Reasons (``REASONS``), decided in this order:

* ``converged``: the RMS point error reached the tolerance;
* ``infeasible``, ``solver_error``, ``bad_observation``, ``diverged``: the run ended early
  (the backend refused a command, the rod solve failed, too many bad frames in a row, or
  the estimator had to be reset more than ``max_estimator_resets`` times);
* ``branch`` (only where the true target pose is known, i.e. in simulation): the final pose
  is within ``branch_steps`` maximal steps of the pose that made the target (every DOF),
  yet the shape differs: the rod sits on another equilibrium branch;
* ``limit_bound``: a workspace, angle or stretch limit bound the command in at least
  ``limit_fraction`` of the last ``window`` steps;
* ``stalled``: the command has gone to (almost) nothing, the median of
  max_i |u_i| / max_step_i over the last ``window`` steps below ``stall_u_rel``, with the
  error above tolerance and no limit active: a local minimum of ||s(r) - s*||;
* ``out_of_steps``: still moving when the step budget ran out.

The target pose is diagnosis only: the controller and the planner never see it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

REASONS = ("converged", "stalled", "limit_bound", "branch", "diverged", "infeasible",
           "solver_error", "bad_observation", "out_of_steps")
EARLY_END = ("infeasible", "solver_error", "bad_observation", "diverged")


@dataclass
class DiagnosisConfig:
    """Thresholds of :func:`failure_reason` (see the module docstring)."""

    window: int = 10
    stall_u_rel: float = 0.05
    limit_fraction: float = 0.3
    branch_steps: float = 1.0


def failure_reason(result, pose_error_steps: float | None = None,
                   cfg: DiagnosisConfig | None = None) -> str:
    """The reason of one servo result (a :class:`rodexp.loop.ServoResult`).

    pose_error_steps: max_i |r_i - r*_i| / max_step_i at the end, where the true target
    pose r* is known (simulation), else None (no ``branch`` reason).
    """
    cfg = cfg or DiagnosisConfig()
    if result.converged:
        return "converged"
    if result.reason in EARLY_END:
        return result.reason
    if pose_error_steps is not None and pose_error_steps <= cfg.branch_steps:
        return "branch"
    h = result.history
    tail = slice(-cfg.window, None)
    limit = np.asarray(h.get("limit", []), dtype=float)[tail]
    if limit.size and float(limit.mean()) >= cfg.limit_fraction:
        return "limit_bound"
    u_rel = np.asarray(h.get("u_rel", []), dtype=float)[tail]
    if u_rel.size and float(np.median(u_rel)) < cfg.stall_u_rel:
        return "stalled"
    return "out_of_steps"


def difficulty_bin(initial_error_rel: float, edges: list[float] | tuple[float, ...]) -> str:
    """The label of the difficulty bin of a target by its initial RMS error / rod length:
    ``edges`` [a, b, ...] give bins ``<= a``, ``a-b``, ..., ``> last``."""
    edges = list(edges)
    for i, edge in enumerate(edges):
        if initial_error_rel <= edge:
            return f"<= {edge:g} L" if i == 0 else f"{edges[i - 1]:g}-{edge:g} L"
    return f"> {edges[-1]:g} L"


def difficulty_labels(edges: list[float] | tuple[float, ...]) -> list[str]:
    """All bin labels of ``edges``, easiest first."""
    edges = list(edges)
    labels = [f"<= {edges[0]:g} L"]
    labels += [f"{a:g}-{b:g} L" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return labels + [f"> {edges[-1]:g} L"]
