"""Kortex faults: the cyclic (UDP) session lost mid-run, re-opened or not (item 6), the TCP connection lost
mid-move, the twin as a server under abuse (item 9), the wire types (item 11), 10k fuzzed frames.

Supervisor runs use the kortex_twin backend (the real client over TCP/UDP to an in-process twin); the
twin's ``received`` log tells whether Stop reached the controller before CloseSession. The server and
codec rows run the scenario functions of tests/kinova (test_twin_hardening.py, test_wire_types.py,
test_codec_fuzz.py): a row holds when each runs to its end.
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable
from typing import Any

from bench.faults_harness import CaseContext, RunProbe, case, fill_from_probe, inject_before_round, supervise
from bench.faults_logic import FaultRow, stopped_first
from tests.hil.conftest import tiny_config

ARM = {"type": "kortex_twin", "id": "gen3", "options": {"twin_port": 0}}
STOPS = ("Stop", "StopAction", "ApplyEmergencyStop")


class TwinWatch:
    """The twin's server of a kortex_twin run, kept once the fault is injected (the arm forgets it on
    close); a motion the twin halts on its own (a lost connection) goes into the probe's order."""

    def __init__(self, probe: RunProbe) -> None:
        self.server: Any = None
        self.probe = probe

    def attach(self, server: Any) -> None:
        self.server = server
        halt = server.arm.halt

        def halted() -> Any:
            interrupted = halt()
            if interrupted is not None:
                self.probe.order.append("twin.halt")
            return interrupted

        server.arm.halt = halted

    def stop_before_close(self, t_fault: float | None) -> bool | None:
        """Stop (or StopAction / e-stop) received after the fault and before CloseSession (None: no twin)."""
        if self.server is None or t_fault is None:
            return None
        names = [name for ts, name in list(self.server.received) if ts >= t_fault]
        stop = next((i for i, n in enumerate(names) if n in STOPS), None)
        close = names.index("CloseSession") if "CloseSession" in names else len(names)
        return stop is not None and stop < close

    def controller_stopped_first(self) -> bool | None:
        """The controller stopped the arm before the run closed its recording: Stop reached it before
        CloseSession, or it halted the motion itself (the connection was lost) before the recording closed."""
        order = self.probe.order
        halted = stopped_first(order[order.index("fault"):] if "fault" in order else order, "twin.halt",
                               ("writer.close",))
        by_stop = self.stop_before_close(self.probe.fault_t)
        return None if by_stop is None and halted is None else bool(by_stop or halted)


def _kortex_run(row: FaultRow, ctx: CaseContext, inject: Callable[[Any, Any], Any], **sections: Any) -> Any:
    cfg = tiny_config(arm=ARM, **{"train": {"steps": 120}, "supervisor": {"select_every": 40, "views_to_add": 2},
                                  **sections})
    probe = RunProbe()
    watch = TwinWatch(probe)

    async def fault(sup: Any) -> None:
        watch.attach(sup.arm.twin.server)
        await inject(sup, watch.server)

    out = ctx.work / "s"
    sup, outcome = supervise(cfg, out, probe.hook, inject_before_round(probe, fault))
    fill_from_probe(row, probe, out, outcome)
    controller = watch.controller_stopped_first()
    row.extra.update(stop_reached_the_twin_before_close_session=watch.stop_before_close(probe.fault_t),
                     controller_stopped_first=controller, supervisor_called_stop_first=row.arm_stopped_first)
    if controller is not None:
        row.arm_stopped_first = controller and row.arm_stopped_first is not False
    return sup, outcome


def _expire_cyclic_sessions(refuse_reopen: bool) -> Callable[[Any, Any], Any]:
    """The controller drops every cyclic session (its session timeout, a network blip), as
    tests/hil/test_cyclic_session.py does; with ``refuse_reopen`` it answers no UDP CreateSession."""

    async def expire(sup: Any, server: Any) -> None:
        server.faults.ignore_udp_create_session = refuse_reopen
        sup.arm.twin.call(server.expire_cyclic_sessions)
        await asyncio.sleep(1.5)

    return expire


@case("cyclic-session-reopened", "the twin expires every UDP cyclic session as round 0 starts (it lets them re-open)",
      group="kortex")
def cyclic_session_reopened(row: FaultRow, ctx: CaseContext) -> None:
    sup, outcome = _kortex_run(row, ctx, _expire_cyclic_sessions(refuse_reopen=False))
    row.expected_exit = (0,)
    kinds = [e.kind for e in sup.events.all() if e.stage == "arm:gen3"]
    row.checks = {"lost and re-opened, as events": "cyclic_session_lost" in kinds
                  and "cyclic_session_reopened" in kinds and "cyclic_session_failed" not in kinds,
                  "no misleading move-budget lines": "exceeded its budget of 30" not in ctx.log_text(),
                  "all 5 views": len(set(row.after.views or [])) == 5}


@case("cyclic-session-lost-for-good", "the twin expires every UDP cyclic session and refuses to re-open them",
      group="kortex")
def cyclic_session_lost_for_good(row: FaultRow, ctx: CaseContext) -> None:
    sup, outcome = _kortex_run(row, ctx, _expire_cyclic_sessions(refuse_reopen=True))
    row.expected_exit, row.arm_required = (1,), True
    row.checks = {"fails with a clear reason": "cyclic feedback lost" in outcome.reason,
                  "recorded as an event": bool(sup.events.of_kind("cyclic_session_failed", "arm:gen3"))}


@case("connection-lost-mid-move", "the twin drops the TCP connection 0.3 s into the first selected move "
      "(TwinFaults.drop_connection_after_s)", quick=True, group="kortex")
def connection_lost_mid_move(row: FaultRow, ctx: CaseContext) -> None:
    async def drop(sup: Any, server: Any) -> None:
        server.faults.drop_connection_after_s = 0.3

    sup, outcome = _kortex_run(row, ctx, drop)
    row.expected_exit, row.arm_required = (1,), True
    row.checks = {"fails naming the lost connection": "connection" in outcome.reason.lower(),
                  }


# --------------------------------------------------------------------------- the twin as a server, the codec


def run_scenarios(row: FaultRow, scenarios: dict[str, Callable[[], object]]) -> None:
    """Each scenario is a check of the row: it holds when it runs to its end (a failed assertion or any
    exception breaks it, named in the detail)."""
    failures = []
    for name, fn in scenarios.items():
        try:
            fn()
            row.checks[name] = True
        except Exception as exc:  # noqa: BLE001 - a scenario that fails is the finding
            row.checks[name] = False
            failures.append(f"{name}: {type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}")
    row.detail = "; ".join(failures) or f"{len(scenarios)} scenarios ran to their end"


def _with_monkeypatch(fn: Callable[..., object], *args: object) -> Callable[[], object]:
    import pytest

    def call() -> object:
        with pytest.MonkeyPatch.context() as mp:
            return fn(*args, mp)

    return call


@case("twin-hardening", "the standalone twin without credentials, 50 pipelined wrong passwords, a silent "
      "connection, over-cap lengths, 30k unread RPCs, a 200-socket UDP flood, bad magic", quick=True, group="kortex")
def twin_hardening(row: FaultRow, ctx: CaseContext) -> None:
    from nbs_edge.sims.kortex_twin_arm import shared_kinematics
    from tests.kinova import test_twin_errors as errors
    from tests.kinova import test_twin_hardening as t

    kin = shared_kinematics()
    run_scenarios(row, {
        "credentials required unless --insecure": _with_monkeypatch(
            t.test_standalone_twin_refuses_to_start_without_credentials),
        "--insecure accepts any login": _with_monkeypatch(t.test_insecure_twin_accepts_any_login_even_with_an_env_user,
                                                          kin),
        "wrong passwords rate-limited per host": lambda: t.test_wrong_passwords_are_rate_limited_per_host(kin),
        "limits: 10 s sessionless, 64 in flight, 64 UDP peers": t.test_default_limits,
        "sessionless connections closed": lambda: t.test_connections_without_a_session_are_closed(kin),
        "over-cap length closes the connection": lambda: t.test_an_over_cap_length_field_closes_the_connection(kin),
        "30k unread RPCs: bounded memory": lambda: t.test_unread_pipelined_replies_keep_memory_bounded(kin),
        "UDP flood keeps the live cyclic session": lambda: t.test_a_udp_flood_does_not_drop_a_live_cyclic_session(kin),
        "bad magic: resynchronised": lambda: errors.test_calls_before_create_session_and_bad_magic_resync(kin),
    })


@case("kortex-wire-types", "every field of the Kortex subset checked against KORTEX.md's numbers and wire types "
      "(descriptors and encoded tags); a controller's fixed32 values", quick=True, group="kortex")
def kortex_wire_types(row: FaultRow, ctx: CaseContext) -> None:
    from tests.kinova import test_wire_types as w

    scenarios: dict[str, Callable[[], object]] = {"every message pinned": w.test_every_message_of_the_subset_is_pinned,
                                                  "fixed32 values read back": w.test_a_controller_fixed32_value_reads_back}
    for name in sorted(w.WIRE):
        scenarios[f"{name}: numbers and wire types"] = lambda n=name: w.test_descriptor_numbers_and_wire_types(n)
        if w.WIRE[name]:
            scenarios[f"{name}: encoded tags"] = lambda n=name: w.test_encoded_tags_carry_the_pinned_wire_types(n)
    run_scenarios(row, scenarios)
    failed = [k for k, ok in row.checks.items() if not ok]
    row.checks = {"every field's number and wire type as KORTEX.md": not failed}
    row.extra["checked"] = len(scenarios)
    if failed:
        row.detail = "failed: " + ", ".join(failed)


FUZZ_STREAMS, TWIN_FUZZ_STREAMS = 10_000, 2_000


@case("kortex-fuzz-10k", f"{FUZZ_STREAMS} mutated Kortex TCP streams to the decoder; {TWIN_FUZZ_STREAMS} of them "
      "to a live twin after login", quick=True, group="kortex")
def kortex_fuzz(row: FaultRow, ctx: CaseContext) -> None:
    from nbs_edge.errors import ProtocolError
    from tests.kinova.test_codec_fuzz import _decode_all, _mutate, _valid_record

    rng = random.Random(1234)
    streams = [_mutate(rng, bytearray(b"".join(_valid_record(rng) for _ in range(rng.randint(1, 3)))))
               for _ in range(FUZZ_STREAMS)]
    errors, escaped = 0, []
    for s in streams:
        try:
            errors += _decode_all(s, rng.choice([1, 7, 64, 4096]))
        except ProtocolError:
            errors += 1
        except Exception as exc:  # noqa: BLE001 - anything but ProtocolError is the finding
            escaped.append(f"{type(exc).__name__}: {exc}")
    survived = asyncio.run(asyncio.wait_for(_fuzz_a_twin(streams[:TWIN_FUZZ_STREAMS]), 120))
    row.checks = {"decoder raised nothing but ProtocolError": not escaped,
                  "the fuzz reached the error paths (> 1000 errors)": errors > 1000,
                  "the twin still serves a client afterwards": survived["serves"],
                  "the twin logged no internal error": not any(r.levelname in ("ERROR", "CRITICAL")
                                                               and "kortex" in r.name for r in ctx.records)}
    row.detail = (f"{errors} protocol errors; {len(escaped)} other exceptions{': ' + escaped[0] if escaped else ''}; "
                  f"twin: {survived['connections']} connections for {TWIN_FUZZ_STREAMS} streams")


async def _fuzz_a_twin(streams: list[bytes]) -> dict[str, Any]:
    """Each stream after a good login on one connection (a new one when the twin closes it); then a fresh
    client logs in and reads the arm state."""
    from nbs_edge.drivers.kinova.client import KortexClient
    from nbs_edge.drivers.kinova.proto import pb
    from nbs_edge.sims.kortex_server import KortexTwinServer
    from nbs_edge.sims.kortex_twin_arm import TwinArm
    from tests.kinova.conftest import PASSWORD, USER
    from tests.kinova.test_twin_hardening import _login

    connections = 0
    async with KortexTwinServer(port=0, username=USER, password=PASSWORD, arm=TwinArm()) as twin:
        writer = None
        for i, data in enumerate(streams):
            if writer is None or writer.is_closing():
                if writer is not None:
                    writer.close()
                _, writer = await asyncio.open_connection("127.0.0.1", twin.port)
                writer.write(_login(USER, PASSWORD, 1))
                connections += 1
            writer.write(data)
            try:
                await writer.drain()
            except ConnectionError:
                writer.close()
                writer = None
            if i % 100 == 99:
                await asyncio.sleep(0)  # let the twin answer
        if writer is not None:
            await asyncio.sleep(0.5)  # let the twin read what is left before the connection goes
            writer.close()
        client = KortexClient("127.0.0.1", twin.port)
        await client.connect(USER, PASSWORD, udp=False)
        serves = await client.get_arm_state() == pb.ARMSTATE_SERVOING_READY
        await client.close()
    return {"serves": serves, "connections": connections}
