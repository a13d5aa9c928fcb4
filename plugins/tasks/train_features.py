"""Task ``train_features``: fit a shape-features plugin on a dataset and measure it (Fig. 1, 7).

    rodexp task=train_features features=dae features.p=4
    rodexp task=train_features task.dataset=runs:/<generate run id> features=pca
    rodexp -m +experiment=features_vs_pca          # DAE vs PCA at p = 2, 4, 6

Data (``dataset``): a ``.npz`` written by ``generate``, ``runs:/<run_id>`` or a bare run id of
a ``generate`` run (its dataset artifact is downloaded into ``outputs/cache/mlflow`` and
verified, checksum included), or empty: ``n_samples`` shapes generated in-process with the
run's backend exactly as ``generate`` would (``gen_mode``, ``step_m``, ``step_rad``, seed
``seed`` or the run's seed), cached under ``outputs/cache/datasets/<hash>`` (hash of the
backend config and those settings), so every job of a sweep over features trains on the same
shapes.

Split: ``n_test`` shapes (default 200, the paper's) drawn at random with ``split_seed`` are held
out; the features are fitted on the rest. Note that the shapes come from continuous motions,
so a test shape has close neighbours in the training set (as in the paper's protocol).

Logged metrics, on the test set, in the units of the centerlines (metres for the simulator,
pixels for camera datasets), with c_i the i-th point of a centerline and c_hat_i its
reconstruction decode(encode(c)):

* ``recon_error``: mean over test shapes of the mean point distance (1/N) sum_i ||c_i - c_hat_i||
  (the paper's ||c - c_hat||, made per point so it does not grow with N);
* ``recon_error_rms``: sqrt of the mean over all test points of ||c_i - c_hat_i||^2;
* ``recon_error_max``: the largest point distance ||c_i - c_hat_i|| over the whole test set;
* ``recon_error_train``: ``recon_error`` on (at most 2000 of) the training shapes;
* ``train_s`` (wall time of ``fit``; a throw-away warm-up fit on 64 shapes runs first so
  one-time imports are not counted), ``encode_ms`` / ``decode_ms`` (median time to encode one
  centerline (N, 2) / decode one s, batch of one, CPU, over ``timing_repeats`` calls),
  ``n_train``, ``n_test``; for a DAE also the curves ``train_loss`` / ``val_loss`` / ``lr``
  at the gradient step of each evaluation, the budget used (``fit_steps``,
  ``fit_steps_planned``, ``fit_epochs``, ``best_step``, ``best_epoch``,
  ``fit_stopped_early``) and the reason the fit stopped (tag ``rodexp.fit_stop_reason``:
  ``steps``, ``max_epochs``, ``patience`` or ``lr_min``);
* ``landscape_*``: the feature-error landscape on ``landscape.n_pairs`` (start, target)
  pairs of the run's backend (:mod:`rodexp.plugins.features.landscape`; 0 pairs skip it).

Artifacts: ``model/`` = the plugin's own pickle-free file (``features.npz``; for the DAE its
state_dict as arrays, loaded without torch) and ``model/meta.json`` (format
``rodexp.trained_features``: the features config, the dataset reference, its SHA-256, the
split and the metrics); ``plots/reconstructions.png`` (``n_plot`` test shapes with their
reconstructions) and, for a DAE, ``plots/training_history.png``. Reuse the model elsewhere with
``task.fit.model=<run id>`` (deform, validate_jacobian) or
:func:`rodexp.plugins.tasks.artifacts.load_model_ref`.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rodexp.data import json_default
from rodexp.interfaces import MovingBackend, Plugin, SamplingBackend
from rodexp.plugins.features.landscape import LandscapeConfig


@dataclass
class LandscapeSettings(LandscapeConfig):
    """:class:`~rodexp.plugins.features.landscape.LandscapeConfig`, where ``n_pairs = 0``
    skips the measure."""

    def validate(self) -> None:
        if self.n_pairs == 0:
            return
        super().validate()


@dataclass
class TrainFeaturesConfig:
    dataset: str = ""  # .npz path | runs:/<id> | <run id> of a generate run | "": generate
    n_samples: int = 10000  # shapes generated in-process when dataset is empty
    gen_mode: str = "targets"  # targets | walk (as task generate)
    step_m: float = 0.01
    step_rad: float = 0.05
    seed: int | None = None  # data generation seed; None: the run's seed
    n_test: int = 200  # held-out test shapes (paper: 200)
    split_seed: int = 0
    steps: int | None = None  # if set, overrides features.steps (DAE) where it exists
    max_epochs: int | None = None  # if set, overrides features.max_epochs where it exists
    n_plot: int = 4  # test shapes drawn with their reconstructions
    timing_repeats: int = 300  # single-centerline encode / decode calls timed
    plots: bool = True
    # the feature-error landscape on straight (start, target) paths of the run's backend
    # (plugins/features/landscape.py); landscape.n_pairs = 0 skips it
    landscape: LandscapeSettings = field(default_factory=lambda: LandscapeSettings())

    def validate(self) -> None:
        if self.n_samples < 3:
            raise ValueError(f"n_samples must be >= 3, got {self.n_samples}")
        if self.gen_mode not in ("targets", "walk"):
            raise ValueError(f"gen_mode must be 'targets' or 'walk', got {self.gen_mode!r}")
        if self.n_test < 1:
            raise ValueError(f"n_test must be >= 1, got {self.n_test}")
        for key in ("steps", "max_epochs"):
            v = getattr(self, key)
            if v is not None and v < 1:
                raise ValueError(f"{key} must be >= 1 or null, got {v}")
        self.landscape.validate()
        if self.timing_repeats < 1:
            raise ValueError(f"timing_repeats must be >= 1, got {self.timing_repeats}")


def point_errors(C: np.ndarray, C_hat: np.ndarray) -> np.ndarray:
    """Per-point distances ||c_i - c_hat_i||: C, C_hat (M, 2N) or (M, N, 2) -> (M, N)."""
    C = np.asarray(C, float).reshape(len(C), -1, 2)
    C_hat = np.asarray(C_hat, float).reshape(len(C_hat), -1, 2)
    return np.linalg.norm(C - C_hat, axis=2)


def recon_metrics(features: Any, C: np.ndarray) -> dict[str, float]:
    """``recon_error`` (mean of per-shape mean point distance), ``recon_error_rms`` and
    ``recon_error_max`` of decode(encode(C)) against ``C (M, 2N)``."""
    d = point_errors(C, features.decode(features.encode(C)))
    return {
        "recon_error": float(d.mean(axis=1).mean()),
        "recon_error_rms": float(np.sqrt(np.mean(d**2))),
        "recon_error_max": float(d.max()),
    }


def time_single(fn: Any, x: np.ndarray, repeats: int) -> float:
    """Median wall time of ``fn(x)`` in milliseconds (after 10 warm-up calls)."""
    for _ in range(10):
        fn(x)
    times = np.empty(repeats)
    for k in range(repeats):
        t0 = time.perf_counter()
        fn(x)
        times[k] = time.perf_counter() - t0
    return float(np.median(times) * 1e3)


class TrainFeaturesTask(Plugin):
    """Fit, evaluate, time and save a features plugin (see the module docstring)."""

    Config = TrainFeaturesConfig

    def run(self, ctx: Any) -> dict[str, float]:
        from rodexp import registry, tracking
        from rodexp.plugins.tasks import artifacts

        tc: TrainFeaturesConfig = self.cfg
        uri = tracking.tracking_uri(Path(ctx.output_root))
        C, dinfo, dmeta = self._dataset(ctx, uri)
        ctx.set_tag("rodexp.dataset_sha256", dinfo["sha256"])
        ctx.set_tag("rodexp.dataset_source", dinfo["source"])
        M = C.shape[0]
        if M < tc.n_test + 2:
            raise ValueError(
                f"dataset has {M} shapes: too few to hold out n_test = {tc.n_test} and train on "
                "at least 2; lower task.n_test or use more shapes"
            )
        C2 = C.reshape(M, -1)
        order = np.random.default_rng(tc.split_seed).permutation(M)
        test_idx, train_idx = np.sort(order[: tc.n_test]), np.sort(order[tc.n_test:])
        C_train, C_test = C2[train_idx], C2[test_idx]

        overrides: dict[str, Any] = {}
        fname = str(ctx.cfg.features.name)
        fields = {f.name for f in dataclasses.fields(registry.config_schema("features", fname))}
        for key in ("steps", "max_epochs"):
            if getattr(tc, key) is not None and key in fields:
                overrides[key] = getattr(tc, key)
        features = ctx.create("features", **overrides)
        # warm-up: a throw-away fit on a few shapes pays the one-time imports (torch,
        # scikit-learn: seconds) so that train_s measures the fit alone
        warm = ctx.create("features", **overrides)
        for key, value in (("progress", False), ("steps", 2), ("max_epochs", 1)):
            if hasattr(warm.cfg, key):
                setattr(warm.cfg, key, value)
        warm.fit(C_train[: max(2 * int(getattr(warm.cfg, "p", 1)), 64)])
        t0 = time.perf_counter()
        features.fit(C_train)
        train_s = time.perf_counter() - t0

        history = getattr(features, "history_", None)
        budget = dict(history.get("budget", {})) if history else {}
        if history:
            self._log_curves(ctx, history)
        if budget:
            ctx.set_tag("rodexp.fit_stop_reason", budget.get("stop_reason"))

        out = recon_metrics(features, C_test)
        n_tr_eval = min(len(C_train), 2000)
        out["recon_error_train"] = recon_metrics(features, C_train[:n_tr_eval])["recon_error"]
        one = C_test[0].reshape(-1, 2)
        s_one = features.encode(one)
        out["encode_ms"] = time_single(features.encode, one, tc.timing_repeats)
        out["decode_ms"] = time_single(features.decode, s_one, tc.timing_repeats)
        out.update({"train_s": train_s, "n_train": float(len(C_train)),
                    "n_test": float(len(C_test))})
        if budget:
            out.update({
                "fit_steps": float(budget["steps"]),
                "fit_steps_planned": float(budget["steps_planned"]),
                "fit_epochs": float(budget["epochs"]),
                "best_step": float(budget["best_step"]),
                "best_epoch": float(budget["best_epoch"]),
                # before the planned steps: no better validation loss (patience) or the
                # plateau schedule's lr at its floor (lr_min); the reason is the tag
                "fit_stopped_early": float(budget["stop_reason"] in ("patience", "lr_min")),
            })
        out.update(self._landscape(ctx, features, dinfo, dmeta))

        model_dir = Path(ctx.run_dir) / artifacts.MODEL_DIR
        if model_dir.exists():
            shutil.rmtree(model_dir)
        model_dir.mkdir(parents=True)
        model_file = Path(features.save(model_dir / "features"))
        if not model_file.suffix:
            model_file = model_file.rename(model_file.with_suffix(".pt"))
        meta = {
            "format": artifacts.MODEL_FORMAT,
            "version": artifacts.MODEL_FORMAT_VERSION,
            "model_file": model_file.name,
            "plugin": fname,
            "features": dataclasses.asdict(features.cfg),
            "dataset": dinfo,
            "split": {"n_test": tc.n_test, "split_seed": tc.split_seed,
                      "n_train": int(len(C_train))},
            "metrics": out,
            "training": budget or None,
            "run_id": ctx.run_id,
        }
        meta_text = json.dumps(meta, indent=2, default=json_default)
        (model_dir / artifacts.MODEL_META).write_text(meta_text)
        ctx.log_artifact(model_dir, artifacts.MODEL_DIR)
        if tc.plots:
            self._plots(ctx, features, C_test, history, tc.n_plot)
        return out

    def _dataset(self, ctx: Any, uri: str) -> tuple[np.ndarray, dict, dict]:
        """``(C (M, N, 2), info, the dataset's own metadata)``."""
        from rodexp.data import load_dataset
        from rodexp.plugins.tasks import artifacts
        from rodexp.plugins.tasks.generate import GenerateSettings, generated_dataset

        tc: TrainFeaturesConfig = self.cfg
        if tc.dataset:
            C, _, meta, info = artifacts.load_dataset_ref(tc.dataset, ctx.cache_dir, uri)
            return C, info.as_dict(), meta
        gen = GenerateSettings(
            n_samples=tc.n_samples, mode=tc.gen_mode, step_m=tc.step_m, step_rad=tc.step_rad,
            seed=int(tc.seed if tc.seed is not None else ctx.seed),
        )
        t0 = time.perf_counter()
        npz, key, made = generated_dataset(ctx, gen)
        ctx.log_metric("dataset_s", time.perf_counter() - t0)
        ctx.set_tag("rodexp.dataset_cache", "generated" if made else "cache")
        C, _, meta = load_dataset(npz, verify=True)
        info = artifacts.DatasetInfo(
            source="generated", ref=f"cache:datasets/{key}", path=str(npz),
            sha256=str(meta["sha256"]), n_samples=int(C.shape[0]), n_points=int(C.shape[1]),
        ).as_dict()
        info["generate"] = dataclasses.asdict(gen)
        return C, info, meta

    def _landscape(self, ctx: Any, features: Any, dinfo: dict, dmeta: dict) -> dict[str, float]:
        """``landscape_*`` metrics of the fitted features on straight (start, target) paths of
        the run's backend (:mod:`rodexp.plugins.features.landscape`; the paths are cached
        under ``<cache_dir>/landscape/<hash>``), or nothing, with the tag
        ``rodexp.landscape`` saying why, where the backend cannot make paths in the units
        the features were trained in."""
        from rodexp.plugins.features import landscape as ls

        lc: LandscapeSettings = self.cfg.landscape
        if lc.n_pairs == 0:
            return {}
        why = _landscape_unavailable(ctx, dinfo, dmeta)
        if why:
            ctx.set_tag("rodexp.landscape", f"skipped: {why}")
            return {}
        t0 = time.perf_counter()
        paths, made = ls.cached_paths(ctx.cache_dir, _plain(ctx.cfg.backend), lc,
                                      lambda: ctx.create("backend"))
        ctx.set_tag("rodexp.landscape", "generated" if made else "cache")
        m = ls.landscape_metrics(features, paths, lc.rise_tol, lc.steer_cos)
        out = {f"landscape_{k}": float(v) for k, v in m.items()}
        out["landscape_s"] = time.perf_counter() - t0
        return out

    @staticmethod
    def _log_curves(ctx: Any, history: dict) -> None:
        """The loss curves as per-step metrics ``train_loss``, ``val_loss`` and ``lr``, at the
        gradient step of each evaluation (``history["step"]``; epochs for plugins that
        record per epoch)."""
        n = len(history.get("train_loss", []))
        steps = history.get("step") or list(range(n))
        for i in range(n):
            row = {k: history[k][i] for k in ("train_loss", "val_loss", "lr")
                   if k in history and i < len(history[k])}
            ctx.log_metrics(row, step=int(steps[i]))

    @staticmethod
    def _plots(ctx: Any, features: Any, C_test: np.ndarray, history: dict | None,
               n_plot: int) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = min(n_plot, len(C_test))
        if n > 0:
            picks = np.linspace(0, len(C_test) - 1, n).round().astype(int)
            C_hat = features.decode(features.encode(C_test[picks]))
            fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.2), squeeze=False)
            for ax, c, ch in zip(axes[0], C_test[picks], C_hat, strict=True):
                c, ch = c.reshape(-1, 2), ch.reshape(-1, 2)
                err = np.linalg.norm(c - ch, axis=1).mean()
                ax.plot(c[:, 0], c[:, 1], "k-", lw=2, label="c")
                ax.plot(ch[:, 0], ch[:, 1], "r--", lw=1.5, label="decode(encode(c))")
                ax.set(aspect="equal", title=f"mean point error {err:.3g}")
            axes[0][0].legend(fontsize=7)
            fig.suptitle(f"{features.name}, p = {features.p}: test shapes")
            fig.tight_layout()
            ctx.log_figure(fig, "plots/reconstructions.png")
        if history and history.get("train_loss"):
            fig, ax = plt.subplots(figsize=(5.5, 3.4))
            x = history.get("step") or list(range(len(history["train_loss"])))
            ax.plot(x, history["train_loss"], label="train")
            ax.plot(x[: len(history.get("val_loss", []))], history.get("val_loss", []),
                    label="validation")
            budget = history.get("budget", {})
            if budget.get("best_step"):
                ax.axvline(budget["best_step"], color="k", lw=0.8, ls=":", label="best")
            ax.set(xlabel="gradient step" if history.get("step") else "epoch",
                   ylabel="MSE (normalised)", yscale="log",
                   title=f"{features.name} training"
                   + (f" (stopped: {budget['stop_reason']})" if budget else ""))
            ax.legend(loc="upper right", fontsize=7)
            if history.get("lr"):
                ax2 = ax.twinx()
                ax2.plot(x[: len(history["lr"])], history["lr"], color="0.6", lw=0.8)
                ax2.set(ylabel="learning rate", yscale="log")
            fig.tight_layout()
            ctx.log_figure(fig, "plots/training_history.png")

    @staticmethod
    def sweep_summary(runs: list[Any]) -> str:
        """Markdown: ``recon_error`` and ``landscape_steerable`` of DAE and PCA side by side
        per p, and the paper's claim (DAE beats PCA at every p; p = 4 best for the DAE)
        checked on these runs."""
        table: dict[int, dict[str, dict[str, float]]] = {}
        for run in runs:
            params, m = run.data.params, run.data.metrics
            name, p = params.get("features.name"), params.get("features.p")
            if name is None or p is None or "recon_error" not in m:
                continue
            table.setdefault(int(p), {})[str(name)] = dict(m)
        if not table:
            return ""

        def cell(p: int, name: str, key: str = "recon_error", fmt: str = ".4g") -> str:
            v = table[p].get(name, {}).get(key)
            return "-" if v is None else format(v, fmt)

        lines = [
            "## Shape features: reconstruction error on the held-out test shapes",
            "",
            "recon_error = mean over test shapes of the mean point distance ||c_i - c_hat_i||, "
            "in centerline units (m for the simulator).",
            "",
            "| p | DAE recon_error | PCA recon_error | DAE / PCA | DAE steerable "
            "| PCA steerable | DAE train_s | PCA train_s | DAE encode_ms | PCA encode_ms |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        wins, dae_by_p = [], {}
        for p in sorted(table):
            d = table[p].get("dae", {}).get("recon_error")
            c = table[p].get("pca", {}).get("recon_error")
            ratio = f"{d / c:.3g}" if d is not None and c else "-"
            if d is not None:
                dae_by_p[p] = d
            if d is not None and c is not None:
                wins.append((p, d < c))
            lines.append(
                f"| {p} | {cell(p, 'dae')} | {cell(p, 'pca')} | {ratio} "
                f"| {cell(p, 'dae', 'landscape_steerable', '.2f')} "
                f"| {cell(p, 'pca', 'landscape_steerable', '.2f')} "
                f"| {cell(p, 'dae', 'train_s', '.3g')} | {cell(p, 'pca', 'train_s', '.3g')} "
                f"| {cell(p, 'dae', 'encode_ms', '.3g')} | {cell(p, 'pca', 'encode_ms', '.3g')} |"
            )
        lines += [
            "",
            "steerable (the landscape, rodexp.plugins.features.landscape): share of "
            "(start, target) pairs of this backend, drawn as deform draws its targets, on "
            "whose straight path the features' error never rises, their Gauss-Newton step "
            "never moves the shape away from the target and they see every direction of "
            "shape change: what a local servo (planner=none) needs.",
            "",
        ]
        if wins:
            beaten = all(w for _, w in wins)
            where = ", ".join(f"p = {p}" for p, w in wins if not w)
            lines.append(
                "- Paper: DAE beats PCA at every p. Here: "
                + ("**yes**" if beaten else f"**no** (PCA is better or equal at {where})")
                + f" (compared at p = {', '.join(str(p) for p, _ in wins)})."
            )
        if dae_by_p:
            best = min(dae_by_p, key=dae_by_p.get)
            lines.append(
                f"- Paper: p = 4 is best for the DAE. Here: the DAE is best at p = {best} "
                + ("(**agrees**)." if best == 4 else "(**disagrees**).")
            )
        return "\n".join(lines) + "\n"


#: the backend settings that decide the shapes (a dataset made with other values is another
#: rod: the landscape is not measured on this run's backend then)
_SHAPE_KEYS = ("layout", "length_m", "n_points", "end0_dofs", "end1_dofs", "end0_start",
               "end1_start", "stiffness", "stiffness_profile", "stiffness_end_ratio",
               "stiffness_values", "linear_density_kgpm", "gravity_mps2")


def _plain(node: Any) -> Any:
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(node, DictConfig | ListConfig):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _landscape_unavailable(ctx: Any, dinfo: dict, dmeta: dict) -> str:
    """Why the landscape cannot be measured for this run ("" if it can): the backend must
    give centerlines (the simulator without a camera) and move along paths; a dataset named
    by reference must come from a rod with this backend's shape settings."""
    from rodexp import registry

    b = _plain(ctx.cfg.get("backend")) or {}
    name = b.get("name")
    if not name:
        return "no backend configured"
    cls = registry.get_class("backend", name)
    if getattr(cls, "observes_images", False) or b.get("observation", "centerline") == "image":
        return "the backend observes images (paths need the model's centerlines)"
    if not (issubclass(cls, MovingBackend) and issubclass(cls, SamplingBackend)):
        return f"backend {name!r} cannot move along paths (no move_to / sample_r)"
    if dinfo.get("source") != "generated":
        rod = dmeta.get("rod") or dmeta.get("backend") or {}
        diff = [k for k in _SHAPE_KEYS if k in rod and k in b and rod[k] != b[k]]
        if diff:
            return ("the dataset was made with other backend settings ("
                    + ", ".join(f"{k}: {rod[k]!r} vs {b[k]!r}" for k in diff) + ")")
    return ""
