"""The Kortex twin's defences as a test server on shared machines: login rate limiting and a bounded
table of UDP peers that never drops a live cyclic session to make room.

- :class:`LoginLimiter`: after ``free_failures`` wrong logins in a row from one host, that host is
  locked out for ``base_delay_s``, doubling with each further failure up to ``max_delay_s``. A login
  during the lock-out is refused without looking at the password, so guessing costs time whatever
  the client pipelines. A good login clears the host's record.
- :class:`UdpPeers`: at most ``capacity`` peers; a new one evicts the peer without a session heard
  from longest ago, else a peer with a session idle for ``idle_s`` or more; a live session is never
  evicted, so when every peer holds one the newcomer is ignored.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar


@dataclass
class _Failures:
    count: int = 0
    locked_until: float = 0.0


class LoginLimiter:
    """Per-host lock-out after repeated wrong logins (see module docstring)."""

    def __init__(self, free_failures: int = 3, base_delay_s: float = 1.0, max_delay_s: float = 30.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.free_failures, self.base_delay_s, self.max_delay_s = free_failures, base_delay_s, max_delay_s
        self._clock = clock
        self._hosts: dict[str, _Failures] = {}
        self.checked = 0  # logins whose password was compared (for tests)
        self.refused_locked = 0

    def locked_for(self, host: str) -> float:
        """Seconds ``host`` must still wait (0: it may try)."""
        f = self._hosts.get(host)
        return max(0.0, f.locked_until - self._clock()) if f else 0.0

    def allow(self, host: str) -> bool:
        """May ``host`` try a login now? Counts the refusals of locked-out hosts."""
        if self.locked_for(host) > 0:
            self.refused_locked += 1
            return False
        self.checked += 1
        return True

    def failed(self, host: str) -> None:
        f = self._hosts.setdefault(host, _Failures())
        f.count += 1
        if f.count >= self.free_failures:
            delay = min(self.max_delay_s, self.base_delay_s * 2 ** (f.count - self.free_failures))
            f.locked_until = self._clock() + delay
        if len(self._hosts) > 4096:  # forget the oldest hosts rather than grow without bound
            for key in list(self._hosts)[:1024]:
                del self._hosts[key]

    def succeeded(self, host: str) -> None:
        self._hosts.pop(host, None)


PeerT = TypeVar("PeerT")


class UdpPeers(Generic[PeerT]):
    """A bounded address -> peer table (see module docstring). ``live(peer)`` says whether it holds a session;
    ``last_rx(peer)`` when it was last heard from (monotonic seconds)."""

    def __init__(self, capacity: int, idle_s: float, live: Callable[[PeerT], bool],
                 last_rx: Callable[[PeerT], float], clock: Callable[[], float] = time.monotonic) -> None:
        self.capacity, self.idle_s = capacity, idle_s
        self._live, self._last_rx, self._clock = live, last_rx, clock
        self._peers: dict[object, PeerT] = {}
        self.evicted = 0
        self.refused = 0

    def __len__(self) -> int:
        return len(self._peers)

    def get(self, addr: object) -> PeerT | None:
        return self._peers.get(addr)

    def values(self) -> list[PeerT]:
        return list(self._peers.values())

    def admit(self, addr: object, make: Callable[[], PeerT]) -> PeerT | None:
        """The peer at ``addr``, created if there is room (evicting an idle one); None when all are live."""
        peer = self._peers.get(addr)
        if peer is not None:
            return peer
        if len(self._peers) >= self.capacity:
            victim = min(self._peers, key=lambda a: (self._live(self._peers[a]), self._last_rx(self._peers[a])))
            if self._live(self._peers[victim]) and self._clock() - self._last_rx(self._peers[victim]) < self.idle_s:
                self.refused += 1
                return None
            del self._peers[victim]
            self.evicted += 1
        peer = self._peers[addr] = make()
        return peer
