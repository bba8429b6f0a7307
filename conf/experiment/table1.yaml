# @package _global_
# Table I only: all nine methods (BoW and iCLAP with four descriptors, ICP), no rate figures.
defaults:
  - /descriptor@descriptors.tactile_sift: tactile_sift
  - /descriptor@descriptors.zernike: zernike
  - /descriptor@descriptors.hu: hu
  - /descriptor@descriptors.raw: raw
  - override /methods: paper

# Lighter than the protocol's default of 10 repeats so that the whole study runs in
# minutes on 2 CPU cores (see docs/experiments.md for timings); eval.repeats=10 for the full one.
eval:
  repeats: 3

figures:
  rates: null
confusion:
  enabled: false
