# The paper's full 4x4 orthogonal solution R = V U^T (Eqs. 3-10), label axis included.
defaults:
  - default
  - _self_
transform: paper
