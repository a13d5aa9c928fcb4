"""Cross-validation of the two rod physics on static shapes (used by ``bench_elastica`` and
the tests).

Each case is a pair of clamped end poses whose static shape is known in closed form
(``analytic.py``): the first clamped-clamped buckling mode at end distance d / L, and the
pure-moment arc that turns by phi. Both backends hold the rod in those poses (layout
``custom``, nothing moves) and report their static centerline; the errors are the largest
point distance to the closed form, in units of L, and for buckling the midpoint deflection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .analytic import arc_end_pose, circular_arc, clamped_buckling

__all__ = ["CASES", "Case", "case_backend_params", "run_case", "stretch_rows"]


@dataclass(frozen=True)
class Case:
    kind: str  # "buckling" (value: d / L) | "arc" (value: phi in rad)
    value: float

    @property
    def label(self) -> str:
        if self.kind == "buckling":
            return f"buckling d/L={self.value:g}"
        return f"arc phi={self.value / math.pi:g} pi"

    def reference(self, length_m: float, n: int) -> np.ndarray:
        if self.kind == "buckling":
            return clamped_buckling(self.value, length_m, n)
        return circular_arc(self.value, length_m, n)

    def end1(self, length_m: float) -> list[float]:
        if self.kind == "buckling":
            return [self.value * length_m, 0.0, 0.0]
        return arc_end_pose(self.value, length_m)


CASES = (Case("buckling", 0.5), Case("buckling", 0.7), Case("buckling", 0.9),
         Case("arc", 0.5 * math.pi), Case("arc", math.pi), Case("arc", 1.5 * math.pi))


def case_backend_params(case: Case, length_m: float = 0.8, n_points: int = 101) -> dict:
    """Backend parameters that hold the rod in ``case``'s end poses (layout custom)."""
    end1 = case.end1(length_m)
    return dict(layout="custom", length_m=length_m, n_points=n_points, end0_dofs=[],
                end1_dofs=["x", "y", "theta"], end0_start=[0.0, 0.0, 0.0], end1_start=end1,
                workspace_m=[-2.0, 2.0, -2.0, 2.0], theta_range_rad=1.0)


def run_case(case: Case, backend: str, length_m: float = 0.8, n_points: int = 101,
             **params: Any) -> dict[str, float]:
    """Static shape of ``backend`` (``"sim"`` or ``"elastica"``, with ``params``) in
    ``case``: ``max_err_rel`` (largest point distance to the closed form / L),
    ``mean_err_rel``, ``midpoint_rel`` (buckling: deflection at s = L/2 / L, else nan),
    ``max_stretch`` (elastica) and the wall time ``solve_s``."""
    import time

    from rodexp import registry

    kw = {**case_backend_params(case, length_m, n_points), **params}
    b = registry.create("backend", backend, **kw)
    t0 = time.perf_counter()
    try:
        c = np.asarray(b.reset().centerline, dtype=float)
        stretch = b.cosserat_.strain_stats()["max_stretch"] if backend == "elastica" else 0.0
    finally:
        solve_s = time.perf_counter() - t0
    ref = case.reference(length_m, n_points)
    d = np.linalg.norm(c - ref, axis=1)
    mid = math.nan
    if case.kind == "buckling":
        mid = float(np.interp(0.5, np.linspace(0, 1, n_points), c[:, 1])) / length_m
    b.close()
    return {"max_err_rel": float(d.max() / length_m), "mean_err_rel": float(d.mean() / length_m),
            "midpoint_rel": mid, "max_stretch": float(stretch), "solve_s": solve_s}


def stretch_rows(case: Case, stretch_ratios=(1e3, 1e4, 1e5, 1e6), shear_ratios=(27 / 84,),
                 length_m: float = 0.8, n_points: int = 101, **params: Any) -> list[dict]:
    """What stretch and shear change: the elastica shape at each (stretch_ratio,
    shear_ratio) against the sim's inextensible one, ``dev_rel`` = largest point distance / L,
    and the largest strains; ``diverged`` says why a rod that did not settle failed."""
    from rodexp import registry
    from rodexp.interfaces import SolverError

    kw = case_backend_params(case, length_m, n_points)
    c_sim = np.asarray(registry.create("backend", "sim", **kw).reset().centerline)
    rows = []
    for S in stretch_ratios:
        for G in shear_ratios:
            b = registry.create("backend", "elastica", **kw, stretch_ratio=S, shear_ratio=G,
                                **params)
            row = {"case": case.label, "stretch_ratio": S, "shear_ratio": G}
            try:
                c = np.asarray(b.reset().centerline)
            except SolverError as exc:  # reported, not hidden: the rod did not settle
                row.update(dev_rel=math.nan, max_stretch=math.nan, max_shear=math.nan,
                           diverged=str(exc).split(":")[0])
            else:
                st = b.cosserat_.strain_stats()
                row.update(dev_rel=float(np.linalg.norm(c - c_sim, axis=1).max() / length_m),
                           max_stretch=st["max_stretch"], max_shear=st["max_shear"],
                           diverged="")
            rows.append(row)
            b.close()
    return rows
