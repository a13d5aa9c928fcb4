"""Task ``report``: the paper's tables and figures from the runs in MLflow, ours beside theirs.

    rodexp -m +experiment=paper_table2 && rodexp task=report     # the newest sweeps
    rodexp task=report task.sweep_dir=outputs/multirun/2026-12-13/10-00-00-000000
    rodexp task=report task.parent_run_ids=[<parent run id>]
    rodexp task=report "task.filter=tags.rodexp.sweep_id = '<id>'"

Which runs (per experiment of ``experiments``; only FINISHED job runs enter the tables, the
others are counted and named in the report):

* ``parent_run_ids`` and/or ``sweep_dir`` (its ``mlflow_parent.json``): the jobs of those
  sweeps, in whatever experiment they are;
* else ``filter`` (an MLflow search filter, e.g. ``tags.rodexp.sweep_id = '...'`` or
  ``params.estimator.name = 'bfgs'``): every job run matching it;
* else ``selection``: ``latest_sweep`` (default) = per experiment the newest sweep (by its
  newest finished job), or, if a stand-alone run is newer than every sweep, the newest
  stand-alone run of each configuration (estimator, controller, features, p, layout);
  ``latest`` = the newest finished run of each configuration, sweep or not; ``all`` = all.

Sections (skipped with a note when no run is selected):

* Table 2 (``deform``): per estimator (and whatever else varies) success rate, median steps
  to converge, time at the paper's control period (0.58 s per step, 33.64 s / 58 steps),
  our compute time per target, final T3; the paper's steps and time beside;
* Table 4 (``bench_centerline``, the newest run): per extractor the median time per frame and
  the mean centerline error on clean frames (and the error per difficulty), the paper's
  seconds per frame beside;
* Fig. 1 (``train_features``): reconstruction error of the DAE and PCA per p, and whether the
  paper's claims hold here (DAE below PCA at every p; p = 4 best for the DAE);
* Fig. 6 (``deform``): T3 per step (first target) per estimator;
* Fig. 2 (``validate_jacobian``): T1 and T2 per step per estimator, with mean T1 / T2.

Output: ``report.md``, one CSV per table and curve set, PNG figures, written to
``output_dir`` (default ``<outputs>/reports/<timestamp>``) and logged as artifacts of the
report's own MLflow run (experiment ``report``) under ``report/``.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rodexp.interfaces import Plugin
from rodexp.plugins.tasks.paper import (
    STEP_S,
    TABLE2,
    TABLE4_NAME,
    TABLE4_S,
    step_text,
    table2_line,
    table4_line,
)

PAPER_TABLE2 = TABLE2
PAPER_STEP_S = STEP_S  # the control period implied by Table 2: 0.58 s per step
PAPER_TABLE4_S = TABLE4_S  # s per frame, N = 50
PAPER_TABLE4_NAME = TABLE4_NAME
PAPER_ORDER = ["r1", "sr1", "dfp", "bfgs"]
CONFIG_KEYS = ["estimator.name", "controller.name", "features.name", "features.p",
               "backend.name", "task.fit.backend", "backend.layout", "planner.name",
               "controller.constraints"]


def _param(run: Any, key: str) -> str:
    """A run's param; ``task.fit.backend`` (the physics the features were fitted on) is the
    run's own ``backend.name`` where it is empty, so a transfer (fitted on sim, servo on
    elastica) and the runs beside it are told apart in every table."""
    params = run.data.params
    value = params.get(key, "")
    if not value and key.startswith("task.servo."):  # a run from before task.servo existed
        value = params.get("task." + key[len("task.servo."):], "")
    if key == "task.fit.backend" and not value:
        value = params.get("backend.name", "")
    return value
SECTION_EXPERIMENTS = ["deform", "validate_jacobian", "train_features", "bench_centerline"]


@dataclass
class ReportConfig:
    experiments: list[str] = field(default_factory=lambda: list(SECTION_EXPERIMENTS))
    sweep_dir: str = ""  # a multirun folder (holds mlflow_parent.json)
    parent_run_ids: list[str] = field(default_factory=list)  # sweep parent runs
    filter: str = ""  # an MLflow search filter for the job runs
    selection: str = "latest_sweep"  # latest_sweep | latest | all (no sweep / parent / filter)
    output_dir: str = ""  # "": <outputs>/reports/<timestamp>
    tracking_uri: str = ""  # read runs from this store; "": the report run's own store
    max_runs: int = 5000  # per experiment and search
    plots: bool = True

    def validate(self) -> None:
        if self.selection not in ("latest_sweep", "latest", "all"):
            raise ValueError(
                f"selection must be latest_sweep, latest or all, got {self.selection!r}"
            )
        unknown = [e for e in self.experiments if e not in SECTION_EXPERIMENTS]
        if unknown:
            raise ValueError(
                f"experiments: no report section reads {unknown}; allowed: {SECTION_EXPERIMENTS}"
            )
        if self.max_runs < 1:
            raise ValueError(f"max_runs must be >= 1, got {self.max_runs}")


@dataclass
class Selection:
    """The runs of one experiment that a report uses."""

    experiment: str
    runs: list[Any] = field(default_factory=list)  # FINISHED job runs, oldest first
    skipped: list[Any] = field(default_factory=list)  # selected but not FINISHED
    source: str = ""


# -- selecting runs -------------------------------------------------------------------------


def _status_split(runs: list[Any]) -> tuple[list[Any], list[Any]]:
    ok = [r for r in runs if r.info.status == "FINISHED"]
    return ok, [r for r in runs if r.info.status != "FINISHED"]


def _config_key(run: Any) -> tuple:
    return tuple(_param(run, k) for k in CONFIG_KEYS)


def _and(*parts: str) -> str:
    return " and ".join(p for p in parts if p)


def _oldest_first(runs: list[Any]) -> list[Any]:
    return sorted(runs, key=lambda r: (r.info.start_time or 0,
                                       int(r.data.tags.get("rodexp.job_num", 0) or 0)))


def select_runs(client: Any, cfg: ReportConfig) -> dict[str, Selection]:
    """experiment name -> :class:`Selection`, as described in the module docstring."""
    from rodexp import tracking

    exps = {}
    for name in cfg.experiments:
        exp = client.get_experiment_by_name(name)
        if exp is not None:
            exps[name] = exp.experiment_id
    out = {name: Selection(name) for name in cfg.experiments}
    job = f"tags.{tracking.TAG_KIND} = 'job'"

    def search(exp_id: str, filter_string: str, newest_first: bool = True) -> list[Any]:
        order = ["attributes.start_time DESC" if newest_first else "attributes.start_time ASC"]
        return list(client.search_runs([exp_id], filter_string, max_results=cfg.max_runs,
                                       order_by=order))

    parents = list(cfg.parent_run_ids)
    if cfg.sweep_dir:
        parent = tracking.read_parent(Path(cfg.sweep_dir).expanduser())
        if parent is None:
            raise FileNotFoundError(
                f"{cfg.sweep_dir}: no {tracking.PARENT_FILE} (not a rodexp multirun folder)"
            )
        parents.append(parent)
    if parents:
        for name, exp_id in exps.items():
            runs: list[Any] = []
            for parent in parents:
                runs += search(exp_id, _and(f"tags.mlflow.parentRunId = '{parent}'", cfg.filter))
            sel = out[name]
            sel.runs, sel.skipped = _status_split(_oldest_first(runs))
            sel.source = "sweep(s) " + ", ".join(parents)
        return out
    for name, exp_id in exps.items():
        sel = out[name]
        if cfg.filter:
            runs = search(exp_id, _and(job, cfg.filter))
            sel.runs, sel.skipped = _status_split(_oldest_first(runs))
            sel.source = f"filter {cfg.filter!r}"
            continue
        runs = search(exp_id, job)  # newest first
        finished = [r for r in runs if r.info.status == "FINISHED"]
        if not finished:
            sel.skipped = runs
            sel.source = "no finished run"
            continue
        if cfg.selection == "all":
            sel.runs, sel.skipped = _status_split(_oldest_first(runs))
            sel.source = "all runs"
            continue
        newest = finished[0]
        parent = newest.data.tags.get("mlflow.parentRunId")
        if cfg.selection == "latest_sweep" and parent:
            members = search(exp_id, f"tags.mlflow.parentRunId = '{parent}'")
            sel.runs, sel.skipped = _status_split(_oldest_first(members))
            sweep_dir = newest.data.tags.get(tracking.TAG_SWEEP, "?")
            sel.source = f"newest sweep: parent run {parent} ({sweep_dir})"
            continue
        pool = finished
        if cfg.selection == "latest_sweep":  # the newest run is stand-alone: stand-alone runs
            pool = [r for r in finished if not r.data.tags.get("mlflow.parentRunId")]
        latest: OrderedDict[tuple, Any] = OrderedDict()
        for r in pool:  # newest first: the first per configuration wins
            latest.setdefault(_config_key(r), r)
        sel.runs = _oldest_first(list(latest.values()))
        sel.source = "newest run of each configuration" + (
            " (stand-alone runs)" if cfg.selection == "latest_sweep" else "")
    return out


# -- helpers --------------------------------------------------------------------------------


def _num(value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return float("nan")
    return v


def _mean(values: list[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return sum(vals) / len(vals) if vals else float("nan")


def _fmt(v: Any, spec: str = ".4g") -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec)


def _md_table(header: list[str], rows: list[list[Any]], specs: list[str] | None = None) -> str:
    specs = specs or [".4g"] * len(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        lines.append("| " + " | ".join(_fmt(v, s) for v, s in zip(row, specs, strict=False))
                     + " |")
    return "\n".join(lines)


def _write_csv(path: Path, header: list[str], rows: list[list[Any]]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow(["" if (isinstance(v, float) and math.isnan(v)) else v for v in row])
    return path


def _varying(runs: list[Any], keys: list[str]) -> list[str]:
    return [k for k in keys if len({_param(r, k) for r in runs}) > 1]


def _group(runs: list[Any], keys: list[str]) -> OrderedDict[tuple, list[Any]]:
    groups: OrderedDict[tuple, list[Any]] = OrderedDict()
    for r in runs:
        groups.setdefault(tuple(_param(r, k) for k in keys), []).append(r)
    return groups


def _estimator_order(key: tuple) -> tuple:
    name = str(key[0]) if key else ""
    return (PAPER_ORDER.index(name) if name in PAPER_ORDER else len(PAPER_ORDER), key)


def _label(keys: list[str], key: tuple) -> str:
    return ", ".join(str(v) if k == "estimator.name" else f"{k.split('.')[-1]}={v}"
                     for k, v in zip(keys, key, strict=True))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# -- the task -------------------------------------------------------------------------------


class ReportTask(Plugin):
    """Tables and figures of the paper from MLflow runs; see the module docstring."""

    Config = ReportConfig

    def run(self, ctx: Any) -> dict[str, float]:
        from mlflow.tracking import MlflowClient

        from rodexp import tracking

        tc: ReportConfig = self.cfg
        t0 = time.perf_counter()
        uri = tc.tracking_uri or tracking.tracking_uri(Path(ctx.output_root))
        client = MlflowClient(tracking_uri=uri)
        stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
        out = (Path(tc.output_dir).expanduser() if tc.output_dir
               else Path(ctx.output_root) / "reports" / stamp).resolve()
        out.mkdir(parents=True, exist_ok=True)
        self.client, self.out, self.files = client, out, []  # type: ignore[attr-defined]
        sel = select_runs(client, tc)
        md = [f"# rodexp report {stamp}", "",
              f"Runs from `{uri}`. Report run: `{ctx.run_id}`. Files: `{out}`.", "",
              "| experiment | runs used | not finished (left out) | which runs |",
              "|---|---|---|---|"]
        for name, s in sel.items():
            md.append(f"| {name} | {len(s.runs)} | {len(s.skipped)} | {s.source or '-'} |")
        md.append("")
        for s in sel.values():
            if s.skipped:
                md.append(f"Left out of `{s.experiment}` (not FINISHED): " + ", ".join(
                    f"`{r.info.run_id}` {r.info.status}" for r in s.skipped[:20]) + "")
                md.append("")
        sections = [
            ("deform", "Table 2: steps and time to converge per estimator", self._table2),
            ("deform", "Servo diagnosis: why targets fail, success by difficulty",
             self._diagnosis),
            ("deform", "Landscape of the feature error against servo success",
             self._landscape),
            ("bench_centerline", "Table 4: centerline extraction per frame", self._table4),
            ("train_features", "Fig. 1: reconstruction error, DAE against PCA", self._fig1),
            ("deform", "Fig. 6: T3 per step per estimator", self._fig6),
            ("validate_jacobian", "Fig. 2: T1 and T2 per step per estimator", self._fig2),
        ]
        n_sections = 0
        metrics: dict[str, float] = {}
        for exp, title, fn in sections:
            md += [f"## {title}", ""]
            s = sel.get(exp)
            if s is None:
                md += [f"_Skipped: experiment `{exp}` not in task.experiments._", ""]
                continue
            if not s.runs:
                md += [f"_Skipped: no finished `{exp}` run selected "
                       f"({s.source or 'experiment not found'})._", ""]
                continue
            md += [fn(s.runs, tc), ""]
            n_sections += 1
            metrics[f"n_runs_{exp}"] = float(len(s.runs))
        md += self._ranking(tc, metrics)
        md_path = out / "report.md"
        md_path.write_text("\n".join(md))
        self.files.insert(0, md_path)
        for path in self.files:
            ctx.log_artifact(path, "report")
        (out / "files.json").write_text(json.dumps([p.name for p in self.files], indent=1))
        print(f"[rodexp] report: {md_path}", flush=True)
        ctx.set_tag("rodexp.report_dir", str(out))
        return {"n_sections": float(n_sections), "n_files": float(len(self.files)),
                "report_s": time.perf_counter() - t0, **metrics}

    # -- Ranking verdict (issue 15; the functions at the end of this module) ---------------
    def _ranking(self, tc: ReportConfig, metrics: dict[str, float]) -> list[str]:
        """The section "Ranking": is BFGS < DFP < SR1 < R1, by how much (paper_conditions)."""
        text, m = _ranking_section(self, tc)
        metrics.update(m)
        return ["## Ranking: BFGS < DFP < SR1 < R1 where the estimator can matter", "", text,
                ""]

    # -- Table 2 ---------------------------------------------------------------------------
    def _table2(self, runs: list[Any], tc: ReportConfig) -> str:
        keys = ["estimator.name"] + _varying(runs, CONFIG_KEYS[1:])
        header = [k.split(".")[0] if k == "estimator.name" else k for k in keys] + [
            "runs", "targets", "success rate", "steps (median, converged)",
            "steps (median, all)", "time at 0.58 s/step (s)", "compute per target (s)",
            "final T3 (median)", "paper steps", "paper time (s)"]
        rows = []
        for key, group in sorted(_group(runs, keys).items(), key=lambda kv: _estimator_order(
                kv[0])):
            m = [r.data.metrics for r in group]
            steps_conv = _mean([_num(x.get("steps_median_converged")) for x in m])
            n_t = _mean([_num(x.get("n_targets")) for x in m])
            paper = PAPER_TABLE2.get(str(key[0]), (float("nan"), float("nan")))
            rows.append([*key, len(group), n_t, _mean([_num(x.get("success_rate")) for x in m]),
                         steps_conv, _mean([_num(x.get("steps")) for x in m]),
                         steps_conv * PAPER_STEP_S,
                         _mean([_num(x.get("time_s")) / max(_num(x.get("n_targets")), 1.0)
                                for x in m]),
                         _mean([_num(x.get("final_T3")) for x in m]), paper[0], paper[1]])
        self.files.append(_write_csv(self.out / "table2.csv", header, rows))
        specs = ["s"] * len(keys) + ["d", ".0f", ".2f", ".1f", ".1f", ".2f", ".3g", ".4g", ".0f",
                                     ".2f"]
        text = [_md_table(header, rows, specs), "",
                "Steps: median over the targets that converged (mean over runs when several "
                "runs share a row, e.g. seeds). Time at the paper's control period: our steps x "
                + step_text() + ". Compute per target: our wall time of the "
                "servo loops divided by the number of targets. Final T3 = ||c - c*|| (m).",
                "",
                "Paper, Table 2 (simulation; convergence threshold not given), steps / time: "
                + table2_line()]
        if tc.plots and rows:
            plt = _plt()
            fig, ax = plt.subplots(figsize=(6, 3.2))
            labels = [_label(keys, tuple(r[: len(keys)])) for r in rows]
            xs = range(len(rows))
            i_steps = len(keys) + 3
            ax.bar([x - 0.2 for x in xs], [r[i_steps] for r in rows], 0.4, label="rodexp")
            ax.bar([x + 0.2 for x in xs], [r[-2] for r in rows], 0.4, label="paper")
            ax.set_xticks(list(xs), labels, rotation=20, fontsize=8)
            ax.set(ylabel="steps to converge", title="Table 2: steps per estimator")
            ax.legend(fontsize=8)
            fig.tight_layout()
            text += ["", self._figure(fig, "table2_steps.png")]
        return "\n".join(text)

    # -- servo diagnosis -------------------------------------------------------------------
    def _diagnosis(self, runs: list[Any], tc: ReportConfig) -> str:
        """Per configuration: targets by reason (``n_<reason>``) and success per difficulty
        bin (initial RMS error / rod length, ``success_rate_bin<k>``), summed over runs."""
        import ast

        from rodexp.diagnosis import REASONS, difficulty_labels

        runs = [r for r in runs if "n_converged" in r.data.metrics]
        if not runs:
            return "_No deform run with a diagnosis (runs made before it existed)._"
        keys = ["estimator.name"] + _varying(runs, CONFIG_KEYS[1:])
        edges_text = {r.data.params.get("task.difficulty_edges", "[0.1, 0.2, 0.4]") for r in runs}
        try:
            edges = [float(x) for x in ast.literal_eval(sorted(edges_text)[0])]
        except (ValueError, SyntaxError):
            edges = [0.1, 0.2, 0.4]
        labels = difficulty_labels(edges)
        head_a = [k.split(".")[0] if k == "estimator.name" else k for k in keys]
        header = [*head_a, "targets", "success", *REASONS[1:]]
        header_b = [*head_a, *[f"{lab} (n)" for lab in labels], "snapped path (n)"]
        rows, rows_b = [], []
        for key, group in sorted(_group(runs, keys).items(),
                                 key=lambda kv: _estimator_order(kv[0])):
            m = [r.data.metrics for r in group]
            n = sum(_num(x.get("n_targets")) for x in m)
            counts = [sum(_num(x.get(f"n_{reason}", 0.0)) for x in m) for reason in REASONS]
            rows.append([*key, n, counts[0] / n if n else float("nan"), *counts[1:]])
            cells = []
            for k in range(len(labels)):
                nk = sum(_num(x.get(f"n_targets_bin{k}", 0.0)) for x in m)
                ok = sum(_num(x.get(f"success_rate_bin{k}", 0.0)) * _num(
                    x.get(f"n_targets_bin{k}", 0.0)) for x in m
                    if _num(x.get(f"n_targets_bin{k}", 0.0)) > 0)
                cells.append(f"{ok / nk:.2f} ({nk:.0f})" if nk else "-")
            ns = sum(_num(x.get("n_targets_snapped_path", 0.0)) for x in m)
            oks = sum(_num(x.get("success_rate_snapped_path", 0.0)) * _num(
                x.get("n_targets_snapped_path", 0.0)) for x in m
                if _num(x.get("n_targets_snapped_path", 0.0)) > 0)
            cells.append(f"{oks / ns:.2f} ({ns:.0f})" if ns else "-")
            rows_b.append([*key, *cells])
        self.files.append(_write_csv(self.out / "failures.csv", header, rows))
        self.files.append(_write_csv(self.out / "success_by_difficulty.csv", header_b, rows_b))
        specs = ["s"] * len(keys) + [".0f", ".2f"] + [".0f"] * (len(REASONS) - 1)
        return "\n".join([
            "Targets by the reason they ended (`rodexp.diagnosis`): stalled = the command went "
            "to zero above tolerance with no limit active (a local minimum); limit_bound = a "
            "workspace, angle or stretch limit bound the command at the end; branch = the "
            "grippers ended at the pose that made the target (within one step) but the shape "
            "differs (another equilibrium branch; simulation only).", "",
            _md_table(header, rows, specs), "",
            "Success by difficulty: the targets' initial RMS error / rod length, and targets "
            "whose straight path from the start snapped through; success rate (targets).", "",
            _md_table(header_b, rows_b, ["s"] * len(header_b)),
        ])

    # -- landscape against servo success -----------------------------------------------------
    #: params that make a landscape run and a deform run the same features on the same targets
    LANDSCAPE_JOIN = ("task.target_seed", "task.target_min_change_rel",
                      "task.max_linear_step_m", "task.max_angular_step_rad")

    def _landscape(self, runs: list[Any], tc: ReportConfig) -> str:
        """Per deform configuration of the local servo (``planner=none``): success and the
        ``stalled`` targets beside the landscape scores (``task=landscape``) of the same
        features on the same targets; per target, whether "the feature error never rises on
        the straight path" predicted "converged" (from ``diagnosis/targets.json`` and
        ``landscape/pairs.json``)."""
        import tempfile

        from rodexp.plugins.features.landscape import agreement, match_targets

        def join_key(r: Any) -> tuple:
            # deform's loop settings sit under task.servo, landscape's at task level
            prm = {k.replace("task.servo.", "task.", 1): v for k, v in r.data.params.items()}
            return tuple(sorted((k, v) for k, v in prm.items()
                                if k.startswith(("features.", "backend.", "task.fit."))
                                or k in self.LANDSCAPE_JOIN))

        local = [r for r in runs if r.data.params.get("planner.name", "none") == "none"]
        exp = self.client.get_experiment_by_name("landscape")
        land = [] if exp is None else list(self.client.search_runs(
            [exp.experiment_id], "attributes.status = 'FINISHED'", max_results=tc.max_runs,
            order_by=["attributes.start_time DESC"]))
        how = ("`rodexp -m +experiment=paper_table2 task=landscape estimator=r1 "
               "features=pca,dae features.p=2,4,6` (the same overrides as the deform sweep, "
               "with `task=landscape`)")
        if not local:
            return "_No deform run of the local servo (planner=none) selected._"
        newest: dict[tuple, Any] = {}
        for r in land:  # newest first
            newest.setdefault(join_key(r), r)
        keys = _varying(local, ["backend.layout", "features.name", "features.p",
                                "estimator.name"]) or ["features.name", "features.p"]
        header = [k.split(".")[-1] for k in keys] + [
            "targets", "success", "stalled", "steerable (landscape)", "gn_cos", "monotone",
            "monotone_c", "success if steerable", "success if not"]
        rows, pooled = [], []
        tmp = Path(tempfile.mkdtemp(prefix="landscape-", dir=self.out))
        for r in local:
            lr = newest.get(join_key(r))
            m = r.data.metrics
            row: list[Any] = [_param(r, k) for k in keys]
            row += [_num(m.get("n_targets")), _num(m.get("success_rate")),
                    _num(m.get("n_stalled"))]
            if lr is None:
                rows.append(row + ["-"] * 6)
                continue
            lm = lr.data.metrics
            row += [_num(lm.get(f"landscape_{k}")) for k in ("steerable", "gn_cos", "monotone",
                                                              "monotone_c")]
            try:
                d = self.client.download_artifacts(r.info.run_id, "diagnosis/targets.json",
                                                   str(tmp / r.info.run_id))
                q = self.client.download_artifacts(lr.info.run_id, "landscape/pairs.json",
                                                   str(tmp / lr.info.run_id))
                targets = json.loads(Path(d).read_text())["targets"]
                pairs = json.loads(Path(q).read_text())["pairs"]
            except Exception:  # noqa: BLE001 - an older run without these artifacts
                rows.append(row + ["-", "-"])
                continue
            matched = match_targets(targets, pairs)
            a = agreement(matched)
            pooled += matched
            row += [a["success_if_predicted"], a["success_if_not"]]
            rows.append(row)
        self.files.append(_write_csv(self.out / "landscape.csv", header, rows))
        specs = ["s"] * len(keys) + [".0f", ".2f", ".0f", ".2f", ".2f", ".2f", ".2f", ".2f",
                                     ".2f"]
        text = [
            "Landscape (`rodexp.plugins.features.landscape`, no servo run), on each target's "
            "straight path in r from the start pose: steerable = share of targets where the "
            "feature error never rises AND the features' Gauss-Newton step never moves the "
            "shape away from c* (cos >= steer_cos, 0 by default) on the path; gn_cos = mean "
            "of the smallest cosine on the path; monotone = share whose feature error never rises; "
            "monotone_c = the same for the shape error. Success if steerable: the servo's "
            "success rate on the targets predicted steerable, and on the others.", "",
            _md_table(header, rows, specs)]
        if not land:
            text += ["", f"_No landscape run found: make them with {how}._"]
        if pooled:
            a = agreement(pooled)
            text += ["", "All targets above pooled: "
                     f"{a['n']} targets, {a['n_predicted']} steerable; success "
                     f"{_fmt(a['success_if_predicted'], '.2f')} on those, "
                     f"{_fmt(a['success_if_not'], '.2f')} on the others; stalled "
                     f"{a['stalled_if_predicted']} / {a['stalled_if_not']}; \"steerable\" "
                     f"predicts \"converged\" for {_fmt(a['accuracy'], '.2f')} of the targets "
                     f"(always predicting the majority outcome: {_fmt(a['base_rate'], '.2f')})."]
        return "\n".join(text)

    # -- Table 4 ---------------------------------------------------------------------------
    def _table4(self, runs: list[Any], tc: ReportConfig) -> str:
        run = runs[-1]  # the newest
        m, p = run.data.metrics, run.data.params
        try:
            names = [str(n) for n in json.loads(p.get("task.extractors", "[]"))]
        except (TypeError, ValueError):
            names = []
        if not names:
            names = sorted(k[len("extract_ms_"):] for k in m if k.startswith("extract_ms_")
                           and k[len("extract_ms_"):] in PAPER_TABLE4_S)
        try:
            levels = [str(x) for x in json.loads(p.get("task.difficulties", "[]"))]
        except (TypeError, ValueError):
            levels = []
        header = ["extractor", "paper name", "extract_ms (median, clean)",
                  "centerline_error_px (mean, clean)", "paper s per frame", "paper / ours"]
        rows = []
        for n in names:
            ms = _num(m.get(f"extract_ms_{n}"))
            paper_s = PAPER_TABLE4_S.get(n, float("nan"))
            rows.append([n, PAPER_TABLE4_NAME.get(n, "-"), ms,
                         _num(m.get(f"centerline_error_px_{n}")), paper_s,
                         paper_s * 1000.0 / ms if ms > 0 else float("nan")])
        self.files.append(_write_csv(self.out / "table4.csv", header, rows))
        text = [f"From run `{run.info.run_id}`" + (f" (newest of {len(runs)})" if len(runs) > 1
                                                     else "") + ".", "",
                _md_table(header, rows, ["s", "s", ".2f", ".3f", ".2f", ".0f"])]
        lv_rows = [[n, *[_num(m.get(f"centerline_error_px_{n}_{lv}")) for lv in levels]]
                   for n in names]
        if levels and any(not math.isnan(v) for r in lv_rows for v in r[1:]):
            lv_header = ["extractor", *[f"error px: {lv}" for lv in levels]]
            self.files.append(_write_csv(self.out / "table4_levels.csv", lv_header, lv_rows))
            text += ["", "Mean centerline error (px) per difficulty:", "",
                     _md_table(lv_header, lv_rows, ["s"] + [".3f"] * len(levels))]
        text += ["", f"Paper, Table 4 (N = 50, per frame): {table4_line()}. Timing depends on "
                 "the machine and its load."]
        return "\n".join(text)

    # -- Fig. 1 ----------------------------------------------------------------------------
    def _fig1(self, runs: list[Any], tc: ReportConfig) -> str:
        table: dict[int, dict[str, list[float]]] = {}
        for r in runs:
            name = r.data.params.get("features.name")
            try:
                p = int(float(r.data.params.get("features.p", "nan")))
            except ValueError:
                continue
            v = _num(r.data.metrics.get("recon_error"))
            if name and not math.isnan(v):
                table.setdefault(p, {}).setdefault(name, []).append(v)
        names = sorted({n for d in table.values() for n in d},
                       key=lambda n: (n not in ("dae", "pca"), n))
        header = ["p", *[f"{n} recon_error" for n in names]]
        both = "dae" in names and "pca" in names
        if both:
            header += ["DAE / PCA", "DAE below PCA"]
        rows = []
        for p in sorted(table):
            vals = [_mean(table[p].get(n, [])) for n in names]
            row: list[Any] = [p, *vals]
            if both:
                d, c = _mean(table[p].get("dae", [])), _mean(table[p].get("pca", []))
                row += [d / c if c > 0 else float("nan"),
                        "-" if math.isnan(d) or math.isnan(c) else ("yes" if d < c else "no")]
            rows.append(row)
        self.files.append(_write_csv(self.out / "fig1.csv", header, rows))
        text = [_md_table(header, rows, ["d"] + [".4g"] * len(names) + [".3f", "s"]), "",
                "recon_error: mean over the held-out test shapes of the mean point distance "
                "||c_i - c_hat_i|| (m in simulation); mean over runs where several share a cell.",
                ""]
        claims = ["Paper, Fig. 1: the DAE beats PCA at every p = 2, 4, 6, and p = 4 is best for "
                  "the DAE."]
        if both:
            pairs = [r for r in rows if r[-1] in ("yes", "no")]
            every = bool(pairs) and all(r[-1] == "yes" for r in pairs)
            dae = {r[0]: r[1 + names.index("dae")] for r in rows
                   if not math.isnan(r[1 + names.index("dae")])}
            best = min(dae, key=dae.get) if dae else None
            claims.append(
                f"Here: DAE below PCA at every p measured ({', '.join(str(r[0]) for r in pairs)})"
                f": **{'yes' if every else 'no'}**; best p for the DAE: **{best}**"
                + (" (as in the paper)" if best == 4 else "") + ".")
        text += claims
        if tc.plots and rows:
            plt = _plt()
            fig, ax = plt.subplots(figsize=(5, 3.4))
            ps = [r[0] for r in rows]
            for i, n in enumerate(names):
                ax.plot(ps, [r[1 + i] for r in rows], "o-", label=n.upper())
            ax.set(xlabel="latent size p", ylabel="recon_error (m)", yscale="log",
                   title="Fig. 1: reconstruction error (paper: DAE < PCA, p = 4 best)")
            ax.set_xticks(ps)
            ax.legend()
            fig.tight_layout()
            text += ["", self._figure(fig, "fig1_recon_error.png")]
        return "\n".join(text)

    # -- curves ----------------------------------------------------------------------------
    def _curves(self, runs: list[Any], metric_keys: list[str]) -> tuple[list, list[str]]:
        """Per group (estimator + what else varies): the per-step history of the first run."""
        keys = ["estimator.name"] + _varying(runs, CONFIG_KEYS[1:])
        curves = []
        for key, group in sorted(_group(runs, keys).items(),
                                 key=lambda kv: _estimator_order(kv[0])):
            run = group[0]
            hist = {}
            for mk in metric_keys:
                h = sorted(self.client.get_metric_history(run.info.run_id, mk),
                           key=lambda x: (x.step, x.timestamp))
                hist[mk] = ([x.step for x in h], [x.value for x in h])
            curves.append((_label(keys, key), run, hist, group))
        return curves, keys

    def _curve_csv(self, name: str, curves: list) -> None:
        rows = []
        for label, run, hist, _ in curves:
            for mk, (steps, vals) in hist.items():
                rows += [[label, run.info.run_id, mk, s, v] for s, v in zip(steps, vals,
                                                                             strict=True)]
        self.files.append(_write_csv(self.out / name, ["curve", "run_id", "metric", "step",
                                                       "value"], rows))

    def _fig6(self, runs: list[Any], tc: ReportConfig) -> str:
        curves, _ = self._curves(runs, ["T3"])
        self._curve_csv("fig6_T3.csv", curves)
        header = ["curve", "run", "steps logged", "T3 first", "T3 last"]
        rows = []
        for label, run, hist, _ in curves:
            v = hist["T3"][1]
            rows.append([label, run.info.run_id[:8], len(v), v[0] if v else float("nan"),
                         v[-1] if v else float("nan")])
        text = [_md_table(header, rows, ["s", "s", "d", ".4g", ".4g"]), "",
                "T3 = ||c - c*|| per control step, first target of each run (the first run "
                "of each row). Paper, Fig. 6: T3 falls fastest with BFGS, then DFP, SR1, R1 "
                "(the order of Table 2)."]
        if tc.plots and any(h["T3"][1] for _, _, h, _ in curves):
            plt = _plt()
            fig, ax = plt.subplots(figsize=(6, 3.6))
            for label, _, hist, _ in curves:
                ax.plot(*hist["T3"], label=label)
            ax.set(xlabel="step", ylabel="T3 = ||c - c*|| (m)", yscale="log",
                   title="Fig. 6: T3 per step (first target)")
            ax.legend(fontsize=8)
            fig.tight_layout()
            text += ["", self._figure(fig, "fig6_T3.png")]
        return "\n".join(text)

    def _fig2(self, runs: list[Any], tc: ReportConfig) -> str:
        curves, _ = self._curves(runs, ["T1", "T2"])
        self._curve_csv("fig2_T1_T2.csv", curves)
        header = ["curve", "runs", "mean T1", "mean T2", "mean T2/|y|", "max T2"]
        rows = []
        for label, _, _, group in curves:
            m = [r.data.metrics for r in group]
            rows.append([label, len(group)] + [_mean([_num(x.get(k)) for x in m]) for k in
                                               ("T1_mean", "T2_mean", "T2_rel_mean", "T2_max")])
        self.files.append(_write_csv(self.out / "fig2_summary.csv", header, rows))
        ranked = [r[0] for r in sorted(rows, key=lambda r: (math.isnan(r[3]), r[3]))]
        text = [_md_table(header, rows, ["s", "d", ".4g", ".4g", ".3f", ".4g"]), "",
                f"Ours, lowest mean T2 first: {', '.join(ranked)}. "
                "Paper, Fig. 2: BFGS best, then DFP, SR1, R1. T2 uses the a-priori J "
                "(with the a-posteriori J every secant update gives T2 = 0)."]
        if tc.plots and any(h["T1"][1] or h["T2"][1] for _, _, h, _ in curves):
            plt = _plt()
            fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
            for label, _, hist, _ in curves:
                axes[0].plot(*hist["T1"], label=label)
                axes[1].plot(*hist["T2"], label=label)
            axes[0].set(xlabel="step", ylabel="T1 = ||s - s_hat||", title="T1 per step")
            axes[1].set(xlabel="step", ylabel="T2 = ||y - J u||", yscale="log",
                        title="T2 per step (a-priori J)")
            axes[0].legend(fontsize=8)
            fig.tight_layout()
            text += ["", self._figure(fig, "fig2_T1_T2.png")]
        return "\n".join(text)

    def _figure(self, fig: Any, name: str) -> str:
        import matplotlib.pyplot as plt

        path = self.out / name
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        self.files.append(path)
        return f"![{name}]({name})"


# == Ranking verdict (issue 15) ===============================================================
# Does the paper's ranking BFGS < DFP < SR1 < R1 (steps to converge) hold, and by how much?
# Read from the newest ``+experiment=paper_conditions`` sweep (its jobs' per-target metrics
# ``target_steps`` and ``target_converged``, step = target index), with paired bootstrap
# confidence intervals over the targets. Kept apart from the sections above: one method of
# ReportTask (``_ranking``, called at the end of ``run``) and the pure functions below.

RANKING_PRESET = "paper_conditions"
RANKING_PAIRS = [("bfgs", "dfp"), ("dfp", "sr1"), ("sr1", "r1")]  # paper: each a < b
RANKING_BOOT = 10000
RANKING_SEED = 0


def bootstrap_ci(stat: Any, data: Any, n_boot: int = RANKING_BOOT, seed: int = RANKING_SEED,
                 level: float = 0.95) -> tuple[float, float, float]:
    """(estimate, low, high): ``stat`` of ``data`` (rows = targets, resampled together, so
    the columns stay paired) and its percentile bootstrap interval. ``stat`` maps an array
    (B, n, ...) of resamples to (B,); an empty ``data`` gives NaNs."""
    import numpy as np

    data = np.asarray(data, dtype=float)
    n = data.shape[0]
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    boots = np.asarray(stat(data[idx]), dtype=float)
    est = float(np.asarray(stat(data[None]), dtype=float)[0])
    a = (1.0 - level) / 2.0
    return est, float(np.quantile(boots, a)), float(np.quantile(boots, 1.0 - a))


def ranking_verdict(steps: dict[str, Any], converged: dict[str, Any], max_steps: float,
                    n_boot: int = RANKING_BOOT, seed: int = RANKING_SEED) -> dict[str, Any]:
    """Steps per estimator and the paper's ranking, with 95 % paired bootstrap intervals.

    steps, converged: estimator name -> (n,) per-target arrays on the same targets. Per
    estimator: success rate; median steps over all targets with a target that did not
    converge counted as ``max_steps`` (censored); mean steps over the targets that every
    ranked estimator (r1, sr1, dfp, bfgs, those present) converged on ("common"; for an
    estimator outside the ranking, the common targets it converged on too). Per pair
    (a, b) of ``RANKING_PAIRS``: the differences a - b of both, and ``order``: "<" when
    the interval of the mean difference on common targets lies below 0, ">" above, "="
    when it contains 0. ``holds``: every pair "<".
    """
    import numpy as np

    names = list(steps)
    n = min(len(np.asarray(steps[k])) for k in names)
    S = {k: np.asarray(steps[k], dtype=float)[:n] for k in names}
    C = {k: np.asarray(converged[k], dtype=float)[:n] > 0.5 for k in names}
    cens = {k: np.where(C[k], S[k], float(max_steps)) for k in names}
    ranked = [k for k in PAPER_ORDER if k in names]
    common = np.all([C[k] for k in ranked], axis=0) if ranked else np.zeros(n, bool)
    med = lambda x: np.median(x, axis=-1)  # noqa: E731
    mean = lambda x: np.mean(x, axis=-1)  # noqa: E731
    per: dict[str, dict[str, Any]] = {}
    for k in names:
        # an estimator outside the ranking (e.g. the oracle): the common targets it converged on
        sel = common if k in ranked else common & C[k]
        per[k] = {
            "n_targets": n,
            "success": bootstrap_ci(mean, C[k].astype(float), n_boot, seed),
            "median_steps": bootstrap_ci(med, cens[k], n_boot, seed),
            "mean_steps_common": bootstrap_ci(mean, S[k][sel], n_boot, seed),
            "n_common": int(sel.sum()),
        }
    pairs = []
    for a, b in RANKING_PAIRS:
        if a not in names or b not in names:
            continue
        d_med = bootstrap_ci(lambda x: np.median(x[..., 0], axis=-1) - np.median(x[..., 1],
                                                                                   axis=-1),
                             np.stack([cens[a], cens[b]], axis=1), n_boot, seed)
        d_mean = bootstrap_ci(lambda x: np.mean(x[..., 0] - x[..., 1], axis=-1),
                              np.stack([S[a][common], S[b][common]], axis=1), n_boot, seed)
        order = "<" if d_mean[2] < 0 else (">" if d_mean[1] > 0 else "=")
        paper = PAPER_TABLE2[a][0] - PAPER_TABLE2[b][0]
        pairs.append({"a": a, "b": b, "d_median": d_med, "d_mean_common": d_mean,
                      "order": order, "paper": paper})
    holds = bool(pairs) and len(pairs) == len(RANKING_PAIRS) and all(
        p["order"] == "<" for p in pairs)
    return {"per_estimator": per, "pairs": pairs, "n_common": int(common.sum()),
            "holds": holds, "n_targets": n, "max_steps": float(max_steps)}


def _ci(t: tuple[float, float, float], spec: str = ".1f") -> str:
    est, lo, hi = t
    if math.isnan(est):
        return "-"
    return f"{format(est, spec)} [{format(lo, spec)}, {format(hi, spec)}]"


def _ranking_runs(client: Any, tc: ReportConfig) -> tuple[list[Any], str]:
    """The job runs of the newest paper_conditions sweep (within ``parent_run_ids`` /
    ``sweep_dir`` when given), oldest first, and where they came from."""
    from rodexp import tracking

    exp = client.get_experiment_by_name("deform")
    if exp is None:
        return [], "no deform experiment"
    flt = (f"tags.{tracking.TAG_KIND} = 'job' and attributes.status = 'FINISHED' and "
           f"tags.`{tracking.TAG_OVERRIDES}` LIKE '%experiment={RANKING_PRESET}%'")
    runs = list(client.search_runs([exp.experiment_id], flt, max_results=tc.max_runs,
                                   order_by=["attributes.start_time DESC"]))
    parents = list(tc.parent_run_ids)
    if tc.sweep_dir:
        parent = tracking.read_parent(Path(tc.sweep_dir).expanduser())
        if parent:
            parents.append(parent)
    if parents:
        runs = [r for r in runs if r.data.tags.get("mlflow.parentRunId") in parents]
        return _oldest_first(runs), "sweep(s) " + ", ".join(parents)
    if not runs:
        return [], f"no finished +experiment={RANKING_PRESET} job"
    parent = runs[0].data.tags.get("mlflow.parentRunId")
    runs = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent]
    return _oldest_first(runs), f"newest {RANKING_PRESET} sweep: parent run {parent}"


def _ranking_section(report: Any, tc: ReportConfig) -> tuple[str, dict[str, float]]:
    """Markdown of the ranking verdict and its metrics (see ``ranking_verdict``)."""
    import numpy as np

    runs, source = _ranking_runs(report.client, tc)
    if not runs:
        return (f"_Not available: {source}. Run `rodexp -m +experiment={RANKING_PRESET}` "
                "first._", {})
    groups = _group(runs, ["task.servo.jacobian_init.method"])
    text = [f"From {source}: {len(runs)} runs. Steps to converge per estimator over the "
            "same targets; 95 % intervals from a paired bootstrap over the targets "
            f"({RANKING_BOOT} resamples). Median: all targets, one that did not converge "
            "counts as task.servo.max_steps. Mean (common): over the targets that r1, sr1, dfp "
            "and bfgs all converged on (the oracle: those it converged on too). Time: "
            "median steps x 0.58 s, the paper's control period.", ""]
    metrics: dict[str, float] = {}
    rows_csv = []
    for (j0,), group in groups.items():
        steps, conv = {}, {}
        max_steps = 300.0
        for r in sorted(group, key=lambda r: _estimator_order((r.data.params.get(
                "estimator.name", ""),))):
            name = r.data.params.get("estimator.name", "?")
            hist = {}
            for key in ("target_steps", "target_converged"):
                h = sorted(report.client.get_metric_history(r.info.run_id, key),
                           key=lambda m: m.step)
                hist[key] = np.array([m.value for m in h])
            steps[name], conv[name] = hist["target_steps"], hist["target_converged"]
            max_steps = _num(_param(r, "task.servo.max_steps") or max_steps)
        v = ranking_verdict(steps, conv, max_steps)
        header = ["estimator", "success rate", "median steps", "time at 0.58 s/step (s)",
                  "mean steps (common)", "paper steps"]
        rows = []
        for name, p in v["per_estimator"].items():
            paper = PAPER_TABLE2.get(name, (float("nan"),))[0]
            rows.append([name, _ci(p["success"], ".2f"), _ci(p["median_steps"]),
                         f"{p['median_steps'][0] * PAPER_STEP_S:.1f}",
                         _ci(p["mean_steps_common"]), paper])
            rows_csv.append([j0, name, *p["success"], *p["median_steps"],
                             *p["mean_steps_common"]])
        prow = [[f"{p['a']} - {p['b']}", _ci(p["d_median"]), _ci(p["d_mean_common"]),
                 p["order"], p["paper"]] for p in v["pairs"]]
        verdict = ("holds" if v["holds"] else "does not hold")
        text += [f"### J0 from `{j0}` ({v['n_targets']} targets, {v['n_common']} converged by "
                 "all four)", "",
                 _md_table(header, rows, ["s", "s", "s", "s", "s", ".0f"]), "",
                 _md_table(["pair", "difference of median steps", "mean difference (common)",
                            "order", "paper"], prow, ["s", "s", "s", "s", "+.0f"]), "",
                 f"**Verdict (J0 {j0}): BFGS < DFP < SR1 < R1 {verdict}.** " + "; ".join(
                     f"{p['a']} {p['order']} {p['b']} by {p['d_mean_common'][0]:+.1f} steps "
                     f"[{p['d_mean_common'][1]:+.1f}, {p['d_mean_common'][2]:+.1f}] "
                     f"(paper {p['paper']:+.0f})" for p in v["pairs"]) + ".", ""]
        metrics[f"ranking_holds_{j0}"] = float(v["holds"])
    path = _write_csv(report.out / "ranking.csv",
                      ["jacobian_init", "estimator", "success", "success_lo", "success_hi",
                       "median_steps", "median_lo", "median_hi", "mean_common",
                       "mean_common_lo", "mean_common_hi"], rows_csv)
    report.files.append(path)
    return "\n".join(text), metrics
