"""The run's ``seed``: one number that shifts every seed of a run's random parts.

``seed=k`` adds k to each of the seeds in :data:`SEEDED` that the run's config has: the
random motion the features are fitted on (``task.fit.seed``), the features' own seed (the
DAE's initial weights, ``features.seed``), the mixed exploratory moves of J_0
(``task.servo.jacobian_init.seed`` in ``deform``, ``task.jacobian_init.seed`` in
``validate_jacobian``), the sim camera's noise (``backend.camera.seed``) and the
simulated UR5 cell's arm noise (``backend.sim.seed``). ``seed=0`` (the default) changes
nothing. The shift is made on the config before the run starts, so MLflow's params are the
seeds that ran. The targets do not move with it (``task.target_seed``): every seed of a
sweep servoes to the same targets, and a sweep over ``seed`` measures how much the result
depends on the random parts alone. Tasks that make data (``generate``, ``train_features``)
also take the run's seed where their own ``seed`` is not set.
"""

from __future__ import annotations

from typing import Any

SEEDED = ("task.fit.seed", "task.servo.jacobian_init.seed", "task.jacobian_init.seed",
          "features.seed", "backend.camera.seed", "backend.sim.seed")


def apply_run_seed(cfg: Any) -> dict[str, int]:
    """Shift the seeds of ``cfg`` (a DictConfig, changed in place) by ``cfg.seed``; returns
    the shifted keys with their new values."""
    from omegaconf import OmegaConf

    try:
        shift = int(cfg.get("seed", 0) or 0)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"seed must be an integer, got {cfg.get('seed')!r}") from exc
    out: dict[str, int] = {}
    if shift == 0:
        return out
    for key in SEEDED:
        value = OmegaConf.select(cfg, key, default=None)
        if isinstance(value, int) and not isinstance(value, bool):
            OmegaConf.update(cfg, key, value + shift, merge=False)
            out[key] = value + shift
    return out
