# @package _global_
# Fig. 6: BoW (tactile only) with the four descriptors against touches.
defaults:
  - /descriptor@descriptors.tactile_sift: tactile_sift
  - /descriptor@descriptors.zernike: zernike
  - /descriptor@descriptors.hu: hu
  - /descriptor@descriptors.raw: raw
  - override /methods: bow_all

figures:
  rates: null
  fig6:
    methods: [bow/tactile_sift, bow/zernike, bow/hu, bow/raw]
    title: "Fig. 6: BoW (tactile only) with four descriptors"
