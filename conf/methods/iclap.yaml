# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}}.
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# Drop one from the command line with e.g. `~methods.icp`.
# iCLAP only.
iclap:
  name: iclap/${descriptor.name}
  estimator:
    _target_: iclap_torch.recognizers.ICLAPRecognizer
    _convert_: all
    descriptor: ${descriptor.name}
    descriptor_params: ${descriptor.params}
    k: ${codebook.k}
    label_scale: ${icp.label_scale}
    transform: ${icp.transform}
    init: ${icp.init}
    n_hypotheses: ${icp.n_hypotheses}
    max_iterations: ${icp.max_iterations}
    tolerance: ${icp.tolerance}
    relative_tolerance: ${icp.relative_tolerance}
    n_init: ${codebook.n_init}
    standardize: ${codebook.standardize}
    seed: ${codebook.seed}
    device: ${device}
    dtype: ${dtype}
