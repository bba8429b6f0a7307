# @package hydra.launcher
# Sweep jobs as Ray tasks on a running Ray cluster (started with `ray start --head`, see
# docs/experiments.md#ray for tokens, addresses and how code and data reach the workers):
#   python experiments/recognize.py -m hydra/launcher=ray_cluster hydra.launcher.ray.init.address=HOST:6379 \
#       descriptor=tactile_sift,zernike,hu,raw
# Job folders go under hydra.sweep.dir, an absolute path of the submitting machine: the
# workers must see it (shared storage) or the outputs stay on the nodes that ran the jobs.
# One machine on loopback only (as CI runs it): RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 in the environment
# of both `ray start --head --node-ip-address=127.0.0.1` and the sweep (docs/experiments.md#ray).
# Named ray_cluster so that it cannot shadow the plugin's own `ray` config, which it extends.
defaults:
  - ray

ray:
  init:
    address: auto                 # auto: the cluster this machine belongs to (RAY_ADDRESS or the last `ray start`)
    object_store_memory: null     # Ray refuses one when joining a cluster (the plugin would pass 75 MB)
    runtime_env:
      env_vars:
        OMP_WAIT_POLICY: PASSIVE  # in every worker before torch loads: idle OpenMP threads sleep
  remote:
    num_cpus: 2                   # cores per job (= its torch threads with num_threads=auto)
    num_gpus: 0                   # 1 (and device=cuda) for GPU jobs
    max_retries: 0                # a job whose worker dies fails, with that error; >0: Ray reruns it
