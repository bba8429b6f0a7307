# @package _global_
# Table I only: the main job's 13 methods (BoW and iCLAP with four descriptors, ICP, and the four
# label-geometry controls of methods/paper.yaml), no rate figures.
defaults:
  - /descriptor@descriptors.tactile_sift: tactile_sift
  - /descriptor@descriptors.zernike: zernike
  - /descriptor@descriptors.hu: hu
  - /descriptor@descriptors.raw: raw
  - override /methods: paper


figures:
  rates: null
confusion:
  enabled: false
