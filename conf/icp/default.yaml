# Registration settings shared by ICPRecognizer and ICLAPRecognizer.
transform: se3          # se3 (proper rotation + translation on x, y, z) | paper (Eqs. 3-10) | translation
init: identity          # identity (explorations share the world frame) | multi (yaw hypotheses)
n_hypotheses: 8         # yaw hypotheses of init=multi
max_iterations: 50
tolerance: 1.0e-9
relative_tolerance: 1.0e-6
# iCLAP: the 4th coordinate is label_scale * (word + 1), in mm per label step. "auto" picks it
# from label_scale_grid by an inner leave-one-exploration-out on each fold's TRAINING data only
# (ICLAPRecognizer(label_scale="auto")); a number fixes it (the paper's integer labels: 1.0).
label_scale: auto
# A prior on the registered pose (ICPRecognizer/ICLAPRecognizer pose_prior_mm): null = the paper (the
# error alone decides); a number = the std in mm of the RMS displacement of the reference model under
# the fitted transform (it assumes one world frame and objects put back near their spot); "auto" =
# chosen with "no prior" by an inner leave-one-exploration-out on each fold's TRAINING data only.
pose_prior_mm: null
