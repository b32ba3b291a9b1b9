"""SimTactile stamps a frame when its gel pose is read (the exposure), before the gel is rendered, as SimCamera
does: a frame rendered after a move ended still carries the time of its pose."""

from __future__ import annotations

import time

from nbs_edge.sims.sim_tactile import SimTactile
from nbs_edge.sims.world import SimWorld
from tests.touch.test_guarded_twin import cfg_for_touch

RENDER_S = 0.05


def test_frame_time_is_taken_before_the_render():
    world = SimWorld(cfg_for_touch())
    render = world.touch
    entered: list[int] = []

    def slow_touch(*a, **kw):
        entered.append(time.monotonic_ns())
        time.sleep(RENDER_S)
        return render(*a, **kw)

    world.touch = slow_touch  # type: ignore[method-assign]
    frame, _ = SimTactile(world)._produce(0)
    done = time.monotonic_ns()
    assert frame.provenance.t_host_ns <= entered[0]
    assert (done - frame.provenance.t_host_ns) * 1e-9 >= RENDER_S
