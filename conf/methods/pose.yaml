# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}},
# composed from the one-recognizer templates in conf/method/ (bow, icp, iclap).
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# Drop one from the command line with e.g. `~methods.bow`.
# The pose prior (ICPRecognizer/ICLAPRecognizer pose_prior_mm="auto"): BoW, ICP and iCLAP as the paper
# has them, and ICP and iCLAP with the prior chosen per fold on the training data (same draws, same
# codebooks), so that the paired differences answer what the prior adds.
defaults:
  - /method@bow: bow
  - /method@icp: icp
  - /method@icp_pose: icp
  - /method@iclap: iclap
  - /method@iclap_pose: iclap
  - _self_

icp_pose:
  name: icp-pose
  estimator: {pose_prior_mm: auto}
iclap_pose:
  name: iclap-pose/${.descriptor.name}
  estimator: {pose_prior_mm: auto}
