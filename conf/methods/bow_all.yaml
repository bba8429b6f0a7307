# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}}.
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# Drop one from the command line with e.g. `~methods.icp`.
# BoW with all four descriptors (Fig. 6); needs descriptors.<name> (see experiment/fig6.yaml).
bow_tactile_sift:
  name: bow/${descriptors.tactile_sift.name}
  estimator:
    _target_: iclap_torch.recognizers.BoWRecognizer
    _convert_: all
    descriptor: ${descriptors.tactile_sift.name}
    descriptor_params: ${descriptors.tactile_sift.params}
    k: ${codebook.k}
    distance: ${bow.distance}
    n_init: ${codebook.n_init}
    standardize: ${codebook.standardize}
    seed: ${codebook.seed}
bow_zernike:
  name: bow/${descriptors.zernike.name}
  estimator:
    _target_: iclap_torch.recognizers.BoWRecognizer
    _convert_: all
    descriptor: ${descriptors.zernike.name}
    descriptor_params: ${descriptors.zernike.params}
    k: ${codebook.k}
    distance: ${bow.distance}
    n_init: ${codebook.n_init}
    standardize: ${codebook.standardize}
    seed: ${codebook.seed}
bow_hu:
  name: bow/${descriptors.hu.name}
  estimator:
    _target_: iclap_torch.recognizers.BoWRecognizer
    _convert_: all
    descriptor: ${descriptors.hu.name}
    descriptor_params: ${descriptors.hu.params}
    k: ${codebook.k}
    distance: ${bow.distance}
    n_init: ${codebook.n_init}
    standardize: ${codebook.standardize}
    seed: ${codebook.seed}
bow_raw:
  name: bow/${descriptors.raw.name}
  estimator:
    _target_: iclap_torch.recognizers.BoWRecognizer
    _convert_: all
    descriptor: ${descriptors.raw.name}
    descriptor_params: ${descriptors.raw.params}
    k: ${codebook.k}
    distance: ${bow.distance}
    n_init: ${codebook.n_init}
    standardize: ${codebook.standardize}
    seed: ${codebook.seed}
