# Normalised Hu moments [22]; params go to HuMoments.
# log_scale: the usual sign-preserving -sign(h) log10|h|: raw Hu invariants span many
# orders of magnitude, and k-means on them (even standardised) puts nearly every reading
# into a few words.
name: hu
params:
  log_scale: true
