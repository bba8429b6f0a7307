# @package hydra.launcher
# Parallel jobs on this machine with hydra-joblib-launcher (installed with iclap-torch):
#   python experiments/recognize.py -m hydra/launcher=local_parallel descriptor=zernike,hu num_threads=1
# (or simply hydra/launcher=joblib with the plugin's defaults). Give every job one
# torch thread (num_threads=1) so that n_jobs jobs do not oversubscribe the cores.
defaults:
  - joblib

n_jobs: 2               # parallel jobs (-1: one per core)
backend: loky           # separate processes
prefer: processes
verbose: 0
