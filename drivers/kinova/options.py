"""``arm.options`` of the kortex backend (no vendor SDK, so the config can validate them at load)."""

from __future__ import annotations

from pydantic import Field

from nbs_edge.config import Section


class KortexOptions(Section):
    """Client settings of the Kortex driver."""

    cyclic: bool = Field(True, description="BaseCyclic feedback over UDP (else state is polled over TCP)")
    io_thread: bool = Field(True, description="run the client on its own event loop in a thread, so keep-alive "
                            "and feedback survive a busy application loop")
    connection_inactivity_ms: int = Field(2000, ge=100, le=600_000,
                                          description="controller stops motions after this long without traffic")
    session_inactivity_ms: int = Field(60000, ge=1000, le=86_400_000, description="Kortex session timeout")
