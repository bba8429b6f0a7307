# Config of experiments/active.py (Hydra): touch policies with the simulator in the loop.
#
#   python experiments/active.py                         # random, path, active; BoW, ICP, iCLAP; paper20
#   python experiments/active.py policy=active           # one policy
#   python experiments/active.py active.repeats=1 active.touches=10 'active.folds=[0]'   # a quick look
#
# The folds and fitted recognizers are those of experiments/recognize.py (leave one exploration out).
defaults:
  - dataset: paper20
  - descriptor: zernike
  - codebook: default
  - icp: default
  - methods: compare
  - _self_

policy: all             # random | path | active | all
seed: 0
device: cpu
dtype: float32
num_threads: null
progress: true
data_dir: ${oc.env:ICLAP_DATA_DIR,${oc.env:HOME,.}/.cache/iclap_torch}

bow:
  distance: l2

temperature: auto       # predict_proba temperature of every method (auto: calibrated on the training folds)

active:
  touches: 20           # contact readings per episode (rates at m = 1..touches)
  repeats: 3            # episodes per held-out exploration and policy
  seed: 0               # seed of the policies' streams
  folds: null           # held-out exploration indices (null: all)
  object_ids: null      # held-out objects (null: all)
  params: {}            # ActiveTouches keyword arguments, e.g. {criterion: entropy, warmup: 1, touch_evidence: null} (the old criterion);
                        # {criterion: surface, surfaces: train} (dense contact surfaces of each fold's training explorations);
                        # {criterion: probe, approach_mm: 15, max_travel_mm: 15} (guarded depth probes)
  touch_posterior: false  # also report "<method>+touches": the recognizer's posterior times the touches' likelihood

calibration:
  bins: 10
  threshold: 0.9        # the live stopping rule measured on the episodes

tensorboard:
  enabled: true

combine: null           # list of output folders of earlier runs (e.g. one per fold): write their combined outputs

hydra:
  run:
    dir: outputs/active/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/active/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
