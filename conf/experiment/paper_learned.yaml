# @package _global_
# experiment=paper plus, beyond the paper, the rows iclap/learned: iCLAP with a tactile encoder,
# codebook and word embedding trained in each fold's fit on that fold's training explorations only
# (iclap_torch.recognizers.LearnedICLAPRecognizer; docs/learned.md), on the same worlds, folds and
# draws as the paper's rows, so its paired differences are in differences.md.
# It trains one model per fold and world (5 x 3 fits), so it takes far longer than experiment=paper.
#   python experiments/recognize.py experiment=paper_learned
# Training settings are the estimator's defaults; override e.g. +methods.iclap_learned.estimator.steps=150
# (with a +: the template does not list the estimator's training keys).
defaults:
  - paper
  - _self_

publish_dir: ${hydra:runtime.cwd}/results/paper_learned

figures:
  learned:
    methods: [icp, iclap/zernike, iclap/tactile_sift, iclap/learned]
    title: "Learned word embedding vs the paper's iCLAP and ICP"

methods:
  iclap_learned:
    name: iclap/learned
    estimator:
      _target_: iclap_torch.recognizers.LearnedICLAPRecognizer
      _convert_: all
      k: ${codebook.k}
      transform: ${icp.transform}
      init: ${icp.init}
      n_hypotheses: ${icp.n_hypotheses}
      max_iterations: ${icp.max_iterations}
      tolerance: ${icp.tolerance}
      relative_tolerance: ${icp.relative_tolerance}
      seed: ${codebook.seed}
      device: ${device}
      dtype: ${dtype}
