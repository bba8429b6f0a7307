# Several yaw hypotheses about the vertical (objects put back at another angle).
defaults:
  - default
  - _self_
init: multi
