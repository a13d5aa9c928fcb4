"""A run's params: the resolved config flattened to dotted keys, within MLflow's limits."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

MAX_PARAM_VALUE = 6000  # MLflow's limit on a param value's length (characters)
MAX_PARAM_KEY = 250


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings/lists to dotted keys: {"a": {"b": 1}} -> {"a.b": 1}."""
    out: dict[str, Any] = {}
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, Mapping) and v:
                out.update(flatten(v, key))
            else:
                out[key] = v
    else:
        out[prefix] = obj
    return out


def params_from_config(cfg: Any) -> dict[str, str]:
    """Resolved config -> MLflow params (dotted keys, values within MLflow's limits)."""
    from omegaconf import DictConfig, OmegaConf

    container = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    params = {}
    for key, value in flatten(container).items():
        text = json.dumps(value) if isinstance(value, (list, dict)) else str(value)
        if len(text) > MAX_PARAM_VALUE:
            text = text[: MAX_PARAM_VALUE - 20] + "...[truncated]"
        params[key[:MAX_PARAM_KEY]] = text
    return params


