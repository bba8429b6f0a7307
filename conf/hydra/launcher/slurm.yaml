# @package hydra.launcher
# One SLURM array job per sweep (Submitit launcher), one array task per sweep job:
#   pip install -e ".[launchers]"                 # hydra-submitit-launcher
#   python experiments/recognize.py -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#       hydra.launcher.account=mylab descriptor=tactile_sift,zernike,hu,raw codebook.k=10,25,50,100
# Needs a file system shared between the login node and the compute nodes (the sweep
# folder, an absolute path, and data_dir). Every job gets cpus_per_task cores and as many
# torch threads (num_threads=auto). Logs: <sweep dir>/.submitit/<job id>/. Every field can be
# overridden on the command line. Extends the plugin's `submitit_slurm`. See docs/experiments.md#slurm.
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 4        # cores per job (= its torch threads with num_threads=auto)
gpus_per_node: null     # e.g. 1 (and device=cuda) for GPU nodes; null: no --gpus-per-node line
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null         # e.g. cpu
account: null           # e.g. mylab
array_parallelism: 64   # jobs of the array that may run at once
setup:                  # shell lines run before each job (in the sbatch script)
  - export OMP_WAIT_POLICY=PASSIVE     # before torch loads: idle OpenMP threads sleep
  # - module load cuda
  # - source /shared/venvs/iclap/bin/activate
