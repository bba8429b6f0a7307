# @package _global_
# Fig. 8: ICP vs BoW vs iCLAP with Zernike moments.
defaults:
  - override /descriptor: zernike
  - override /methods: compare

figures:
  rates: null
  fig8:
    methods: [icp, bow/zernike, iclap/zernike]
    title: "Fig. 8: ICP vs BoW vs iCLAP, Zernike moments"
