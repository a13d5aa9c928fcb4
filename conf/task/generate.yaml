# A dataset of simulated shapes from seeded random gripper motions
# (rodexp/plugins/tasks/generate.py): <run_dir>/<filename>.npz + .json, logged as artifacts.
# Load with rodexp.plugins.backends.sim.dataset.load_dataset(path) -> (C, R, meta).
name: generate
n_samples: 40000
mode: targets         # targets (random targets reached in small steps) | walk (random walk)
step_m: 0.01
step_rad: 0.05
seed: null            # null: the run's seed
walks: 64             # independent motions solved together (batched); 1: one long motion,
                      # one solve at a time (a different sample; the datasets before batching)
filename: dataset
progress: true
