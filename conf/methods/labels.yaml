# Recognizers of the run: {key: {name: method name in results, estimator: _target_ config}},
# composed from the one-recognizer templates in conf/method/ (icp, iclap).
# Method names: bow/<descriptor>, icp, iclap/<descriptor> (iclap_torch.evaluation.naming).
# Drop one from the command line with e.g. `~methods.icp`.
# Label geometries (issue 12): ICP, iCLAP with the paper's index labels, with ordered labels and with
# PCA label coordinates, all with the selected descriptor (same draws, same codebooks).
defaults:
  - /method@icp: icp
  - /method@iclap: iclap
  - /method@iclap_ordered: iclap
  - /method@iclap_pca: iclap
  - _self_

iclap_ordered:
  name: iclap-ordered/${.descriptor.name}
  estimator: {labels: ordered, label_ordering: "${labels.ordering}"}
iclap_pca:
  name: iclap-pca/${.descriptor.name}
  estimator: {labels: pca, label_dim: "${labels.dim}"}
