# Raw image moments up to order 2 [23]; params go to RawMoments.
name: raw
params: {}
