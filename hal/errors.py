"""The error tree, re-exported for device code (defined in :mod:`nbs_edge.errors`)."""

from nbs_edge.errors import *  # noqa: F403
from nbs_edge.errors import __all__  # noqa: F401
