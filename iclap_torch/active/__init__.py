"""Active exploration: touch policies that choose where to touch next.

* :class:`RandomTouches`: the paper's protocol (random contacts of an exploration).
* :class:`PathTouches`: a continuing manual-like path.
* :class:`ActiveTouches`: touches planned from the recognizer's hypotheses; by
  default (``criterion="replay"``) a reference reading of the most probable
  object, with the outcomes of earlier touches as evidence; the expected
  entropy reduction (``"entropy"``) and a recognizer-scored criterion
  (``"recognizer"``) are options (:data:`CRITERIA`), and so are guarded
  depth probes (``"probe"``) and contact-or-miss planning against dense
  contact surfaces (``"surface"``, :class:`ObjectSurfaces`).
* :class:`ObjectSurfaces`, :func:`contact_points`: the taxels that touched, as surface points.

Evaluated with the simulator in the loop by
:func:`iclap_torch.evaluation.active_leave_one_out`; used live by
``iclap recognize --suggest``.
"""

from .policies import CRITERIA, ActiveTouches, Hypotheses, PathTouches, RandomTouches, Touch, TouchPolicy, entropy
from .surfaces import ObjectSurfaces, contact_points

__all__ = [
    "CRITERIA",
    "Touch",
    "TouchPolicy",
    "RandomTouches",
    "PathTouches",
    "ActiveTouches",
    "Hypotheses",
    "entropy",
    "ObjectSurfaces",
    "contact_points",
]
