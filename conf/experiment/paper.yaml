# @package _global_
# The paper's whole study in one run on simulated paper20:
# BoW with Tactile-SIFT, Zernike, Hu and raw moments, ICP, and iCLAP with all four
# descriptors, plus the label-geometry controls (iclap-ordered, iclap-pca) with Tactile-SIFT and
# Zernike; writes Fig. 6, Fig. 7, Fig. 8 and Table I (markdown + CSV) and copies
# them to results/paper/.
#   python experiments/recognize.py experiment=paper
defaults:
  - /descriptor@descriptors.tactile_sift: tactile_sift
  - /descriptor@descriptors.zernike: zernike
  - /descriptor@descriptors.hu: hu
  - /descriptor@descriptors.raw: raw
  - override /methods: paper

publish_dir: ${hydra:runtime.cwd}/results/paper

dataset:
  seeds: [0, 1, 2]      # three independent simulated worlds; intervals resample worlds, folds and draws

eval:
  repeats: 5            # per world and held-out exploration: 3 worlds x 5 = 15 draws per (object, m) cell
  n_jobs: -1            # folds in parallel processes, one per core (identical results; set 1 to run in-process)

figures:
  rates: null
  fig6:
    methods: [bow/tactile_sift, bow/zernike, bow/hu, bow/raw]
    title: "Fig. 6: BoW (tactile only) with four descriptors"
  fig7:
    methods: [icp, bow/tactile_sift, iclap/tactile_sift]
    title: "Fig. 7: ICP vs BoW vs iCLAP, Tactile-SIFT"
  fig8:
    methods: [icp, bow/zernike, iclap/zernike]
    title: "Fig. 8: ICP vs BoW vs iCLAP, Zernike moments"
  labels:
    methods: [icp, iclap/tactile_sift, iclap-ordered/tactile_sift, iclap-pca/tactile_sift, iclap/zernike, iclap-ordered/zernike, iclap-pca/zernike]
    title: "Label geometries (issue 12): index vs ordered vs PCA labels"
  all_methods:
    methods: null
    title: "All methods"

# The learned-embedding rows (iclap/learned) are opt-in: experiment=paper_learned runs this study
# plus them on the same draws (they train 5 folds x 3 worlds, docs/learned.md).
