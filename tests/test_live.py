"""The live view: a real Foxglove WebSocket client (foxglove.sdk.v1) on 127.0.0.1 against
`LiveView`, the `--live` option, and the trial files unchanged by it."""

from __future__ import annotations

import base64
import datetime as dt
import json
import re
import subprocess
import sys
import threading
import time
import types
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest

from fieldnav.core.errors import FieldnavError
from fieldnav.core.site import load_site
from fieldnav.core.weights import load_weights
from fieldnav.log import TrialLogWriter, read_trial_log
from fieldnav.log.live import LiveView, parse_address
from fieldnav.log.schemas import TOPIC_SCHEMAS, Topic

from .conftest import ROOT, SITES
from .foxglove_ws import SUBPROTOCOL, FoxgloveClient, Received
from .helpers import eventually


class FakeClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def wait_for(cond: Any, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        time.sleep(0.02)


def check_against_advertised_schema(client: FoxgloveClient, m: Received) -> dict[str, Any]:
    """Decode a received message with the schema the server advertised for its channel."""
    ch = client.schema_of(m.topic)
    assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
    msg: dict[str, Any] = json.loads(m.payload)
    jsonschema.validate(msg, json.loads(ch["schema"]))
    return msg


def test_parse_address() -> None:
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address(":0") == ("127.0.0.1", 0)
    with pytest.raises(FieldnavError, match=r"--live 'x:y': expected \[HOST:\]PORT"):
        parse_address("x:y")
    with pytest.raises(FieldnavError, match="port 70000 is outside"):
        parse_address("70000")
    assert parse_address("[::1]:8765") == ("::1", 8765)
    assert parse_address("robot-1.local:9") == ("robot-1.local", 9)
    # the host was taken as given, and the server's failure then blamed the port
    for bad, host in (("999.1.1.1:8765", "999.1.1.1"), ("host:12:13", "host:12")):
        with pytest.raises(FieldnavError, match=rf"^--live '{bad}': {host} is neither an IP "
                                                r"address nor a host name"):
            parse_address(bad)


def test_old_subprotocol_is_refused_and_a_taken_port_is_one_sentence() -> None:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    with LiveView(port=0) as view:
        with pytest.raises(InvalidStatus, match="400"):
            connect(view.url, subprotocols=["foxglove.websocket.v1"])  # type: ignore[list-item]
        with pytest.raises(FieldnavError, match=rf"cannot listen on 127.0.0.1:{view.port} .*"
                                                r"choose another --live port"):
            LiveView(port=view.port)


def _trial_start(w: TrialLogWriter, t: int) -> None:
    """A trial's session-relevant messages: start, weights, cost grid (then `_trial_end`)."""
    w.write(Topic.TRIAL_START, "fieldnav.TrialStart", {
        "trial": 1, "session": "s1", "parameters": {}, "weights_hash": "ab" * 32,
        "previous_checkpoint": None, "start": [0, 0], "goal": [0, 2], "cost_map": "current",
        "rng_state": {"bit_generator": "PCG64", "state": {}}, "seed": 1,
        "software_version": "x"}, t)
    # a 1 x 3 grid: edges 0->1, 1->0, 1->2, 2->1
    w.write(Topic.WEIGHTS, "fieldnav.Weights", {
        "trial": 1, "hash": "ab" * 32, "rows": 1, "cols": 3,
        "edges": [[0, 1], [1, 0], [1, 2], [2, 1]],
        "maps": [{"name": "current", "values": [1.0, 1.0, 1.0, 1.0]}]}, t)
    w.grid([[1.0, 1.0, 1.0]], cell_size=(4.7, 4.7), name="current", log_time_ns=t)


def _trial_end(w: TrialLogWriter, t: int) -> None:
    """The rest: a scan, E-Prop, the end."""
    w.laser_scan([0.0, 1.5, 0.0, 2.5], -0.5, 0.5, frame_id="base_link", log_time_ns=t + 1)
    w.write(Topic.EPROP, "fieldnav.EProp", {
        "trial": 1, "cost_map": "current", "delta": 0.5, "eligibility_mode": "target",
        "changes": [{"source": 0, "target": 1, "before": 1.0, "after": 3.0, "eligibility": 1.0,
                     "cost": 5.0},
                    {"source": 2, "target": 1, "before": 1.0, "after": 2.0, "eligibility": 0.5,
                     "cost": 5.0}]}, t + 2)
    w.write(Topic.TRIAL_END, "fieldnav.TrialEnd", {
        "trial": 1, "status": "completed", "reason": "", "reached": [[0, 0], [0, 1], [0, 2]],
        "end_cell": [0, 2]}, t + 3)


def test_every_logged_message_reaches_a_client_unchanged_plus_session_channels(
    tmp_path: Path,
) -> None:
    with LiveView(port=0, maps=("current",)) as view:
        client = FoxgloveClient(view.url).start()
        try:
            wait_for(lambda: client.server_info.get("op") == "serverInfo")
            # the fixed topics are advertised before any trial, so a layout subscribes at once
            wait_for(lambda: {c["topic"] for c in client.channels.values()}
                     >= set(TOPIC_SCHEMAS) | {Topic.SESSION_TRIALS})
            # the server has taken the subscriptions in (a message before would reach no one)
            wait_for(lambda: view.subscribed() >= set(TOPIC_SCHEMAS) | {
                Topic.SESSION_TRIALS, Topic.costmap("current"), Topic.session_weights("current")})
            path = tmp_path / "trial-0001.mcap"
            with TrialLogWriter(path, FakeClock(), sinks=[view]) as w:
                _trial_start(w, 10**9)
                _trial_end(w, 10**9)
            wait_for(lambda: client.by_topic(Topic.session_weights("current")))
        finally:
            client.close()
    logged = list(read_trial_log(path))
    from mcap.reader import make_reader

    with path.open("rb") as f:
        raw = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
    got = [(m.topic, m.log_time_ns, m.payload) for m in client.messages
           if not m.topic.startswith("/session/")]
    assert got == raw and len(got) == len(logged)  # same bytes, same order, same times
    schema_of = {m.topic: m.schema_name for m in logged}
    for m in client.messages:
        assert m.schema_name == schema_of.get(m.topic, m.schema_name)
        check_against_advertised_schema(client, m)
    assert client.schema_of(Topic.LIDAR_SCAN)["schemaName"] == "sensor_msgs/msg/LaserScan"
    # session channels: the trials so far, and the weights after E-Prop as the cost grid
    (trials,) = client.by_topic(Topic.SESSION_TRIALS)
    summary = json.loads(trials.payload)
    assert summary["completed"] == 1 and summary["ended_early"] == 0
    assert summary["trials"] == [{"trial": 1, "cost_map": "current", "start": [0, 0],
                                  "goal": [0, 2], "status": "completed", "reason": "",
                                  "reached": 3}]
    (grid,) = client.by_topic(Topic.session_weights("current"))
    g = check_against_advertised_schema(client, grid)
    cells = np.frombuffer(base64.b64decode(g["data"]), dtype="<f4")
    # cell 0: edge 1->0 (1.0); cell 1: 0->1 (3.0) and 2->1 (2.0); cell 2: 1->2 (1.0)
    assert cells.tolist() == [1.0, 2.5, 1.0]
    assert g["cell_size"] == {"x": 4.7, "y": 4.7} and grid.log_time_ns == 10**9 + 3


def test_a_failing_sink_is_dropped_and_the_log_goes_on(tmp_path: Path) -> None:
    class Broken:
        calls = 0

        def on_message(self, *args: Any) -> None:
            Broken.calls += 1
            raise RuntimeError("boom")

    with TrialLogWriter(tmp_path / "t.mcap", FakeClock(), sinks=[Broken()]) as w:
        w.log("INFO", "one", log_time_ns=1)
        w.log("INFO", "two", log_time_ns=2)
    assert Broken.calls == 1
    assert [m.message["message"] for m in read_trial_log(tmp_path / "t.mcap")] == ["one", "two"]


# -- with the simulator ----------------------------------------------------------------------------


class _FixedDatetime(dt.datetime):
    @classmethod
    def now(cls, tz: dt.tzinfo | None = None) -> _FixedDatetime:
        return cls(2026, 12, 14, 10, 15, 0, tzinfo=tz)


def _run_session(runs: Path, monkeypatch: pytest.MonkeyPatch, sinks: list[Any]) -> Path:
    from fieldnav.sim.harness import SimRig
    from fieldnav.trial import session as session_mod
    from fieldnav.trial.explore import explore

    # the session directory's name carries the wall-clock second: fix it, so names (logged in
    # every TrialStart and checkpoint) are equal and the files comparable byte for byte
    monkeypatch.setattr(session_mod, "dt", types.SimpleNamespace(datetime=_FixedDatetime,
                                                                 UTC=dt.UTC))
    site = load_site(SITES / "aldrich-park.yaml")
    result = explore(site, lambda s: SimRig(site, s), 2, 7, runs, sim=True, log_sinks=sinks)
    return result.session


def test_trial_files_are_byte_identical_with_and_without_live_clients(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    plain = _run_session(tmp_path / "plain", monkeypatch, [])
    with LiveView(port=0, maps=("current", "obstacle"),
                  devices=("gnss", "imu", "lidar", "motors")) as view:
        reader = FoxgloveClient(view.url).start()
        stalled = FoxgloveClient(view.url, read=False).start()  # subscribes, never reads
        stop = threading.Event()
        flapping = {"connections": 0}

        def flap() -> None:  # connects, subscribes to the scans, disconnects, again and again
            while not stop.is_set():
                c = FoxgloveClient(view.url, topics={Topic.LIDAR_SCAN}).start()
                time.sleep(0.15)
                c.close()
                flapping["connections"] += 1

        t = threading.Thread(target=flap, daemon=True)
        t.start()
        try:
            wait_for(lambda: Topic.SESSION_TRIALS in view.subscribed())  # a client is in
            live = _run_session(tmp_path / "live", monkeypatch, [view])
            # what the server sent last read before the reader closes (it would drop it unread)
            wait_for(lambda: any([e["trial"] for e in json.loads(m.payload)["trials"]] == [1, 2]
                                 for m in reader.by_topic(Topic.SESSION_TRIALS)))
        finally:
            stop.set()
            t.join(timeout=20)
            reader.close()
            stalled.close()
    assert flapping["connections"] >= 2
    names = sorted(p.name for p in plain.iterdir() if p.name != "session.yaml")
    assert names == sorted(p.name for p in live.iterdir() if p.name != "session.yaml")
    assert plain.name == live.name and len(names) == 4
    for name in names:
        assert (plain / name).read_bytes() == (live / name).read_bytes(), name
    # and the reading client saw the trial as it ran: scans, fixes, the session channels
    scans = reader.by_topic(Topic.LIDAR_SCAN)
    assert len(scans) > 100
    check_against_advertised_schema(reader, scans[-1])
    assert reader.by_topic(Topic.GNSS_FIX) and reader.by_topic(Topic.TF)
    summary = json.loads(reader.by_topic(Topic.SESSION_TRIALS)[-1].payload)
    assert [e["trial"] for e in summary["trials"]] == [1, 2]
    last = load_weights(live / "trial-0002.weights.npz")
    for name in last.maps:
        g = json.loads(reader.by_topic(Topic.session_weights(name))[-1].payload)
        cells = np.frombuffer(base64.b64decode(g["data"]), dtype="<f4")
        np.testing.assert_array_equal(cells, last.incoming_means(name).astype("<f4"))


def test_cli_explore_live_streams_a_simulated_trial(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "fieldnav", "explore", str(SITES / "aldrich-park.yaml"), "--sim",
           "--trials", "1", "--seed", "3", "--runs", str(tmp_path), "--live", "127.0.0.1:0",
           "--json"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    client = None
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        found = re.search(r"live view on (ws://127\.0\.0\.1:\d+)", line)
        assert found, line
        client = FoxgloveClient(found.group(1)).start()
        assert client._ws is not None and client._ws.subprotocol == SUBPROTOCOL
        out, err = proc.communicate(timeout=300)
        # the frames the server sent before it closed are read before the client closes
        eventually(lambda: bool(client is not None and client.by_topic(Topic.SESSION_TRIALS)))
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert json.loads(out)["completed"] + json.loads(out)["trials"] >= 1
    assert client is not None and len(client.by_topic(Topic.LIDAR_SCAN)) > 10
    assert client.by_topic(Topic.SESSION_TRIALS)


def test_cli_bad_live_address_is_one_sentence(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "fieldnav", "explore", str(SITES / "aldrich-park.yaml"),
                        "--sim", "--trials", "1", "--runs", str(tmp_path), "--live", "here"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2  # a usage error, like typer's own
    assert "--live 'here': expected [HOST:]PORT" in r.stderr and "Traceback" not in r.stderr


# -- the shipped layout ----------------------------------------------------------------------------

LAYOUT = ROOT / "docs" / "foxglove-layout.json"


def _panel_ids(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panel_ids(node["first"]) + _panel_ids(node["second"])


def _topic_schema(topic: str) -> str:
    if topic in TOPIC_SCHEMAS:
        return TOPIC_SCHEMAS[topic]
    if topic == Topic.SESSION_TRIALS:
        return "fieldnav.SessionTrials"
    if topic.startswith(("/costmap/", "/session/weights/")):
        return "foxglove.Grid"
    raise AssertionError(f"the layout names {topic}, which fieldnav does not publish")


def test_shipped_layout_names_only_topics_and_fields_that_exist() -> None:
    from fieldnav.log.schemas import load_schema

    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    assert sorted(_panel_ids(layout["layout"])) == sorted(panels)
    assert {p.split("!")[0] for p in panels} >= {"Map", "3D", "RosOut", "Plot"}
    assert _topic_schema(panels["Map!fieldnav"]["followTopic"]) == "foxglove.LocationFix"
    assert _topic_schema(panels["RosOut!fieldnav"]["topicToRender"]) == "foxglove.Log"
    three_d = panels["3D!fieldnav"]
    for topic, cfg in three_d["topics"].items():
        schema = _topic_schema(topic)
        if schema == "foxglove.Grid":  # the colour field is the grid's field: the map's name
            assert cfg["colorField"] == topic.rsplit("/", 1)[1]
    assert three_d["followTf"] == "base_link" and three_d["layers"]["grid"]["frameId"] == "site"
    for path in panels["Plot!fieldnav"]["paths"]:
        topic, _, fieldname = path["value"].partition(".")
        assert fieldname in load_schema(_topic_schema(topic))["properties"], path["value"]
    _topic_schema(panels["RawMessages!fieldnav"]["topicPath"])


def test_the_live_views_url_brackets_an_ipv6_host() -> None:
    from fieldnav.log.live import ws_url

    assert ws_url("127.0.0.1", 8765) == "ws://127.0.0.1:8765"
    assert ws_url("::1", 8765) == "ws://[::1]:8765"  # was ws://::1:8765, which is no URL
