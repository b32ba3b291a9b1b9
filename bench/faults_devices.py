"""Device faults against the twins, in-process on tiny configs: a camera that goes silent, a move that fails,
an arm that faults, a model file that is not a model. Injected the way tests/hil/test_faults.py does."""

from __future__ import annotations

import asyncio
from typing import Any

from bench.faults_harness import CaseContext, RunProbe, case, fill_from_probe, inject_before_round, supervise
from bench.faults_logic import FaultRow, Recorded
from tests.hil.conftest import tiny_config


@case("camera-silence", "the camera answers 2 reads, then every read times out (capture_timeout_s 0.3, 1 retry)",
      group="devices")
def camera_silence(row: FaultRow, ctx: CaseContext) -> None:
    from nbs_edge.errors import DeviceTimeoutError

    cfg = tiny_config(supervisor={"views_to_add": 1, "capture_retries": 1, "budgets": {"capture_timeout_s": 0.3}},
                      train={"steps": 60})
    probe = RunProbe()

    def silent_camera(sup: Any) -> None:
        orig_read, calls = sup.camera.read, {"n": 0}

        async def read(timeout: float) -> Any:
            calls["n"] += 1
            if calls["n"] > 2:
                probe.mark_fault()
                await asyncio.sleep(timeout)
                raise DeviceTimeoutError(f"{sup.camera.device_id}: no fresh reading within {timeout} s")
            return await orig_read(timeout)

        sup.camera.read = read

    out = ctx.work / "s"
    sup, outcome = supervise(cfg, out, probe.hook, silent_camera)
    fill_from_probe(row, probe, out, outcome)
    row.expected_exit, row.arm_required = (1,), True
    row.checks = {"reason names the capture": "capture" in outcome.reason,
                  "the capture was retried": bool(sup.events.of_kind("retry", "capture")),
                  "arm closed at the end": not sup.arm.connected}


@case("arm-move-failure", "every selection round's first move fails (trajectory blocked)",
      group="devices")
def arm_move_failure(row: FaultRow, ctx: CaseContext) -> None:
    cfg = tiny_config(supervisor={"views_to_add": 2, "select_every": 30}, train={"steps": 90})
    probe = RunProbe()

    async def fail(sup: Any) -> None:
        sup.arm.fail_next_move("trajectory blocked (injected)")

    out = ctx.work / "s"
    sup, outcome = supervise(cfg, out, probe.hook, inject_before_round(probe, fail, (0, 1)))
    fill_from_probe(row, probe, out, outcome)
    row.expected_exit = (0,)
    falls = sup.events.of_kind("fallback", "move")
    want = cfg.supervisor.initial_views + cfg.supervisor.views_to_add
    row.checks = {"fell back to the next candidate": len(falls) >= 2 and "injected" in falls[0].message,
                  f"all {want} views taken": row.after.views is not None and len(set(row.after.views)) == want}


@case("arm-fault", "the arm faults 30 % into the first selected move (joint 4 overcurrent)",
      quick=True, group="devices")
def arm_fault(row: FaultRow, ctx: CaseContext) -> None:
    cfg = tiny_config(train={"steps": 400}, supervisor={"select_every": 40, "views_to_add": 3})
    probe = RunProbe()

    async def fault(sup: Any) -> None:
        sup.arm.fault_during_next_move(0.3, "joint 4 overcurrent (injected)")

    out = ctx.work / "s"
    sup, outcome = supervise(cfg, out, probe.hook, inject_before_round(probe, fault))
    fill_from_probe(row, probe, out, outcome)
    row.expected_exit, row.arm_required = (1,), True
    row.checks = {"reason names the fault": "fault" in outcome.reason and "injected" in outcome.reason,
                  "stopped before the end of training": sup.trainer.step_count < cfg.train.steps}


@case("bad-model-file", "priors.mono_depth is an ONNX model path holding PNG bytes", quick=True, group="devices")
def bad_model_file(row: FaultRow, ctx: CaseContext) -> None:
    model = ctx.work / "depth.onnx"
    model.write_bytes(b"\x89PNG this is not a model" * 10)
    cfg = tiny_config(priors={"mono_depth": {"type": "onnx", "model_path": str(model)}})
    probe = RunProbe()
    probe.order.append("fault")  # the file is bad from the start
    probe.at_fault = Recorded(messages={}, views=[], touches=0)
    out = ctx.work / "s"
    sup, outcome = supervise(cfg, out, probe.hook)
    fill_from_probe(row, probe, out, outcome)
    # a config error found at run time: exit 2 so that systemd's RestartPreventExitStatus=2 ends the loop
    row.expected_exit, row.arm_required = (2,), True
    row.checks = {"reason names the file": str(model) in outcome.reason,
                  "says it is not a model": "not a loadable ONNX model" in outcome.reason,
                  "nothing trained": sup.trainer is None}
