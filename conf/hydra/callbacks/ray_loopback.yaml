# @package hydra.callbacks.ray_loopback
_target_: launch_callbacks.RayLoopback
