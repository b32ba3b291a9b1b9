"""Root pytest options: opt-in hardware-in-the-loop tests.

``pytest --hil=oakd:SERIAL --hil=kinova:HOST --hil=densetact:/dev/v4l/by-id/... --hil=safety:PORT``
(repeatable; ``realsense:SERIAL`` too). A test asks for hardware with the marker and the fixture::

    @pytest.mark.hil("oakd")
    def test_streams(hil_target):      # hil_target == "SERIAL" given on the command line
        ...

Without the matching ``--hil`` the test is skipped with the reason (which option enables it).
``hil_targets`` (a dict kind -> target) is there for tests that need several devices.
"""

from __future__ import annotations

import pytest

HIL_KINDS = {
    "oakd": "SERIAL",
    "realsense": "SERIAL",
    "kinova": "HOST",
    "densetact": "/dev/v4l/by-id/...",
    "safety": "PORT",
}


def pytest_addoption(parser: pytest.Parser) -> None:
    kinds = ", ".join(f"{k}:{v}" for k, v in HIL_KINDS.items())
    parser.addoption("--hil", action="append", default=[], metavar="KIND:TARGET",
                     help=f"run hardware-in-the-loop tests against a real device ({kinds}); repeatable")


def parse_hil_options(values: list[str]) -> dict[str, str]:
    """``["oakd:1844", "kinova:192.168.1.10"]`` -> ``{"oakd": "1844", "kinova": "192.168.1.10"}``."""
    targets: dict[str, str] = {}
    for value in values:
        kind, sep, target = value.partition(":")
        if not sep or not target:
            raise pytest.UsageError(f"--hil={value}: expected KIND:TARGET, e.g. --hil=oakd:18443010D1")
        if kind not in HIL_KINDS:
            raise pytest.UsageError(f"--hil={value}: unknown kind '{kind}'; known: {', '.join(HIL_KINDS)}")
        if kind in targets:
            raise pytest.UsageError(f"--hil: '{kind}' given twice")
        targets[kind] = target
    return targets


def pytest_configure(config: pytest.Config) -> None:
    config._nbs_hil_targets = parse_hil_options(config.getoption("--hil"))  # type: ignore[attr-defined]


def _marker_kind(item: pytest.Item) -> str | None:
    marker = item.get_closest_marker("hil")
    if marker is None:
        return None
    if len(marker.args) != 1 or marker.args[0] not in HIL_KINDS:
        raise pytest.UsageError(f"{item.nodeid}: use @pytest.mark.hil(KIND) with KIND in {', '.join(HIL_KINDS)}")
    return marker.args[0]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    targets: dict[str, str] = config._nbs_hil_targets  # type: ignore[attr-defined]
    for item in items:
        kind = _marker_kind(item)
        if kind is not None and kind not in targets:
            item.add_marker(pytest.mark.skip(
                reason=f"hardware test: needs a real {kind}; run with --hil={kind}:{HIL_KINDS[kind]}"))


@pytest.fixture
def hil_targets(request: pytest.FixtureRequest) -> dict[str, str]:
    """Every ``--hil`` target given, kind -> target."""
    return dict(request.config._nbs_hil_targets)  # type: ignore[attr-defined]


@pytest.fixture
def hil_target(request: pytest.FixtureRequest) -> str:
    """The ``--hil`` target for this test's ``@pytest.mark.hil(KIND)``; skips when it was not given."""
    kind = _marker_kind(request.node)
    if kind is None:
        raise pytest.UsageError(f"{request.node.nodeid}: the hil_target fixture needs @pytest.mark.hil(KIND)")
    targets: dict[str, str] = request.config._nbs_hil_targets  # type: ignore[attr-defined]
    if kind not in targets:
        pytest.skip(f"hardware test: needs a real {kind}; run with --hil={kind}:{HIL_KINDS[kind]}")
    return targets[kind]
