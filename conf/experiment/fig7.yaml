# @package _global_
# Fig. 7: ICP vs BoW vs iCLAP with Tactile-SIFT.
defaults:
  - override /descriptor: tactile_sift
  - override /methods: compare

figures:
  rates: null
  fig7:
    methods: [icp, bow/tactile_sift, iclap/tactile_sift]
    title: "Fig. 7: ICP vs BoW vs iCLAP, Tactile-SIFT"
