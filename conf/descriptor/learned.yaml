# Learned tactile features (iclap_torch.features.learned.LearnedDescriptor), from a checkpoint
# written by experiments/train_features.py, e.g. descriptor.params.checkpoint=runs/learned/fold_0/encoder.pt.
# One checkpoint serves every fold here; for the leakage-free per-fold evaluation use
# experiments/train_features.py (FoldCheckpointRecognizer), see docs/learned.md.
name: learned
params:
  checkpoint: ???
