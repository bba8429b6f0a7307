# Main config of experiments/recognize.py (Hydra).
#
#   python experiments/recognize.py                              # BoW, ICP, iCLAP with Zernike on paper20
#   python experiments/recognize.py experiment=paper             # the paper's whole study (Figs. 6-8, Table I)
#   python experiments/recognize.py -m descriptor=tactile_sift,zernike,hu,raw codebook.k=10,25,50,100
#
# Groups: dataset/ descriptor/ codebook/ icp/ eval/ methods/ experiment/ (see docs/experiments.md).
defaults:
  - dataset: paper20
  - descriptor: zernike
  - codebook: default
  - icp: default
  - eval: default
  - methods: compare
  - _self_
  - experiment: null

seed: 0                 # torch seed of the run (the draws use eval.seed, the codebook codebook.seed)
device: cpu             # torch device of the recognizers ("cuda" on a GPU machine)
dtype: float32
num_threads: auto       # torch threads per job: a number, null (torch's default), or auto = the cores
                        # the launcher gives each job (ray: remote.num_cpus, submitit/slurm: cpus_per_task,
                        # joblib: cores // n_jobs, basic launcher: torch's default); set in every job process
progress: true          # tqdm progress bars
skip_done: false        # true: a job whose folder holds results.json of the same settings is not run again
                        # (rerun a failed sweep with hydra.sweep.dir=<its folder> skip_done=true)

# Simulated datasets are cached here, keyed by their settings, so sweeps simulate once.
data_dir: ${oc.env:ICLAP_DATA_DIR,${oc.env:HOME,.}/.cache/iclap_torch}

# Also copy the figures, tables and results.json here (null: only the Hydra output dir).
publish_dir: null

labels:                 # label geometries of the iclap-ordered / iclap-pca methods (methods=labels, experiment=paper)
  ordering: spectral    # spectral | pc: the 1-D ordering of labels=ordered
  dim: 2                # PCA label coordinates of labels=pca: (3 + dim)-D clouds

# Paired comparisons (iclap_torch.evaluation.stats): every Table I pair (iCLAP - ICP,
# iCLAP - BoW per descriptor) per m, hierarchical paired bootstrap over worlds/folds/draws.
stats:
  n_boot: 2000          # bootstrap replicates
  level: 0.95           # confidence level of the intervals
  levels: [world, fold, draw]   # resampled levels (see docs/experiments.md, "Statistics")
  seed: 0               # seed of the resampling
  touches: [5, 10, 20]  # m of the differences tables (all m go to CSV and TensorBoard)
  pairs: []             # extra [method_a, method_b] pairs, e.g. [[learned/x, icp]]

bow:
  distance: l2          # l2 | chi2 | intersection (histogram distance of BoWRecognizer)

# Rate-vs-touches figures: {file stem: {methods: [names] or null = all, title}}
figures:
  rates:
    methods: null
    title: null

confusion:
  enabled: true         # confusion/<method>_m<m>.png per method
  m: null               # touch count (null: the largest evaluated)

tensorboard:
  enabled: true         # events in the run folder: tensorboard --logdir outputs/ or multirun/
  confusion: true       # confusion matrices as images
  embedding: true       # projector embedding of the descriptors, labelled by object
  embedding_samples: 400

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    # absolute on the submitting machine, so that jobs on Ray workers or SLURM nodes write into
    # the same folder (a relative hydra.sweep.dir=... on the command line is made absolute too)
    dir: ${hydra:runtime.cwd}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    # one folder per job named after its overrides, e.g. 3_codebook.k=25,descriptor=hu
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        exclude_keys:
          - experiment
          - progress
          - skip_done
          - publish_dir
          - data_dir
          - dataset.path
          - num_threads
          - device
          - tensorboard.enabled
          - tensorboard.embedding
          # values with '/' (method names, paths) would nest the job's folder
          - stats.pairs
          - descriptor.params.checkpoint
