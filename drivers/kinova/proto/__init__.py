"""nbs-edge's own Kortex message subset (``kortex.proto``) and its generated protobuf module."""

from nbs_edge.drivers.kinova.proto import kortex_pb2 as pb

__all__ = ["pb"]
