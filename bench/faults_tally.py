"""What a recording holds, read by the independent ``mcap`` library (never nbs-edge's reader): messages per
file, the names of the recorded views, the tactile frames. A file is read linearly as far as the library
can (CRCs checked), which is what a killed run's truncated file offers any reader."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from bench.faults_logic import Recorded

VIEWS_TOPIC = "/views"  # nbs_edge.supervisor.session.VIEWS_TOPIC, spelt out: this reader imports no nbs-edge code


def _is_touch(topic: str) -> bool:
    return topic.startswith("/tactile/") and topic.endswith("/image")


def read_file(path: Path) -> tuple[int, list[str], int, bool]:
    """(messages, view names, tactile frames, read to the end without an error) of one MCAP file."""
    topics: dict[int, str] = {}
    messages, touches, views, clean = 0, 0, [], True
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    messages += 1
                    topic = topics.get(rec.channel_id, "")
                    if topic == VIEWS_TOPIC:
                        views.append(json.loads(rec.data)["name"])
                    elif _is_touch(topic):
                        touches += 1
        except Exception:  # noqa: BLE001 - truncated or damaged: keep what was read before it
            clean = False
    return messages, views, touches, clean


def recordings(folder: Path) -> list[Path]:
    """session.mcap and its continuations (session.resume-<k>.mcap), in order."""
    extra = sorted(folder.glob("session.resume-*.mcap"), key=lambda p: int(p.stem.rsplit("-", 1)[1]))
    first = folder / "session.mcap"
    return ([first] if first.exists() else []) + extra


def tally(folder: Path) -> Recorded:
    """Everything the session folder's recordings hold (an absent folder holds nothing)."""
    out = Recorded(messages={}, views=[], touches=0)
    assert out.messages is not None and out.views is not None and out.touches is not None
    for path in recordings(folder) if folder.is_dir() else []:
        n, views, touches, _ = read_file(path)
        out.messages[path.name] = n
        out.views += views
        out.touches += touches
    return out


def tally_file(path: Path) -> Recorded:
    n, views, touches, _ = read_file(path)
    return Recorded(messages={path.name: n}, views=views, touches=touches)
