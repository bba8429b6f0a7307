# The paper's leave-one-exploration-out protocol.
touches: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20]
repeats: 10             # test sets drawn per held-out exploration and touch count
seed: 0                 # seed of the draws (identical for every method)
sampling: random        # random (m readings without replacement) | consecutive (a random window)
too_short: skip         # explorations shorter than m: skip | clip
folds: null             # held-out exploration indices (null: all)
n_jobs: 1               # folds in parallel worker processes (-1: one per CPU core, at most one per fold); same results
