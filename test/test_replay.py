"""Bag replay: the recorded hand closing and opening around the 0.020 m cube, into cage_node.

The bags (test/data/bags/, written by scripts/make_bags.py, sqlite3 and MCAP) follow the
story of make_bags.TIMELINE.  Played into a node at twice the recorded speed, every verdict
whose joint-state stamp falls in a hold phase of the story must be that phase's answer
(ramps in between may give anything), each hold must get one, and ~/free_components must
follow the verdicts.  Also: `cage-ros replay` as a user runs it, and clear errors for bags
it cannot play.
"""

from __future__ import annotations

import importlib.util
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from node_harness import CLOSED, Cage, graph, watchdog  # noqa: F401 (autouse fixture)

pytest.importorskip("rclpy")
from cage_ros_interfaces.msg import CageVerdict  # noqa: E402

from cage_ros import replay  # noqa: E402
from cage_ros.cli import main as cli_main  # noqa: E402
from cage_ros.ros_convert import stamp_to_ns  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("make_bags", ROOT / "scripts" / "make_bags.py")
make_bags = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("make_bags", make_bags)
_spec.loader.exec_module(make_bags)

CAGED, ESCAPES = CageVerdict.CAGED, CageVerdict.ESCAPES
#: the answer of each hold phase of the story: (verdict, free components)
EXPECTED = {
    "open": (ESCAPES, 1),
    "closed": (CAGED, 2),
    "lifted": (ESCAPES, 2),        # the cube above the fingertips: outside the cage (still there)
    "closed_again": (CAGED, 2),
    "open_again": (ESCAPES, 1),
}
HOLDS = [p.label for p in make_bags.TIMELINE if p.hold]
END_NS = make_bags.BASE_TIME_NS + int(make_bags.DURATION * 1e9)


def bag(storage: str) -> Path:
    return make_bags.bag_path(storage)


def test_timeline_and_expectations_agree():
    assert HOLDS == list(EXPECTED), "every hold phase of the story needs an expected answer"


def test_bags_match_their_generator(tmp_path):
    """The stored bags are what scripts/make_bags.py writes (regenerate them if this fails)."""
    from rosbags.rosbag2 import Reader

    assert make_bags.main(["--out", str(tmp_path)]) == 0
    for storage in make_bags.STORAGES:
        with Reader(bag(storage)) as stored, Reader(make_bags.bag_path(storage, tmp_path)) as fresh:
            meta = yaml.safe_load((bag(storage) / "metadata.yaml").read_text())
            assert meta["rosbag2_bagfile_information"]["storage_identifier"] == storage
            assert meta["rosbag2_bagfile_information"]["version"] == 9
            a = [(c.topic, t, bytes(d)) for c, t, d in stored.messages()]
            b = [(c.topic, t, bytes(d)) for c, t, d in fresh.messages()]
            assert a == b, f"{bag(storage)} differs from what scripts/make_bags.py writes"
            assert {t.msgtype for t in stored.topics.values()} == set(replay.PLAYABLE.values())


@pytest.mark.parametrize("storage", make_bags.STORAGES)
def test_replay_sequence_of_verdicts_and_free_components(storage):
    with graph() as g:
        helper = g.helper("replay_player")
        c = Cage(g, helper, "cage_node")  # the bag's object pose is on /cage_node/object_pose
        try:
            assert c.call(c.request(joints=CLOSED)).success  # warm the engine's worker pool
            published: dict[int, float] = {}

            def on_publish(topic, msg):
                if topic == c.joint_topic:
                    published[stamp_to_ns(msg.header.stamp)] = time.monotonic()

            # at the recorded rate every hold phase lasts 1 s or more of wall time: time enough
            # for the node to answer its first state even on a loaded machine
            stats = replay.play(helper, bag(storage), rate=1.0, remaps={"/joint_states": c.joint_topic},
                                on_publish=on_publish)
            assert stats.published == {c.joint_topic: 105, "/cage_node/object_pose": 105}
            final_start = make_bags.BASE_TIME_NS + int(make_bags.TIMELINE[-1].start * 1e9)
            c.verdicts.wait_for(lambda ms: any(final_start <= stamp_to_ns(m.header.stamp) < END_NS for m in ms),
                                30, "a verdict for the bag's final phase")
            pairs = [(m, t) for m, t in zip(c.verdicts.snapshot(), list(c.verdicts.times))
                     if make_bags.BASE_TIME_NS <= stamp_to_ns(m.header.stamp) < END_NS]
            verdicts = [m for m, _ in pairs]
        finally:
            c.close()

    by_phase: dict[str, list] = {label: [] for label in HOLDS}
    for m in verdicts:
        phase = make_bags.phase_of_stamp(stamp_to_ns(m.header.stamp))
        if phase.hold:
            by_phase[phase.label].append((m.verdict, m.free_components))
    wrong = {label: got for label, got in by_phase.items()
             if not got or any(v != EXPECTED[label] for v in got)}
    assert not wrong, f"{storage}: unexpected answers in hold phases {wrong} (expected {EXPECTED})"
    sequence = [by_phase[label][-1] for label in HOLDS]
    assert sequence == [EXPECTED[label] for label in HOLDS]
    # ~/free_components follows the verdicts (same values, same order)
    counts = [m.data for m in c.components.snapshot()]
    dedup = lambda xs: [x for i, x in enumerate(xs) if i == 0 or xs[i - 1] != x]  # noqa: E731
    assert dedup(counts)[-len(dedup([m.free_components for m in verdicts])):] == \
        dedup([m.free_components for m in verdicts])
    latencies = [t - published[stamp_to_ns(m.header.stamp)] for m, t in pairs
                 if stamp_to_ns(m.header.stamp) in published]
    print(f"\n{storage}: {len(verdicts)} verdicts, latency from joint state to verdict: median "
          f"{statistics.median(latencies):.2f} s, max {max(latencies):.2f} s")


def test_replay_command_line_plays_into_a_node():
    """`cage-ros replay BAG --rate 4 --remap …` as its own process, into an in-process node."""
    with graph() as g:
        helper = g.helper("replay_cli_test")
        c = Cage(g, helper, "cage_node")
        try:
            cmd = [sys.executable, "-m", "cage_ros.cli", "replay", str(bag("mcap")), "--rate", "4",
                   "--remap", f"/joint_states:={c.joint_topic}"]
            env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
            assert done.returncode == 0, done.stderr
            assert "played 210 messages" in done.stderr, done.stderr
            final_start = make_bags.BASE_TIME_NS + int(make_bags.TIMELINE[-1].start * 1e9)
            # verdicts for the bag's last phase (not the node's own "waiting" verdict, stamped now)
            last = c.verdicts.wait_for(
                lambda ms: [m for m in ms if final_start <= stamp_to_ns(m.header.stamp) < END_NS], 30,
                "the verdict for the bag's final (open) posture")[-1]
            assert last.verdict == ESCAPES and last.free_components == 1
            assert c.node.stats().object_poses_accepted > 0
        finally:
            c.close()


def _write_bag(path: Path, topic: str, msgtype: str, payloads: list[bytes]):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9) as w:
        conn = w.add_connection(topic, msgtype, typestore=ts)
        for i, data in enumerate(payloads):
            w.write(conn, 1_000_000_000 + i * 1000, data)


def test_replay_errors_are_clear(tmp_path, capsys):
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    chatter = tmp_path / "chatter"
    String = ts.types["std_msgs/msg/String"]
    _write_bag(chatter, "/chatter", "std_msgs/msg/String", [ts.serialize_cdr(String(data="hi"), "std_msgs/msg/String")])
    with pytest.raises(replay.BagError, match=r"no joint_states topic .*its topics: /chatter \(std_msgs/msg/String\)"):
        replay.inspect_bag(chatter)
    with pytest.raises(replay.BagError, match="bag not found"):
        replay.inspect_bag(tmp_path / "nothing_here")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(replay.BagError, match="is not a rosbag2 bag"):
        replay.inspect_bag(tmp_path / "empty_dir")

    # damaged storage: a truncated MCAP file, a corrupted sqlite3 database
    import shutil

    for storage, damage in (("mcap", "truncate"), ("sqlite3", "overwrite")):
        copy = tmp_path / f"damaged_{storage}"
        shutil.copytree(bag(storage), copy)
        data = next(f for f in copy.iterdir() if f.suffix in (".mcap", ".db3"))
        size = data.stat().st_size
        with open(data, "r+b") as f:
            if damage == "truncate":
                f.truncate(size // 2)
            else:
                f.seek(size // 2)
                f.write(b"\xff" * 20000)
        assert cli_main(["replay", str(copy)]) == 2
        err = capsys.readouterr().err
        assert f"cage-ros replay: error: cannot read bag {copy}" in err, err

    assert cli_main(["replay", str(bag("mcap")), "--rate", "0"]) == 2
    assert "--rate must be a finite number > 0" in capsys.readouterr().err
    assert cli_main(["replay", str(chatter)]) == 2
    assert "no joint_states topic" in capsys.readouterr().err


def test_replay_refuses_undecodable_messages(tmp_path):
    bad = tmp_path / "garbage"
    _write_bag(bad, "/joint_states", "sensor_msgs/msg/JointState", [b"\x00\x01\x00\x00" + b"\xff" * 40])
    with graph() as g:
        node = g.helper("replay_garbage")
        with pytest.raises(replay.BagError, match=r"cannot be decoded as sensor_msgs/msg/JointState"):
            replay.play(node, bad, wait_for_subscribers=0.0)
