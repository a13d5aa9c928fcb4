# The paper's tables and figures from the runs in MLflow, ours beside the paper's
# (rodexp/plugins/tasks/report.py).   rodexp task=report
# Writes report.md, CSV tables and PNG figures to outputs/reports/<timestamp> (output_dir) and
# logs them as artifacts of the report's run (MLflow experiment "report").
# Which runs: sweep_dir or parent_run_ids (those sweeps' jobs), else filter (an MLflow filter,
# e.g. "tags.rodexp.sweep_id = '<id>'"), else selection: latest_sweep (per experiment the
# newest sweep, or the newest stand-alone run of each configuration if newer) | latest | all.
# Defaults: ReportConfig (rodexp.plugins.tasks.report), the one source;
# `rodexp task=report --cfg job` prints the composed values.
defaults:
  - /schema/task/report@_here_
  - _self_

# output_dir: "": ${paths.output_root}/reports/<timestamp>
# tracking_uri: "": the same store as this run (MLFLOW_TRACKING_URI or outputs/mlflow.db)
