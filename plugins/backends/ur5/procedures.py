"""Guided procedures on the cell: the target shape of Sec. 5.3 and DAE dataset collection.

Both work with any backend offering ``r``/``move_to``/``apply``/``sample_r`` and image
observations (the ``ur5`` backend, real or simulated); every motion goes through the
backend's safety layer.

* :func:`record_target`: from the start pose, move to ``r_target`` (a non-straight shape),
  take the frame, extract c* with the centerline extractor, move back to the start. The
  caller then encodes s* = f(c*) and servos.
* :func:`collect_dataset`: random motions inside the safety box (targets from
  ``backend.sample_r``, reached in control periods at the speed limits); every frame and
  pose saved; centerlines extracted with ``extractor`` (frames where it fails are counted
  and skipped). With ``out_dir`` it writes ``frames/*.png`` and the dataset in the
  ``generate`` format (``dataset.npz`` / ``dataset.json``, C in *pixels*), usable as
  ``task.fit.dataset`` for ``train_features``.
* :func:`replay`: iterate a recording folder as (entry, frame, centerline) for offline runs
  of other extractors.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.interfaces import Observation, ObservationError
from rodexp.loop import random_target_motion

__all__ = ["TargetRecord", "record_target", "collect_dataset", "replay"]


@dataclass
class TargetRecord:
    r_start: np.ndarray
    r_target: np.ndarray  # the pose actually reached (measured)
    image: np.ndarray
    centerline: np.ndarray  # c* (N, 2) pixels, from the extractor
    reached: bool
    obs_target: Observation
    obs_start: Observation  # the observation after returning to the start
    info: dict[str, Any] = field(default_factory=dict)


def record_target(backend: Any, r_target: Any, extractor: Any,
                  return_to_start: bool = True) -> TargetRecord:
    """Sec. 5.3: move to ``r_target``, record the frame and c* = extractor(frame), move back.

    The return to the start is attempted even when extraction fails (the ObservationError is
    re-raised afterwards). Returns a :class:`TargetRecord`.
    """
    r_start = np.asarray(backend.r, dtype=float).copy()
    obs_t = backend.move_to(np.asarray(r_target, dtype=float))
    try:
        if obs_t.image is None:
            raise ObservationError("record_target: the backend returned no image")
        c_star = np.asarray(extractor.extract(obs_t.image), dtype=float)
    finally:
        obs_s = backend.move_to(r_start) if return_to_start else obs_t
    return TargetRecord(
        r_start=r_start, r_target=np.asarray(obs_t.r, dtype=float), image=obs_t.image,
        centerline=c_star, reached=bool(obs_t.info.get("reached", True)), obs_target=obs_t,
        obs_start=obs_s,
        info={k: obs_t.info[k] for k in ("centerline_px_true",) if k in obs_t.info},
    )


def collect_dataset(backend: Any, n: int, rng: np.random.Generator, extractor: Any = None,
                    out_dir: str | Path | None = None, max_step_m: float | None = None,
                    max_step_rad: float | None = None) -> dict[str, Any]:
    """``n`` frames along random motions inside the safety box (see the module docstring).

    Steps are at most ``max_step_m`` / ``max_step_rad`` per control period (default: the
    backend's speed limits x period). Returns a dict with ``C`` (M, N, 2) pixel centerlines
    (M <= n: frames the extractor could not use are skipped; None without an extractor),
    ``R`` (n, 6), ``images`` (list, only without ``out_dir``), ``frame_files``, ``n_failed``,
    ``paths`` (the dataset files written).
    """
    import cv2

    obs = backend.reset()
    is_ang = np.asarray(backend.dof_is_angular, dtype=bool)
    lim = getattr(backend, "limits", None)
    default = (np.asarray(lim.max_speed) * lim.period_s) if lim is not None else \
        np.where(is_ang, 0.1, 0.01)
    step = default.copy()
    if max_step_m is not None:
        step[~is_ang] = max_step_m
    if max_step_rad is not None:
        step[is_ang] = max_step_rad
    out = Path(out_dir) if out_dir else None
    if out is not None:
        (out / "frames").mkdir(parents=True, exist_ok=True)
    C, R, RC, files, images = [], [], [], [], []
    n_failed = 0
    motion = random_target_motion(backend, obs, rng, step)
    for obs in islice(motion, n):
        R.append(np.asarray(obs.r, dtype=float))
        if out is not None:
            name = f"frames/{len(R) - 1:06d}.png"
            cv2.imwrite(str(out / name), obs.image)
            files.append(name)
        else:
            images.append(obs.image)
        if extractor is not None:
            try:
                C.append(np.asarray(extractor.extract(obs.image), dtype=float))
                RC.append(R[-1])
            except ObservationError:
                n_failed += 1
    result: dict[str, Any] = {
        "C": np.array(C) if extractor is not None else None,
        "R": np.array(R),
        "R_C": np.array(RC) if extractor is not None else None,
        "images": images,
        "frame_files": files,
        "n_failed": n_failed,
        "paths": [],
    }
    if out is not None:
        np.savetxt(out / "poses.csv", result["R"], delimiter=",",
                   header=",".join(backend.dof_names), comments="")
        if extractor is not None and len(C):
            from rodexp.data import save_dataset

            meta = {"source": "ur5.collect_dataset", "centerline_units": "px",
                    "dof_names": list(backend.dof_names), "n_failed": n_failed,
                    "cell": getattr(getattr(backend, "cfg", None), "cell", None)}
            result["paths"] = [str(p) for p in save_dataset(out / "dataset", result["C"],
                                                            result["R_C"], meta=meta)]
    return result


def replay(record_dir: str | Path, extractor: Any = None
           ) -> Iterator[tuple[dict[str, Any], np.ndarray | None, np.ndarray | None]]:
    """Yield ``(entry, frame, centerline)`` for every recorded observation; ``centerline``
    is ``extractor.extract(frame)`` (None without an extractor or when it fails)."""
    from .recording import ReplayLog

    log = ReplayLog(record_dir)
    try:
        for entry, frame in log:
            c = None
            if extractor is not None and frame is not None:
                try:
                    c = np.asarray(extractor.extract(frame), dtype=float)
                except ObservationError:
                    c = None
            yield entry, frame, c
    finally:
        log.close()
