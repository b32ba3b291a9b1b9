"""Faults against the twins: camera stops, a move fails (next candidate), arm fault (stop, exit non-zero),
absent device (error before anything moves)."""

from __future__ import annotations

import asyncio

import pytest

from nbs_edge.errors import DeviceTimeoutError
from nbs_edge.recording import SessionReader
from nbs_edge.supervisor.runtime import Supervisor
from tests.hil.conftest import tiny_config


def run(cfg, out, hook=None):
    sup = Supervisor(cfg, out, progress=False, on_rig=hook)
    return sup, asyncio.run(sup.run())


def test_failed_move_falls_back_to_next_candidate(tmp_path):
    cfg = tiny_config(supervisor={"views_to_add": 1}, train={"steps": 60})

    def hook(sup):
        orig = sup._acquisition_round

        async def round_with_failure(k):
            sup.arm.fail_next_move("trajectory blocked (injected)")
            await orig(k)

        sup._acquisition_round = round_with_failure

    sup, out = run(cfg, tmp_path / "s", hook)
    assert out.exit_code == 0, out.reason
    falls = sup.events.of_kind("fallback", "move")
    assert falls and "injected" in falls[0].message
    assert len(sup.trainer.views) == cfg.supervisor.initial_views + 1


def test_arm_fault_stops_arm_and_exits_nonzero(tmp_path):
    cfg = tiny_config(train={"steps": 400}, supervisor={"select_every": 40, "views_to_add": 3})
    stops = []

    def hook(sup):
        orig_stop = sup.arm.stop

        async def stop():
            stops.append(sup.thread.step if sup.thread else -1)
            await orig_stop()

        sup.arm.stop = stop
        orig = sup._acquisition_round

        async def faulty_round(k):
            sup.arm.fault_during_next_move(0.3, "joint 4 overcurrent (injected)")
            await orig(k)

        sup._acquisition_round = faulty_round

    sup, out = run(cfg, tmp_path / "s", hook)
    assert out.exit_code != 0
    assert "fault" in out.reason and "injected" in out.reason
    assert stops, "the arm was not stopped"
    # stopped early: the run did not train to the end
    assert sup.trainer.step_count < cfg.train.steps
    with SessionReader(tmp_path / "s" / "session.mcap") as r:  # what was recorded stays readable
        assert r.complete
        assert r.count("/views") >= cfg.supervisor.initial_views


def test_camera_that_stops_delivering_ends_the_run_cleanly(tmp_path):
    cfg = tiny_config(supervisor={"views_to_add": 1, "capture_retries": 1,
                                  "budgets": {"capture_timeout_s": 0.3}}, train={"steps": 60})

    def hook(sup):
        orig_read = sup.camera.read
        calls = {"n": 0}

        async def read(timeout):
            calls["n"] += 1
            if calls["n"] > 2:  # the camera goes silent after the second frame
                await asyncio.sleep(timeout)
                raise DeviceTimeoutError(f"{sup.camera.device_id}: no fresh reading within {timeout} s")
            return await orig_read(timeout)

        sup.camera.read = read

    sup, out = run(cfg, tmp_path / "s", hook)
    assert out.exit_code != 0
    assert "capture" in out.reason
    assert sup.events.of_kind("retry", "capture")
    assert not sup.arm.connected  # devices closed after the arm was stopped


def test_absent_device_fails_before_anything_moves(tmp_path):
    cfg = tiny_config(camera={"type": "oakd", "serial": "NOPE"},
                      priors={"mono_depth": {"type": "auto"}, "masks": {"type": "auto"}})
    sup, out = run(cfg, tmp_path / "s")
    assert out.exit_code != 0
    assert "depthai" in out.reason or "oakd" in out.reason.lower() or "not found" in out.reason
    assert sup.trainer is None


def test_a_bad_model_file_is_a_config_error_exit_2_with_the_arm_stopped(tmp_path):
    """Found only at run time, but restarting cannot help: exit 2 so systemd's RestartPreventExitStatus=2
    ends the loop (issue 18, item 8). The arm had connected, so it is stopped before the devices close."""
    model = tmp_path / "depth.onnx"
    model.write_bytes(b"\x89PNG this is not a model" * 10)
    cfg = tiny_config(priors={"mono_depth": {"type": "onnx", "model_path": str(model)}})
    order = []

    def hook(sup):
        orig_stop, orig_close = sup.arm.stop, sup.arm.close

        async def stop():
            order.append("stop")
            await orig_stop()

        async def close():
            order.append("close")
            await orig_close()

        sup.arm.stop, sup.arm.close = stop, close

    sup, out = run(cfg, tmp_path / "s", hook)
    assert out.exit_code == 2, out.reason
    assert "ModelFileError" in out.reason and str(model) in out.reason and "not a loadable ONNX model" in out.reason
    assert order and order[0] == "stop" and "close" in order
    assert sup.trainer is None


@pytest.mark.parametrize("missing", ["/camera/camera0/color"])
def test_replay_without_required_topics_lists_them(tmp_path, missing):
    from nbs_edge.recording import SessionWriter

    empty = tmp_path / "empty.mcap"
    with SessionWriter(empty) as w:
        w.write_json("/events", {"kind": "x"}, 1)
    cfg = tiny_config(camera={"type": "mcap_replay", "replay_file": str(empty)},
                      arm={"type": "mcap_replay", "replay_file": str(empty)})
    sup, out = run(cfg, tmp_path / "s")
    assert out.exit_code != 0
    assert "missing required topics" in out.reason and missing in out.reason
