"""FusionLoc (RGB + pseudo-LiDAR camera pose regression) and its baselines, trained and
evaluated on datasets in the 7-Scenes layout. Reads datasets from disk only: it never
imports the renderer.
"""

import os

# OpenMP threads that spin while waiting collapse when the cores are shared with other
# processes: measured here, a FusionLoc training step went from 19 to 3.5 samples/s with two
# spinning threads under load, and back to 19 with passive waiting. This only takes effect
# when fusionloc is imported before torch (as the `fusionloc` command does); set
# OMP_WAIT_POLICY yourself to choose otherwise.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
