# A quick look: a few touch counts, 3 repeats.
defaults:
  - default
  - _self_
touches: [1, 2, 5, 10, 20]
repeats: 3
