# The ICP recognizer (kinesthetic only): the template that the methods/ presets compose.
name: icp
estimator:
  _target_: iclap_torch.recognizers.ICPRecognizer
  transform: ${icp.transform}
  init: ${icp.init}
  n_hypotheses: ${icp.n_hypotheses}
  max_iterations: ${icp.max_iterations}
  tolerance: ${icp.tolerance}
  relative_tolerance: ${icp.relative_tolerance}
  pose_prior_mm: ${icp.pose_prior_mm}
  device: ${device}
  dtype: ${dtype}
