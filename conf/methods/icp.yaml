# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}}.
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# Drop one from the command line with e.g. `~methods.icp`.
# Kinesthetic only.
icp:
  name: icp
  estimator:
    _target_: iclap_torch.recognizers.ICPRecognizer
    transform: ${icp.transform}
    init: ${icp.init}
    n_hypotheses: ${icp.n_hypotheses}
    max_iterations: ${icp.max_iterations}
    tolerance: ${icp.tolerance}
    relative_tolerance: ${icp.relative_tolerance}
    device: ${device}
    dtype: ${dtype}
