"""nbs-edge: the on-robot runtime of Next Best Sense (few-shot 3DGS with FisherRF view and touch selection)."""

__version__ = "0.1.0"
