# k-means dictionary of tactile words (fitted per fold on the training readings only).
k: 50                   # dictionary size (the paper uses 50)
seed: 0
n_init: 4
standardize: true
