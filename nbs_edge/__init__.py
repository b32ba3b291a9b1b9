"""nbs-edge: the on-robot runtime of Next Best Sense (few-shot 3DGS with FisherRF view and touch selection)."""

import os as _os

# torch and the CPU splat kernel share one libgomp: spinning OpenMP workers (the default policy)
# starve the training thread and the event loop on a 2-core robot PC (measured: 2.7 vs 6.1 steps/s
# under load). It only takes effect when set before torch is imported; an explicit setting wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from nbs_edge.about import VERSION as __version__  # noqa: E402, F401
