"""What a task sees: :class:`RunContext` (config, run folder, plugin creation, logging)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rodexp.tracking.run import Tracker
from rodexp.tracking.store import output_root


class RunContext:
    """What a task sees: the config, its run folder, plugin creation, and logging.

    Attributes: ``cfg`` (the resolved config), ``run_dir``, ``output_root``, ``cache_dir``,
    ``seed``, ``run_id``, ``tracker``, ``overrides`` (the command line's overrides of this
    job, e.g. ``["features=pca", "features.p=2"]``).

    The ``log_*`` and ``set_tag`` methods are the tracker's (``ctx.tracker.log_metrics`` is
    the same call); they stay on the context because every task logs through ``ctx``.
    """

    def __init__(self, cfg: Any, run_dir: Path, tracker: Tracker,
                 overrides: list[str] | None = None) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.output_root = output_root(cfg)
        # paths.cache_dir (conf/paths/default.yaml: <output_root>/cache unless set)
        paths = cfg.get("paths") or {}
        self.cache_dir = Path(str(paths.get("cache_dir") or self.output_root / "cache"))
        self.cache_dir = self.cache_dir.expanduser().resolve()
        self.seed = int(cfg.get("seed", 0) or 0)
        self.tracker = tracker
        self.overrides = list(overrides or [])

    @property
    def run_id(self) -> str | None:
        """The MLflow run's id (the tracker's: it may wait for the run to be created)."""
        return self.tracker.run_id

    def create(self, kind: str, **overrides: Any) -> Any:
        """Instantiate the plugin selected in config group ``kind``."""
        from rodexp import registry

        node = self.cfg.get(kind)
        if node is None:
            raise registry.PluginConfigError(
                f"this run's config selects no {kind} plugin; choose one with {kind}=NAME "
                f"(registered: {', '.join(registry.available(kind))})"
            )
        return registry.create_from_config(kind, node, **overrides)

    def log_metric(self, key: str, value: Any, step: int | None = None) -> None:
        self.tracker.log_metric(key, value, step)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None) -> None:
        self.tracker.log_metrics(metrics, step)

    def log_params(self, params: Mapping[str, Any]) -> None:
        self.tracker.log_params(params)

    def log_artifact(self, local_path: str | Path, artifact_path: str | None = None) -> None:
        self.tracker.log_artifact(local_path, artifact_path)

    def log_dict(self, obj: Any, filename: str) -> Path:
        return self.tracker.log_dict(obj, filename)

    def log_text(self, text: str, filename: str) -> Path:
        return self.tracker.log_text(text, filename)

    def log_figure(self, fig: Any, filename: str) -> Path:
        return self.tracker.log_figure(fig, filename)

    def set_tag(self, key: str, value: Any) -> None:
        self.tracker.set_tag(key, value)


