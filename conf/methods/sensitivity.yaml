# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}},
# composed from the one-recognizer templates in conf/method/ (bow, icp, iclap).
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# The sensitivity study: ICP, BoW and iCLAP with Tactile-SIFT and Zernike moments;
# needs descriptors.<name> (see experiment/sensitivity.yaml). Add entries to compare more methods,
# drop one with e.g. `~methods.bow_tactile_sift`.
defaults:
  - /method@bow_tactile_sift: bow
  - /method@bow_zernike: bow
  - /method@icp: icp
  - /method@iclap_tactile_sift: iclap
  - /method@iclap_zernike: iclap
  - _self_

bow_tactile_sift: {descriptor: "${descriptors.tactile_sift}"}
bow_zernike: {descriptor: "${descriptors.zernike}"}
iclap_tactile_sift: {descriptor: "${descriptors.tactile_sift}"}
iclap_zernike: {descriptor: "${descriptors.zernike}"}
