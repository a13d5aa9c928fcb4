# A dataset of simulated shapes from seeded random gripper motions
# (rodexp/plugins/tasks/generate.py): <run_dir>/<filename>.npz + .json, logged as artifacts.
# Load with rodexp.data.load_dataset(path) -> (C, R, meta).
# Defaults: GenerateConfig (rodexp.plugins.tasks.generate), the one source;
# `rodexp task=generate --cfg job` prints the composed values.
defaults:
  - /schema/task/generate@_here_
  - _self_

# mode: targets (random targets reached in small steps) | walk (random walk)
# seed: null: the run's seed
# walks: independent motions solved together (batched); 1: one long motion,
                      # one solve at a time (a different sample; the datasets before batching)
