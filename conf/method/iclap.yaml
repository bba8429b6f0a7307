# One iCLAP recognizer (tactile + kinesthetic): the template that the methods/ presets compose,
#   defaults: [/method@iclap_hu: iclap]   then   iclap_hu: {descriptor: "${descriptors.hu}"}
# descriptor: the {name, params} config of its descriptor (default: the run's `descriptor`).
name: iclap/${.descriptor.name}
descriptor: ${descriptor}
estimator:
  _target_: iclap_torch.recognizers.ICLAPRecognizer
  _convert_: all
  descriptor: ${..descriptor.name}
  descriptor_params: ${..descriptor.params}
  k: ${codebook.k}
  label_scale: ${icp.label_scale}
  transform: ${icp.transform}
  init: ${icp.init}
  n_hypotheses: ${icp.n_hypotheses}
  max_iterations: ${icp.max_iterations}
  tolerance: ${icp.tolerance}
  relative_tolerance: ${icp.relative_tolerance}
  pose_prior_mm: ${icp.pose_prior_mm}
  n_init: ${codebook.n_init}
  standardize: ${codebook.standardize}
  seed: ${codebook.seed}
  device: ${device}
  dtype: ${dtype}
