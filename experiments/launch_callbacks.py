"""Hydra callbacks that the launcher presets of conf/hydra/launcher/ attach to a sweep.

Loaded by Hydra in the process that starts the sweep (``python experiments/recognize.py -m``;
this folder is on its ``sys.path``), before the launcher imports its engine.

``RayLoopback`` (preset ``hydra/launcher=ray_local``): every server of the Ray instance that the
sweep starts listens on loopback only. Why it is needed, on Ray 2.61 (read in its source):

* ``ray.init(_node_ip_address="127.0.0.1")`` does not keep the loopback address:
  ``ray._private.worker.init`` passes it through ``services.resolve_ip_for_localhost``, which
  replaces a localhost address by ``services.get_node_ip_address()``, i.e. the machine's outward
  address whenever ``ray_constants.ENABLE_RAY_CLUSTER`` is true (Linux's default).
  ``ray start --head --node-ip-address=127.0.0.1`` does the same (``ray/scripts/scripts.py``).
* The servers then follow the node address. Measured with psutil on Ray 2.61 (``ray.init`` with
  ``include_dashboard=False``): with the outward node address, the gRPC servers of the GCS, the
  raylet (node manager, object manager) and every core worker (driver and workers), the dashboard
  agent's gRPC and metrics ports and the metrics ports of the dashboard head (44227) and of the
  autoscaler monitor (44217) listen on all interfaces (``0.0.0.0`` / ``::``), the runtime-env
  agent and the dashboard agent's HTTP port on the outward address. With the node address
  ``127.0.0.1`` every one of them listens on 127.0.0.1. There is no separate bind setting: no
  RayConfig name in the 2.61 binaries and no raylet/gcs_server flag mentions bind, listen or
  interface, and ``127.0.0.2`` (also loopback) as node address gives all interfaces again.
* ``ENABLE_RAY_CLUSTER`` is read once, from ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``, when Ray is
  first imported. With it ``0`` the node address stays ``127.0.0.1`` and every Ray server of the
  instance listens on 127.0.0.1 (tests/test_launchers.py checks each listening socket). The Ray
  processes inherit the variable from the sweep's process. A node in this mode cannot join or
  host a multi-node cluster: ``ray_cluster`` does not use this callback.
"""

from __future__ import annotations

import os
import sys
from typing import Any

from hydra.experimental.callback import Callback

RAY_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class RayLoopback(Callback):
    """Keep a local Ray instance on loopback: sets ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``.

    Acts when Hydra builds its callbacks, in the sweep's own process, before the Ray launcher
    imports ``ray``.

    Raises:
        RuntimeError: the variable is set to another value by the user, or ``ray`` was imported
            already in cluster mode (its address resolution can no longer be changed).
    """

    def __init__(self) -> None:
        value = os.environ.get(RAY_CLUSTER_ENV)
        if value is not None and value.strip().lower() not in ("0", "false", ""):
            raise RuntimeError(
                f"hydra/launcher=ray_local keeps Ray on loopback with {RAY_CLUSTER_ENV}=0, but the "
                f"environment sets {RAY_CLUSTER_ENV}={value!r}: unset it, or use hydra/launcher=ray_cluster"
            )
        constants = sys.modules.get("ray._private.ray_constants")
        if constants is not None and getattr(constants, "ENABLE_RAY_CLUSTER", False):
            raise RuntimeError(
                "hydra/launcher=ray_local: ray was imported before the sweep started, in cluster mode, "
                f"so its servers would listen on every interface; set {RAY_CLUSTER_ENV}=0 before importing ray"
            )
        os.environ[RAY_CLUSTER_ENV] = "0"

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        os.environ[RAY_CLUSTER_ENV] = "0"  # (set in __init__ already; kept for a reused instance)
