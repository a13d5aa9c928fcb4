"""The Hydra entry point: ``rodexp`` and ``python -m rodexp``.

    rodexp                                   # the default task (deform) on the simulator
    rodexp estimator=sr1 controller.H=8      # overrides
    rodexp -m seed=0,1,2 hydra/launcher=joblib   # a sweep, jobs in parallel
    rodexp --list                            # what is registered, by kind
    rodexp --recover RUN_DIR                 # after a SIGKILL: upload what MLflow lacks

Before anything runs, every selected plugin's parameters are checked against its schema, and
the top-level keys against the primary config's (``+estimatr=bfgs`` is refused like any other
unknown key), so a mistyped key fails at once with its name and the allowed ones. Such a
user error (also an unreachable tracking store, or a model or dataset that does not fit the
run) prints one ``[rodexp] config error: ...`` line and exits with status 2 (1 for an error
raised inside the task, whose traceback is in the run folder's ``error.txt``); the full
traceback is printed with ``HYDRA_FULL_ERROR=1``. Ctrl-C ends a run as KILLED within about
2 s (exit status 130).

In a multirun a job that raises is marked FAILED in MLflow and the other jobs go on; the
command then exits with status 1. ``optimize_metric`` (a summary metric's name or an
arithmetic expression of them, :mod:`rodexp.objective`; e.g. in an Optuna sweep, see
docs/sweeps.md) makes each job return a float instead of the summary dict (a failed job or a
non-finite value raises: a failed Optuna trial).
"""

from __future__ import annotations

import contextlib
import difflib
import os
import signal
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from rodexp import registry
from rodexp.interfaces import RodexpError
from rodexp.objective import objective

GROUPS = registry.KINDS
#: top-level keys besides the plugin groups (the rest of conf/config.yaml is added to these)
OTHER_TOP_LEVEL = ("paths", "seed", "optimize_metric")
#: errors that are the user's to fix: one clear line, no traceback (HYDRA_FULL_ERROR=1: all)
USER_ERRORS = (registry.RegistryError, registry.PluginConfigError, RodexpError)


def _full_error() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR", "") not in ("", "0")


@contextlib.contextmanager
def exit_on_user_error(prefix: str = "config error", code: int = 2):
    """Turn a :data:`USER_ERRORS` exception into ``[rodexp] <prefix>: <message>`` on stderr
    and ``SystemExit(code)`` (Hydra prints no traceback for it); re-raised unchanged with
    ``HYDRA_FULL_ERROR=1``."""
    try:
        yield
    except USER_ERRORS as exc:
        print(f"[rodexp] {prefix}: {exc}", file=sys.stderr, flush=True)
        if _full_error():
            raise
        raise SystemExit(code) from None


def conf_dir() -> str:
    """Absolute path of the packaged configs (works editable, as a wheel, from any cwd).

    Also registers the config nodes of plugins without a YAML file (once), so that a
    ``hydra.compose`` on this folder (a notebook, a test) sees every plugin as the command
    line does."""
    _register_plugin_configs()
    return str(Path(str(resources.files("rodexp.conf"))).resolve())


def _register_plugin_configs() -> None:
    """Store every registered plugin's schema in Hydra's ConfigStore: the dataclass is the one
    source of its defaults.

    * ``schema/<kind>/<name>``: the ``Config`` dataclass's defaults (nested blocks included)
      plus ``name``. A plugin's YAML (``conf/<kind>/<name>.yaml``) starts from it with
      ``defaults: [/schema/<kind>/<name>@_here_, _self_]`` and carries comments only.
    * ``<kind>/<name>``, for plugins without a YAML (third-party packages, the planners): the
      same node, so that ``kind=name`` selects them.
    The nodes are plain (untyped) mappings: values are checked when the job validates its
    config (``registry.validate_params``), with errors that name the key and what is allowed.

    **Lazily:** what is stored is every plugin's *name* (from the entry points: no import);
    a node is built, importing its plugin's module, only when Hydra loads it, that is for the
    options a job selects (:mod:`rodexp.schema_nodes`). Plugins registered later
    (``registry.register``) are stored at the next call, and unregistered ones removed."""
    from hydra.core.config_store import ConfigStore

    from rodexp.schema_nodes import LazyConfigNode

    repo = ConfigStore.instance().repo
    root = Path(str(resources.files("rodexp.conf"))).resolve()
    live = {kind: set(registry.available(kind)) for kind in GROUPS}
    for kind in GROUPS:
        # what is stored is read from the store itself (no second record of it)
        for group in (repo.get("schema", {}).get(kind, {}), repo.get(kind, {})):
            for entry in [e for e in group.values() if isinstance(e, LazyConfigNode)]:
                if entry.__dict__["_plugin"] not in live[kind]:  # unregistered since
                    del group[entry.name]
        for name in live[kind]:
            groups = [f"schema/{kind}"]
            if not (root / kind / f"{name}.yaml").exists():
                groups.append(kind)
            for group in groups:
                d = repo
                for part in group.split("/"):
                    d = d.setdefault(part, {})
                if f"{name}.yaml" not in d:
                    d[f"{name}.yaml"] = LazyConfigNode(kind, name, group)


def top_level_keys() -> list[str]:
    """The keys a config may have at its top: the plugin groups, ``paths``, ``seed``,
    ``optimize_metric`` and whatever else ``conf/config.yaml`` defines."""
    import yaml

    keys = set(GROUPS) | set(OTHER_TOP_LEVEL)
    try:
        primary = yaml.safe_load((Path(conf_dir()) / "config.yaml").read_text()) or {}
        keys |= {k for k in primary if k not in ("defaults", "hydra")}
    except (OSError, yaml.YAMLError):  # pragma: no cover - packaged configs are readable
        pass
    return sorted(keys)


def _check_top_level(cfg: Any) -> None:
    allowed = top_level_keys()
    unknown = [str(k) for k in cfg.keys() if str(k) not in allowed]
    if unknown:
        parts = []
        for key in unknown:
            hint = difflib.get_close_matches(key, allowed, n=1)
            parts.append(f"{key!r}" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        raise registry.PluginConfigError(
            f"unknown top-level key {', '.join(parts)}; allowed: {', '.join(allowed)} "
            "(a plugin is chosen with GROUP=NAME, e.g. estimator=bfgs; a preset with "
            "+experiment=NAME)")
    seed = cfg.get("seed", 0)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise registry.PluginConfigError(
            f"seed must be an integer (seed=0, seed=1, or a sweep seed=0,1,2), got {seed!r}")
    expr = cfg.get("optimize_metric")
    if expr is not None and not isinstance(expr, str):
        raise registry.PluginConfigError(
            f"optimize_metric must be a summary metric's name or an expression of them "
            f"(e.g. 'steps + 300 * (1 - success_rate)'), or null; got {expr!r}")


def validate(cfg: Any) -> dict[str, Any]:
    """Check the top-level keys and every selected plugin's params against its schema; return
    the Config objects."""
    _check_top_level(cfg)
    out = {}
    for kind in GROUPS:
        node = cfg.get(kind)
        if node is None:
            continue
        params = registry._plain(node)
        if not isinstance(params, dict) or "name" not in params:
            raise registry.PluginConfigError(
                f"config group {kind!r} must select a plugin (a mapping with a 'name' key); "
                f"registered: {', '.join(registry.available(kind))}"
            )
        name = params.pop("name")
        out[kind] = registry.validate_params(kind, name, params)
    return out


#: the MLflow helper process that ``main`` started for the one job it runs (taken by run())
_HELPER: list = []


def run(cfg: Any) -> dict[str, float]:
    """Run one job: validate, open its MLflow run, run the task, close the run."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from rodexp import tracking

    hc = HydraConfig.get() if HydraConfig.initialized() else None
    multirun = hc is not None and hc.mode == RunMode.MULTIRUN
    run_dir = Path(hc.runtime.output_dir) if hc is not None else tracking.output_root(cfg) / "run"
    helper = _HELPER.pop() if _HELPER and not multirun else None
    try:
        validate(cfg)
        from rodexp.seeding import apply_run_seed

        apply_run_seed(cfg)  # seed=k shifts every seed of the run (rodexp/seeding.py)
        tracker = tracking.start_run(cfg, run_dir, hc, sink=helper)
    except USER_ERRORS as exc:
        if helper is not None:
            helper.close()
        prefix = "tracking error" if isinstance(exc, tracking.TrackingStoreError) \
            else "config error"
        if not multirun or _full_error():
            with exit_on_user_error(prefix):
                raise
        # a sweep goes on with its other jobs; the parent counts this one as failed
        print(f"[rodexp] {prefix}: {exc}", file=sys.stderr, flush=True)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / tracking.CONFIG_ERROR_FILE).write_text(f"{prefix}: {exc}\n")
        print(f"[rodexp] job #{hc.job.num} not run; the other jobs go on", file=sys.stderr,
              flush=True)
        return {"status": "FAILED", "error": f"{type(exc).__name__}: {exc}"}
    except BaseException:
        if helper is not None:  # nothing was queued that the job waits for
            helper.close()
        raise
    print(f"[rodexp] task {cfg.task.name}: run folder {run_dir}", flush=True)
    tracker.announce()  # the MLflow run's line: now, or once the helper created the run
    previous = signal.getsignal(signal.SIGTERM)

    def _on_sigterm(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt("SIGTERM")

    try:
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (some launchers)
        previous = None
    status = "FAILED"
    failure: Exception | None = None
    try:
        ctx = tracking.RunContext(cfg, run_dir, tracker,
                                  overrides=list(hc.overrides.task) if hc is not None else [])
        task = ctx.create("task")
        summary = task.run(ctx) or {}
        ctx.log_metrics({k: v for k, v in summary.items() if _is_number(v)})
        status = "FINISHED"
    except KeyboardInterrupt as exc:
        status = "KILLED"
        tracking.failure_artifact(tracker, exc)
        raise
    except Exception as exc:
        tracking.failure_artifact(tracker, exc)
        failure = exc  # a sweep goes on with its other jobs (Hydra would stop after the batch)
    except BaseException as exc:
        tracking.failure_artifact(tracker, exc)
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        tracker.terminate(status)
        if tracker.run_id is not None:
            print(f"[rodexp] run {tracker.run_id} {status}", flush=True)
    if failure is not None:
        if not multirun:
            if isinstance(failure, USER_ERRORS) and not _full_error():
                print(f"[rodexp] error: {failure}\n[rodexp] (traceback in "
                      f"{run_dir / 'error.txt'}; HYDRA_FULL_ERROR=1 prints it)",
                      file=sys.stderr, flush=True)
                raise SystemExit(1)
            raise failure
        import traceback

        if not isinstance(failure, USER_ERRORS) or _full_error():
            traceback.print_exception(failure, file=sys.stderr)
        print(f"[rodexp] job #{hc.job.num} FAILED ({type(failure).__name__}: {failure}); "
              "the other jobs go on", file=sys.stderr, flush=True)
        return {"status": "FAILED", "error": f"{type(failure).__name__}: {failure}"}
    if tracker.run_id is None:  # the store never created the run (terminate said why)
        with exit_on_user_error("tracking error"):
            raise tracking.TrackingStoreError(
                f"MLflow tracking store {tracker.uri}: no run was created "
                f"({tracker.create_error or 'no answer in time'}); the job ran and its record "
                f"is in {run_dir}")
    _print_summary(cfg, summary, run_dir, tracker)
    return summary


def _is_number(v: Any) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def _print_summary(cfg: Any, summary: dict, run_dir: Path, tracker: Any) -> None:
    items = ", ".join(
        f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in summary.items()
    )
    from rodexp import tracking

    ui = tracking.ui_address(tracker.uri, tracker.experiment_id, tracker.run_id)
    print(f"[rodexp] {cfg.task.name}: {items}\n[rodexp] browse: {ui}", flush=True)


def _list(argv: list[str]) -> int:
    kinds = [a for a in argv if not a.startswith("-")] or list(registry.KINDS)
    for kind in kinds:
        print(f"{kind}:")
        for name in registry.available(kind):
            print(f"  {name:<18} {registry.get_spec(kind, name).source}")
    return 0


def _fast_exit(code: int) -> None:
    """End the process now, after the run was closed (its record written, MLflow flushed
    within its budget): flush the log handlers and stdio, then ``os._exit``. Tearing down an
    interpreter that loaded torch, OpenCV and MLflow takes a second or more, which an
    interrupted run should not wait for."""
    import logging

    from rodexp import tracking

    try:
        tracking.close_open_parents(timeout_s=1.0)  # a sweep's parent: not left RUNNING
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(code)


def moved_key_hint(argv: list[str]) -> str:
    """Where the loop's settings went: in ``deform`` (the default task), ``task.max_steps`` is
    ``task.servo.max_steps`` since it nests the loop's ``ServoConfig``. Empty when no override
    uses an old name or another task is chosen (``landscape`` and ``validate_jacobian`` keep
    some of these keys at task level)."""
    import dataclasses

    from rodexp.loop import ServoConfig

    moved = {f.name for f in dataclasses.fields(ServoConfig)} - {"tol"}
    tasks = [a.split("=", 1)[1] for a in argv if a.split("=", 1)[0].lstrip("+~") == "task"]
    if any(t != "deform" for t in tasks):
        return ""
    old = []
    for arg in argv:
        key = arg.split("=", 1)[0].lstrip("+~")
        parts = key.split(".")
        if len(parts) >= 2 and parts[0] == "task" and parts[1] in moved:
            old.append(key)
    if not old:
        return ""
    new = ", ".join(k.replace("task.", "task.servo.", 1) for k in old)
    return f"the deform task's loop settings are under task.servo: {', '.join(old)} is now {new}"


def _start_helper(argv: list[str]) -> None:
    """Take (or start) MLflow's helper process for the one job of ``argv``, before Hydra
    composes it (:mod:`rodexp.tracking.sink`, :mod:`rodexp.tracking.spawn`)."""
    from rodexp.tracking.sink import ProcessSink

    _HELPER.clear()
    with exit_on_user_error():
        try:
            helper = ProcessSink.for_command(argv)
        except ValueError as exc:  # a bad RODEXP_MLFLOW_PROCESS
            raise registry.PluginConfigError(str(exc)) from None
        except OSError as exc:  # cannot start a process: MLflow's client here, as always
            print(f"[rodexp] warning: cannot start the MLflow helper process ({exc}); "
                  "this process sends the run's records", file=sys.stderr, flush=True)
            helper = None
    if helper is not None:
        _HELPER.append(helper)


def main(argv: list[str] | None = None) -> Any:
    """The ``rodexp`` command (``argv`` None: ``sys.argv``). After Ctrl-C the command exits
    with status 130 at once (``os._exit``, see :func:`_fast_exit`); called with ``argv`` from
    Python it raises ``SystemExit(130)`` instead."""
    from_command_line = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("--list", "list"):
        return _list(argv[1:])
    _start_helper(argv)  # first: MLflow's import in the helper overlaps all that follows
    try:
        return _main(argv, from_command_line)
    finally:
        while _HELPER:  # not taken by a job (a config error, a multirun, --cfg ...)
            _HELPER.pop().close()


def _main(argv: list[str], from_command_line: bool) -> Any:
    import hydra

    if argv and argv[0] == "--recover":
        from rodexp.recovery import recover

        if len(argv) != 2:
            print("usage: rodexp --recover RUN_DIR | SWEEP_DIR", file=sys.stderr)
            return 2
        with exit_on_user_error("recover"):
            print(recover(argv[1]))
        return 0
    _register_plugin_configs()

    @hydra.main(version_base="1.3", config_path=conf_dir(), config_name="config")
    def _app(cfg: Any) -> Any:
        return objective(cfg, run(cfg))

    from rodexp import tracking

    # @hydra.main takes its overrides from sys.argv only (it has no argv parameter). From the
    # command line ``argv`` is sys.argv[1:] already, so this changes nothing; called from
    # Python (main([...]): tests, notebooks) it hands ``argv`` to Hydra, and sys.argv is
    # restored afterwards.
    saved_argv = sys.argv
    sys.argv = [sys.argv[0] if sys.argv else "rodexp", *argv]
    tracking.LAST_SWEEP.clear()
    try:
        result = _app()
    except SystemExit as exc:
        hint = moved_key_hint(argv) if exc.code == 1 else ""  # Hydra's compose error
        if hint:
            print(f"[rodexp] {hint}", file=sys.stderr, flush=True)
        raise
    except KeyboardInterrupt:
        if _full_error():
            raise
        print("[rodexp] interrupted", file=sys.stderr, flush=True)
        if from_command_line:
            _fast_exit(130)
        raise SystemExit(130) from None
    finally:
        if not from_command_line:
            sys.argv = saved_argv
    if tracking.LAST_SWEEP.get("n_failed"):
        raise SystemExit(1)  # a multirun with failed jobs (all jobs ran; see the parent run)
    return result


if __name__ == "__main__":  # pragma: no cover
    main()
