# @package hydra.launcher
# Sweep jobs as Ray tasks on a running Ray cluster (or a local one):
#   pip install "iclap-torch[launchers]"      # hydra-ray-launcher
#   ray start --head                          # or connect to an existing cluster
#   python experiments/recognize.py -m hydra/launcher=ray descriptor=tactile_sift,zernike,hu,raw
# Every node needs the package installed and the same data_dir (or set dataset=recorded
# with a path on shared storage).
defaults:
  - ray

ray:
  init:
    address: auto       # null starts a local Ray instance instead of joining a cluster
  remote:
    num_cpus: 2         # cores per sweep job
    num_gpus: 0         # set 1 (and device=cuda) for GPU jobs
