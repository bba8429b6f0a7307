"""Test-session settings."""

import os

# Before torch is imported: idle OpenMP threads sleep instead of spinning, so the two
# xdist workers on a 2-core machine do not steal each other's cores.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
