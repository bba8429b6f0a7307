# @package hydra.launcher
# One SLURM job per sweep job with the Submitit launcher:
#   pip install "iclap-torch[launchers]"      # hydra-submitit-launcher
#   python experiments/recognize.py -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#       descriptor=tactile_sift,zernike,hu,raw codebook.k=10,25,50,100
# Needs a file system shared between the login node and the compute nodes
# (the sweep folder and data_dir). Every field can be overridden on the command line.
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 4
gpus_per_node: 0        # set 1 (and device=cuda) for GPU nodes
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null
account: null
array_parallelism: 64   # jobs of the array that may run at once
setup: []               # shell lines run before each job, e.g. ["module load cuda", "source .venv/bin/activate"]
