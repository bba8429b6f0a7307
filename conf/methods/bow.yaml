# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}}.
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# Drop one from the command line with e.g. `~methods.icp`.
# Tactile only.
bow:
  name: bow/${descriptor.name}
  estimator:
    _target_: iclap_torch.recognizers.BoWRecognizer
    _convert_: all
    descriptor: ${descriptor.name}
    descriptor_params: ${descriptor.params}
    k: ${codebook.k}
    distance: ${bow.distance}
    n_init: ${codebook.n_init}
    standardize: ${codebook.standardize}
    seed: ${codebook.seed}
