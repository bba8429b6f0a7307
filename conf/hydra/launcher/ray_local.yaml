# @package hydra.launcher
# Sweep jobs as Ray tasks on a Ray instance that the sweep starts on this machine
# (loopback only, no dashboard) and that stops when the sweep ends:
#   pip install -e ".[launchers]"                 # hydra-ray-launcher, ray
#   python experiments/recognize.py -m hydra/launcher=ray_local descriptor=zernike,hu
# Every job gets ray.remote.num_cpus cores and as many torch threads (num_threads=auto),
# set in the job's own worker process. Named ray_local so that it cannot shadow the
# plugin's own `ray` config, which it extends. See docs/experiments.md#ray.
defaults:
  - ray
  - /hydra/callbacks: ray_loopback   # RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 here: Ray keeps 127.0.0.1 (experiments/launch_callbacks.py)

ray:
  init:
    address: local                # always a new instance (null would join a `ray start` one of this machine)
    num_cpus: null                # cores Ray may use here (null: all of this machine's)
    num_gpus: 0                   # GPUs Ray may use here
    include_dashboard: false
    _node_ip_address: 127.0.0.1   # with the callback above: every Ray server listens on 127.0.0.1 only
    runtime_env:
      env_vars:
        OMP_WAIT_POLICY: PASSIVE  # in every worker before torch loads: idle OpenMP threads sleep
  remote:
    num_cpus: 1                   # cores per job (= its torch threads with num_threads=auto)
    num_gpus: 0                   # 1 (and device=cuda) for GPU jobs
    max_retries: 0                # a job whose worker dies fails, with that error; >0: Ray reruns it
