# @package _global_
# When does fusion pay? ICP, BoW and iCLAP (Tactile-SIFT, Zernike) against the kinesthetic
# position error and the placement jitter, over several independent simulated worlds.
#   python experiments/recognize.py experiment=sensitivity
# Writes sensitivity.csv, sensitivity_differences.csv, sensitivity.png and TensorBoard scalars
# into the run folder (and copies them to results/sensitivity/). See docs/experiments.md.
defaults:
  - /descriptor@descriptors.tactile_sift: tactile_sift
  - /descriptor@descriptors.zernike: zernike
  - override /methods: sensitivity

publish_dir: ${hydra:runtime.cwd}/results/sensitivity

eval:
  touches: [5, 10, 20]
  repeats: 5

dataset:
  exploration:
    position_noise_mm: 0.0        # the sweep adds the position noise itself (sensitivity.position_noise_mm)

sensitivity:
  # design: cross = the noise sweep at base_placement plus the placement sweep at base_noise_mm;
  #         full = every (noise, placement) pair
  design: cross
  position_noise_mm: [0.0, 0.5, 1.0, 2.0, 4.0]   # per-touch arm position noise, std per axis, mm
  placement: [[0.0, 0.0], [3.0, 5.0], [10.0, 20.0]]   # [offset radius mm, rotation about the vertical deg]
  base_noise_mm: 0.5
  base_placement: [3.0, 5.0]
  seeds: [0, 1]                   # independent simulated worlds per condition
  figure_touches: [5, 10, 20]
  n_jobs: -1                      # (condition, world, fold) tasks in one pool of processes (-1 = one per core); 1 = in this process

figures:
  rates: null
confusion:
  enabled: false
tensorboard:
  embedding: false
  confusion: false
