# Normalised Hu moments [22]; params go to HuMoments.
name: hu
params: {}
