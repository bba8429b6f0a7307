# Zernike moments (the best feature of Pezzementi et al. [15]); params go to ZernikeMoments.
name: zernike
params:
  degree: 8
