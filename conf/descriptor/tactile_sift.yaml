# Tactile-SIFT (Luo et al. [17]); params go to TactileSIFT (bins, n_patches, upsample, ...).
name: tactile_sift
params: {}
