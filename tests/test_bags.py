"""Recording, replay, bag repair, counterfactual replay and renders (issue 5).

Bags are checked with readers other than the project's own: the `mcap` library with
`mcap-ros2-support` for the MCAP file, `rosbags` for metadata.yaml."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from conftest import REPO, afford, afford_here, one_error
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

pytestmark = pytest.mark.timeout(300)


def independent_messages(mcap_file: Path) -> list[tuple[str, int, bytes, object]]:
    """(topic, log_time, raw CDR, decoded) of every message, by the mcap library alone."""
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c.topic, m.log_time, bytes(m.data), d) for _, c, m, d in reader.iter_decoded_messages(log_time_order=True)]


@pytest.fixture(scope="module")
def team_bag(tmp_path_factory):
    """One recorded demo team run (processes), shared by the tests that only read it."""
    from conftest import _domain_id

    from afford_bringup.launch.processes import clean_stale_shm

    out = tmp_path_factory.mktemp("team_bag")
    shutil.copy(REPO / "ros2_ws" / "demo_scenario.json", out / "scenario.json")
    (out / "team.yaml").write_text(yaml.safe_dump(TEAM))
    env = dict(os.environ, ROS_DOMAIN_ID=str(_domain_id()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               RMW_IMPLEMENTATION="rmw_fastrtps_cpp", PYTHONUNBUFFERED="1")  # fmt: skip
    bag = out / "demo_bag"
    proc = afford("team", str(out / "team.yaml"), "--record", str(bag), "--json", str(out / "result.json"), env=env)
    clean_stale_shm()
    assert proc.returncode == 0, proc.stderr
    return bag, json.loads((out / "result.json").read_text())


TEAM = {
    "scenario": "scenario.json",  # the demo's scenario, the affordance heuristic and one greedy robot
    "stepping": {"mode": "lockstep", "deadline_s": 2.0},
    "default": {"policy": "affordance"},
    "robots": {"robot_1": {"policy": "greedy"}},
}


def test_team_bag_is_rosbag2_that_other_readers_open(team_bag):
    bag, result = team_bag
    assert result["bag"] == str(bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    robots = [f"robot_{k}" for k in range(5)]
    expected = {"/clock", "/world/targets", "/diagnostics", "/viz/markers"}
    expected |= {f"/{r}/{leaf}" for r in robots for leaf in ("pose", "capability", "cmd_vel", "affordance")}
    assert set(topics) == expected
    for name, entry in topics.items():
        tm = entry["topic_metadata"]
        assert tm["serialization_format"] == "cdr" and tm["type_description_hash"].startswith("RIHS01_")
        durability = {q["durability"] for q in tm["offered_qos_profiles"]}
        latched = name == "/world/targets" or name.endswith("/capability")
        assert durability == ({"transient_local"} if latched else {"volatile"}), name

    # rosbags parses metadata.yaml (its own validation of the rosbag2 format) and the MCAP.
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {n: e["message_count"] for n, e in topics.items()}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert qos["/world/targets"][0].durability.name.lower() == "transient_local"

    # The mcap library with mcap-ros2-support decodes every message from the schemas alone.
    msgs = independent_messages(bag / meta["relative_file_paths"][0])
    assert len(msgs) == meta["message_count"]
    ticks = [d.clock.sec * 10 + d.clock.nanosec // 100_000_000 for t, _, _, d in msgs if t == "/clock"]
    assert ticks == list(range(result["steps"] + 1))  # from tick 0, none missed
    for r in robots:  # every robot's answer to every tick was recorded, tick 0 included
        answered = [d.header.stamp.sec * 10 + d.header.stamp.nanosec // 100_000_000
                    for t, _, _, d in msgs if t == f"/{r}/cmd_vel"]  # fmt: skip
        assert answered[: result["steps"]] == list(range(result["steps"])), r
    (diag,) = [d for t, _, _, d in msgs if t == "/diagnostics"]
    values = {kv.key: kv.value for kv in diag.status[0].values}
    assert json.loads(values["visits"]) == result["visits"]
    assert int(values["steps"]) == result["steps"] and int(values["makespan"]) == result["makespan"]

    info = afford_here("bag", "info", str(bag), "--json", str(bag.parent / "info.json"))
    assert info.returncode == 0, info.stderr
    assert "/world/targets" in info.stdout and "reliable, latched, depth 1" in info.stdout
    done = f"{result['targets_completed']}/{result['targets_total']} targets"
    assert f"episode 0: {done}, {result['steps']} steps, makespan {result['makespan']}" in info.stdout
    data = json.loads((bag.parent / "info.json").read_text())
    assert {t["name"]: t["count"] for t in data["topics"]} == {n: e["message_count"] for n, e in topics.items()}


def test_replay_into_a_fresh_subscriber_matches_message_by_message(team_bag, tmp_path, ros_env):
    from afford_bringup.bags.format import BagReader, episode_summaries

    bag, result = team_bag
    copy = tmp_path / "replayed"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.cli", "record", "--out", str(copy)],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        assert recorder.stdout.readline().startswith("recording into")
        replay = afford("replay", str(bag), "--wait-for-subscribers", "30", env=ros_env, timeout=120)
        assert replay.returncode == 0, replay.stderr
        time.sleep(0.5)
    finally:
        recorder.send_signal(signal.SIGINT)
        out, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    original = BagReader(bag)
    assert f"replayed {original.message_count} messages on {len(original.topics)} topics" in replay.stdout
    received = BagReader(copy)
    assert set(received.topics) == set(original.topics)
    for name, info in original.topics.items():
        assert received.topics[name].type == info.type
        assert [m.data for m in received.iter([name])] == [m.data for m in original.iter([name])], name
        assert received.topics[name].qos[0]["durability"] == info.qos[0]["durability"], name
    # Across topics the order is kept too: a message never overtakes one that was recorded
    # more than 2 ms before it (same-instant publications of different topics may swap).
    position = {}
    for name in original.topics:
        for k, m in enumerate(original.iter([name])):
            position[(name, k)] = m.log_time_ns
    seen, latest = {}, 0
    for m in received.iter():
        k = seen.get(m.topic, 0)
        seen[m.topic] = k + 1
        t = position[(m.topic, k)]
        assert t >= latest - 2_000_000, f"{m.topic} #{k} came out of order"
        latest = max(latest, t)
    # The replayed episode summary equals the recorded one (and the team's result).
    assert episode_summaries(received) == episode_summaries(original)
    (summary,) = episode_summaries(received)
    assert summary["visits"] == result["visits"] and summary["steps"] == result["steps"]
    assert summary["credit"] == result["credit"]


def test_recorded_inputs_replayed_through_the_world_reproduce_the_summary(team_bag):
    from afford_bringup.bags.counterfactual import rescore
    from afford_bringup.bags.format import BagReader, episode_summaries

    bag, _ = team_bag
    (recorded,) = episode_summaries(BagReader(bag))
    (replayed,) = rescore(str(bag))
    for key in ("targets_completed", "targets_total", "steps", "makespan", "credit", "visits"):
        assert replayed[key] == recorded[key], key


def test_counterfactual_replay(team_bag, tmp_path):
    bag, result = team_bag
    same = afford_here("replay", str(bag), "--as", "robot_0", "--policy", "affordance", "--json", str(tmp_path / "s.json"))
    assert same.returncode == 0, same.stderr
    data = json.loads((tmp_path / "s.json").read_text())
    # The policy the robot ran, on the rebuilt inputs: every decision and affordance agrees.
    assert data["decisions"] >= result["steps"] and data["differences"] == 0
    assert data["affordance_max_abs_error"] < 1e-6
    assert "0 of" in same.stdout
    greedy = afford_here("replay", str(bag), "--as", "robot_1", "--policy", "greedy", "--json", str(tmp_path / "s.json"))
    assert greedy.returncode == 0 and json.loads((tmp_path / "s.json").read_text())["differences"] == 0
    differing = 0
    for k in range(5):
        other = afford_here("replay", str(bag), "--as", f"robot_{k}", "--policy", "greedy", "--json", str(tmp_path / "g.json"))
        assert other.returncode == 0, other.stderr
        g = json.loads((tmp_path / "g.json").read_text())
        differing += g["differences"]
        assert all((r["recorded"] != r["counterfactual"]) == r["differs"] for r in g["ticks"])
    assert differing > 0  # greedy chases other targets than the affordance heuristic did
    bad = afford_here("replay", str(bag), "--as", "robot_9", "--policy", "greedy")
    assert bad.returncode == 2 and "no /robot_9/pose" in bad.stderr and "robot_0" in bad.stderr
    bad = afford_here("replay", str(bag), "--as", "robot_0", "--policy", "nonsense")
    assert bad.returncode == 2 and "unknown policy 'nonsense'" in bad.stderr


def test_counterfactual_replay_refuses_what_team_and_solve_refuse(team_bag, tmp_path):
    """The same check as `afford team` and `afford solve` (registry.check_plays): a paper-
    network actor trained for another team size than the bag's is one line, before any tick."""
    from policies import mappo_checkpoint as ckpt
    from policies.mappo_config import TrainConfig
    from policies.mappo_train import Trainer

    bag, _ = team_bag
    trainer = Trainer(TrainConfig(net="paper", robots=3, targets=4, envs=4, rollout=4, eval_episodes=2, total_steps=16))
    ckpt.save(tmp_path / "p.pt", trainer.payload())
    said = one_error(afford_here("replay", str(bag), "--as", "robot_0", "--policy", "mappo", "--checkpoint", str(tmp_path / "p.pt")),
                     f"{bag}: --policy mappo", "trained for 3 robots x 4 targets", "cannot play 5 robots x 5 targets")  # fmt: skip
    assert "tick" not in said


def test_render_png_and_gif(team_bag, tmp_path):
    from PIL import Image

    bag, result = team_bag
    for args, out in (
        ((str(bag),), tmp_path / "bag.png"),
        ((str(bag),), tmp_path / "bag.gif"),
        ((str(bag.parent / "scenario.json"), "--team", str(bag.parent / "team.yaml"), "--tick", "6"), tmp_path / "scenario.gif"),
    ):
        proc = afford_here("render", *args, "--out", str(out))
        assert proc.returncode == 0, proc.stderr
        with Image.open(out) as im:
            assert im.size[0] > 300 and im.size[1] > 300
            frames = getattr(im, "n_frames", 1)
        if out.name == "bag.gif":
            assert frames == result["steps"] + 1
        if out.name == "scenario.gif":
            assert frames == 7
    mp4 = afford_here("render", str(bag), "--out", str(tmp_path / "x.mp4"))
    assert mp4.returncode == 0, mp4.stderr  # imageio-ffmpeg is pinned
    import imageio.v2 as imageio

    with imageio.get_reader(tmp_path / "x.mp4") as video:
        assert sum(1 for _ in video) == result["steps"] + 1
    bad = afford_here("render", str(bag), "--out", str(tmp_path / "x.jpg"))
    assert bad.returncode == 2 and ".png, .gif or .mp4" in bad.stderr


PUBLISHER = """
import sys, time, rclpy
from rclpy.qos import QoSProfile, DurabilityPolicy
from std_msgs.msg import Float32, String
rclpy.init()
node = rclpy.create_node("counter")
pub = node.create_publisher(Float32, "/count", 10)
latched = node.create_publisher(String, "/latched", QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
latched.publish(String(data="hello"))
while node.count_subscribers("/count") == 0:
    time.sleep(0.02)
time.sleep(0.5)
k = 0
while True:
    pub.publish(Float32(data=float(k)))
    k += 1
    time.sleep(0.005)
"""


def _streamed(mcap_file: Path) -> list[tuple[str, bytes]]:
    """(topic, data) of every message the mcap library streams from a torn file."""
    out, channels = [], {}
    with open(mcap_file, "rb") as f, contextlib.suppress(McapError, EOFError, ValueError, struct.error):
        for record in StreamReader(f).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                out.append((channels[record.channel_id], bytes(record.data)))
    return out


def _start_recorder(bag: Path, env: dict) -> subprocess.Popen:
    recorder = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.cli", "record", "--out", str(bag)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=REPO, text=True,
    )  # fmt: skip
    said = recorder.stdout.readline()  # once its node has subscribed to what it found
    assert said.startswith(f"recording into {bag}"), said
    return recorder


def test_a_recorder_killed_early_keeps_what_it_had_a_second_before(tmp_path, ros_env):
    from afford_bringup.bags.format import BagReader, NotClosedError

    script = tmp_path / "counter.py"
    script.write_text(PUBLISHER)
    publisher = subprocess.Popen([sys.executable, str(script)], env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    at_once, killed = tmp_path / "at_once", tmp_path / "killed"
    try:
        recorder = _start_recorder(at_once, ros_env)  # killed the moment it says it records
        recorder.kill()
        recorder.wait(timeout=10)
        recorder = _start_recorder(killed, ros_env)  # killed within a second of its data
        deadline = time.monotonic() + 60

        def has_its_data(streamed) -> bool:
            # (the latched message comes when its own subscription matches, which on a busy
            # machine can be after the first 20 counts)
            return sum(t == "/count" for t, _ in streamed) >= 20 and any(t == "/latched" for t, _ in streamed)

        while time.monotonic() < deadline and not has_its_data(_streamed(killed / "killed_0.mcap")):
            time.sleep(0.1)
        seen = _streamed(killed / "killed_0.mcap")
        recorder.kill()
        recorder.wait(timeout=10)
    finally:
        publisher.terminate()
        publisher.wait(timeout=10)
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()

    # The header and the schemas are there from the start: the bag is repairable, empty or not.
    assert not (at_once / "metadata.yaml").exists()
    repaired = afford("bag", "repair", str(at_once), env=ros_env)
    assert repaired.returncode == 0 and "messages kept" in repaired.stdout, repaired.stdout + repaired.stderr
    with open(at_once / "at_once_0.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None

    # What the mcap library streams of the torn file: everything up to its last record.
    assert not (killed / "metadata.yaml").exists()
    streamed = _streamed(killed / "killed_0.mcap")
    assert len(streamed) >= len(seen) and sum(t == "/count" for t, _ in seen) >= 20
    with pytest.raises(NotClosedError):  # replay and render refuse it and say how to repair it
        BagReader(killed)
    info = afford("bag", "info", str(killed), env=ros_env)
    assert info.returncode == 0 and "not closed" in info.stdout and f"messages  {len(streamed)}" in info.stdout

    repaired = afford("bag", "repair", str(killed), env=ros_env)
    assert repaired.returncode == 0, repaired.stderr
    assert f"{len(streamed)} messages kept" in repaired.stdout
    meta = yaml.safe_load((killed / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == len(streamed)
    msgs = independent_messages(killed / meta["relative_file_paths"][0])  # now with a summary
    values = [d.data for t, _, _, d in msgs if t == "/count"]
    assert values == [float(v) for v in range(int(values[0]), int(values[0]) + len(values))]  # no gap
    assert [d.data for t, _, _, d in msgs if t == "/latched"] == ["hello"]
    with open(killed / meta["relative_file_paths"][0], "rb") as f:
        assert make_reader(f).get_summary() is not None


def test_bad_input_fails_with_one_clear_error(tmp_path, team_bag):
    from afford_bringup.bags.format import TopicInfo
    from afford_bringup.bags.journal import BagWriter

    bag, _ = team_bag

    def fails(*args, says):
        proc = afford_here(*args)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr and proc.stderr.count("afford: error:") == 1, proc.stderr
        assert says in proc.stderr, proc.stderr

    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("hello")
    fails("bag", "info", str(tmp_path / "empty"), says="is not a bag")
    (tmp_path / "fake").mkdir()
    (tmp_path / "fake" / "fake_0.mcap").write_text("this is not mcap at all, just some text")
    fails("bag", "info", str(tmp_path / "fake"), says="is not an MCAP bag")
    fails("replay", str(tmp_path / "nowhere"), says="no such file or directory")

    strange = tmp_path / "strange"
    writer = BagWriter(strange)
    writer.add_topic(TopicInfo("/thing", "fake_msgs/msg/Thing", [], "RIHS01_" + "0" * 64, "int32 value\n"))
    writer.write("/thing", b"\x00\x01\x00\x00\x07\x00\x00\x00", 1_000_000_000)
    writer.close()
    info = afford_here("bag", "info", str(strange))  # inspecting it is fine
    assert info.returncode == 0 and "fake_msgs/msg/Thing" in info.stdout
    fails("replay", str(strange), says="unknown message type fake_msgs/msg/Thing")
    fails("replay", str(bag), "--topics", "/nothing_like_this", "/nor/*/this", says="matches no topic")
    fails("replay", str(bag), "--rate", "0", says="--rate: must be a positive number")
    fails("team", str(bag.parent / "team.yaml"), "--record", str(bag), says="already exists")


def test_foxglove_live_view(tmp_path, ros_env):
    import socket

    from foxglove_client import FoxgloveClient
    from rclpy.serialization import deserialize_message
    from rosgraph_msgs.msg import Clock

    config = tmp_path / "live.yaml"
    config.write_text(yaml.safe_dump({
        # Long enough that a loaded machine cannot end the run before the client has
        # subscribed (an episode ends once its targets are done: 84 ticks here, 42 s at
        # 2 Hz, six of them); the test stops the team with Ctrl-C once it has its ticks.
        "scenario": {"robots": 3, "targets": 40, "seed": 2, "max_steps": 3000},
        "stepping": {"mode": "realtime", "rate_hz": 2},
        "episodes": 6,
    }))  # fmt: skip
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    team = subprocess.Popen(
        # A loaded CI machine may take more than the default 30 s to bring four processes up.
        [sys.executable, "-m", "afford_bringup.cli", "team", str(config), "--foxglove", str(port), "--start-timeout", "150"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # a background pytest ignores it
    )  # fmt: skip
    client = None
    try:
        client = FoxgloveClient(port, timeout_s=180)  # the first tick waits for the start
        assert " 101 " in client.status_line
        channels = {}
        while "/clock" not in channels:
            opcode, payload = client.frame()
            if opcode == 1:
                op = json.loads(payload)
                if op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
        for topic in ("/world/targets", "/robot_0/pose", "/viz/markers"):
            assert topic in channels, topic
        assert channels["/clock"]["encoding"] == "cdr" and channels["/clock"]["schemaEncoding"] == "ros2msg"
        assert channels["/clock"]["schemaName"] == "rosgraph_msgs/msg/Clock"
        client.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/clock"]["id"]}]})
        ticks = []
        while len(ticks) < 3 or not ticks[-3] < ticks[-2] < ticks[-1]:  # (not across an episode's end)
            opcode, payload = client.frame()
            if opcode == 2 and payload[0] == 0x01:
                sub_id, _log_time = struct.unpack_from("<IQ", payload, 1)
                assert sub_id == 7
                msg = deserialize_message(payload[13:], Clock)
                ticks.append(msg.clock.sec * 10 + msg.clock.nanosec // 100_000_000)
        team.send_signal(signal.SIGINT)
        out, err = team.communicate(timeout=60)
    except (ConnectionError, TimeoutError) as exc:
        running = team.poll() is None
        team.kill()
        out, err = team.communicate(timeout=60)
        how = "was still running (killed now)" if running else f"had exited {team.returncode}"
        raise AssertionError(f"{exc!r} from the server; afford team {how}: {err[-3000:]}") from None
    finally:
        if client is not None:
            client.close()
        if team.poll() is None:
            team.kill()
            team.wait()
    assert team.returncode == 130 and "afford: interrupted" in err, err
    assert f"ws://127.0.0.1:{port}" in out


def test_single_process_team_records_from_tick_0(tmp_path, ros_env, team_bag):
    from afford_bringup.bags.format import BagReader
    from sim_node import messages

    _, recorded = team_bag
    bag = tmp_path / "single"
    result = afford("team", str(team_bag[0].parent / "team.yaml"), "--single-process", "--record", str(bag),
                    "--json", str(tmp_path / "r.json"), env=ros_env)  # fmt: skip
    assert result.returncode == 0, result.stderr
    reader = BagReader(bag)
    steps = recorded["steps"]
    assert [messages.stamp_tick(m.clock) for _, m in reader.decoded("/clock")] == list(range(steps + 1))
    for k in range(5):
        ticks = [messages.read_command(m)[0] for _, m in reader.decoded(f"/robot_{k}/cmd_vel")]
        assert ticks[:steps] == list(range(steps)), k


def test_replay_rate_loop_and_topic_filter(team_bag, tmp_path, ros_env):
    from afford_bringup.bags.format import BagReader
    from sim_node import messages

    bag, result = team_bag
    copy = tmp_path / "looped"
    recorder = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.cli", "record", "--out", str(copy), "--topics", "/clock", "/world/*"],
        env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    replay = subprocess.Popen(
        [sys.executable, "-m", "afford_bringup.cli", "replay", str(bag), "--topics", "/clock", "--rate", "4", "--loop",
         "--wait-for-subscribers", "30"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 90
        rounds = 0
        while rounds < 3 and time.monotonic() < deadline:
            line = replay.stderr.readline()
            rounds += line.startswith("round ")
        assert rounds >= 3
    finally:
        replay.send_signal(signal.SIGINT)
        replay.communicate(timeout=30)
        time.sleep(0.5)
        recorder.send_signal(signal.SIGINT)
        recorder.communicate(timeout=30)
    assert replay.returncode == 0 and recorder.returncode == 0
    got = BagReader(copy)
    assert set(got.topics) == {"/clock"}  # only what was replayed
    ticks = [messages.stamp_tick(m.clock) for _, m in got.decoded("/clock")]
    one = list(range(result["steps"] + 1))
    assert ticks[: 2 * len(one)] == one + one  # whole rounds, in order
    # --rate 4: a round takes a quarter of the recorded span of /clock
    times = [m.log_time_ns for m in got.iter(["/clock"])]
    span = (times[len(one) - 1] - times[0]) / 1e9
    original = [m.log_time_ns for m in BagReader(bag).iter(["/clock"])]
    assert span < (original[-1] - original[0]) / 1e9 / 2


def test_grid_team_recording_and_counterfactual(tmp_path, ros_env):
    """A grid team with CBBA robots: its map and bids are recorded, and each robot's
    recorded inputs give back its recorded decisions under its own policy."""
    from afford_bringup.bags.format import BagReader
    from afford_bringup.launch.team_config import load_team

    bag = tmp_path / "grid_bag"
    config = REPO / "ros2_ws" / "grid_team.yaml"
    team = afford("team", str(config), "--record", str(bag), env=ros_env)
    assert team.returncode == 0, team.stderr
    reader = BagReader(bag)
    assert reader.topics["/world/map"].count == 1 and reader.topics["/world/map"].qos[0]["durability"] == "transient_local"
    assert reader.topics["/cbba/bids"].count > 0
    robots = load_team(config).robots
    for name in ("robot_0", "robot_1", "robot_3"):
        cf = afford_here("replay", str(bag), "--as", name, "--policy", robots[name].policy, "--json", str(tmp_path / "cf.json"))
        assert cf.returncode == 0, cf.stderr
        data = json.loads((tmp_path / "cf.json").read_text())
        assert data["decisions"] > 0 and data["differences"] == 0, (name, robots[name].policy)
    # The grid run renders on its map, and its recorded inputs replay to its recorded summary.
    from PIL import Image

    from afford_bringup.bags.counterfactual import rescore
    from afford_bringup.bags.format import episode_summaries

    drawn = afford_here("render", str(bag), "--out", str(tmp_path / "g.png"))
    assert drawn.returncode == 0, drawn.stderr
    assert Image.open(tmp_path / "g.png").size[0] > 300
    (recorded,) = episode_summaries(reader)
    (replayed,) = rescore(str(bag))
    for key in ("targets_completed", "targets_total", "steps", "makespan", "credit", "visits"):
        assert replayed[key] == recorded[key], key


def test_bench_record_offline_writes_closes_and_reads_every_message(tmp_path):
    ran = afford_here("bench", "record", "--offline", "500", "--json", str(tmp_path / "b.json"))
    assert ran.returncode == 0, ran.stderr
    figures = json.loads((tmp_path / "b.json").read_text())
    assert figures["messages"] == figures["read"] == 500
    assert min(figures["write_per_s"], figures["close_per_s"], figures["read_per_s"]) > 0
    assert "500 messages of 100 bytes: written" in ran.stdout
