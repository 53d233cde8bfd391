"""Events of a log folder (`events/<name>.csv`, a `stamp_ns` column).

The reader's validation, the writer, `LogFolder.events`, and events converted from ROS 1 / ROS 2
bag topics (rosbags).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import assert_one_line_error, run_cli

from fewshot_seg.core.errors import FewshotError
from fewshot_seg.formats.logs import LogFolder, LogWriter, read_events, write_events
from tests.support.world import write_synthetic_log

# Nanosecond stamps of 2023: 19 digits, which a float64 parse would round to 256 ns.
T0 = 1_700_000_000_123_456_789


def test_read_events_sorts_dedups_and_keeps_every_nanosecond(tmp_path: Path) -> None:
    path = tmp_path / "interventions.csv"
    path.write_text(
        f"note,stamp_ns\ntake-over,{T0 + 7}\nestop, {T0 + 1}\nagain,{T0 + 7}\nfirst,{T0 - 3}\n"
    )
    stamps = read_events(path)
    assert stamps.dtype == np.int64
    np.testing.assert_array_equal(stamps, [T0 - 3, T0 + 1, T0 + 7])
    header_only = tmp_path / "none.csv"
    header_only.write_text("stamp_ns\n")
    assert read_events(header_only).dtype == np.int64 and read_events(header_only).size == 0


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("stamp,x\n1,2\n", "no 'stamp_ns' column"),
        (f"stamp_ns\n{T0}\n1.5\n", "row 3: stamp_ns '1.5' is not an integer"),
        (f"stamp_ns\n{T0}\nsoon\n", "'soon' is not an integer"),
        ("stamp_ns,x\n,3\n", "row 2: stamp_ns '' is not an integer"),
        (f"stamp_ns\n{T0}\n-5\n", "row 3: stamp_ns '-5' is negative"),
        ("stamp_ns\n99999999999999999999\n", "exceeds int64"),
        ("", "empty file"),
    ],
)
def test_read_events_rejects_bad_files(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "user_events.csv"
    path.write_text(text)
    with pytest.raises(FewshotError) as err:
        read_events(path)
    assert err.value.path == str(path)
    assert fragment in err.value.message
    with pytest.raises(FewshotError, match="no such file"):
        read_events(tmp_path / "absent.csv")


def test_log_folder_events_round_trip_through_the_writer(tmp_path: Path) -> None:
    src = write_synthetic_log(tmp_path / "src", scans=2, image_size=(32, 24))
    log = LogFolder(src)
    assert log.event_names() == []
    absent = log.events("interventions")
    assert absent.dtype == np.int64 and absent.size == 0

    with LogWriter(tmp_path / "dst") as writer:
        writer.calibration = log.calibration
        for stamp, xyz, q in zip(
            log.poses.stamps, log.poses.translations, log.poses.quaternions, strict=True
        ):
            writer.add_pose(int(stamp), xyz, q)
        for ref in log.iter_scans():
            writer.write_scan(ref.lidar, ref.stamp, np.zeros((1, 4), np.float32))
        writer.write_events("interventions", np.array([T0 + 9, T0, T0 + 9]))
        with pytest.raises(FewshotError, match="event name"):
            writer.write_events("../escape", np.array([T0]))
    out = LogFolder(tmp_path / "dst")
    assert out.event_names() == ["interventions"]
    np.testing.assert_array_equal(out.events("interventions"), [T0, T0 + 9])
    assert (tmp_path / "dst/events/interventions.csv").read_text().splitlines()[0] == "stamp_ns"
    with pytest.raises(ValueError):
        write_events(tmp_path / "bad.csv", np.array([1.5]))
    # A corrupt events file of a log names that file.
    (tmp_path / "dst/events/interventions.csv").write_text("stamp_ns\nlater\n")
    with pytest.raises(FewshotError) as err:
        out.events("interventions")
    assert err.value.path.endswith("events/interventions.csv")


# --- events from ROS bags -------------------------------------------------------------------

pytest.importorskip("rosbags")

from tests.support.bags import BagBuilder, write_bag, write_messages  # noqa: E402

TOPICS = {
    "ontology": "offroad6",
    "vehicle_frame": "base_link",
    "pose": {"odometry": "/odom"},
    "lidars": {"top": {"topic": "/top/points"}},
    "cameras": {"front": {"image": "/front/image", "info": "/front/camera_info"}},
    "events": {
        "interventions": {"topic": "/autonomy/intervention"},
        "estops": {"topic": "/estop"},
        "marks": {"topic": "/operator/mark"},
    },
}
#: The autonomy-disengaged flag, published at 10 Hz: take-overs are its rising edges.
FLAG = [True, True, False, False, True, True, False, False]
FLAG_EDGES = [0, 4]
MS = 1_000_000


def write_event_bag(bag: Path, ros1: bool, t0: int) -> dict[str, list[int]]:
    """A bag of event topics only; returns the stamps each event file must hold."""
    b = BagBuilder(ros1)
    T = b.T
    messages: list[tuple[str, str, int, object]] = []
    for i, value in enumerate(FLAG):
        messages.append(
            ("/autonomy/intervention", "std_msgs/msg/Bool", t0 + i * 100 * MS, T[
                "std_msgs/msg/Bool"
            ](data=value))
        )  # fmt: skip
    # Stamped when the button was pressed, recorded 40 ms later: the header stamp counts.
    estops = [t0 + 120 * MS, t0 + 650 * MS]
    for stamp in estops:
        point = T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0)
        msg = T["geometry_msgs/msg/PointStamped"](header=b.header(stamp, "base_link"), point=point)
        messages.append(("/estop", "geometry_msgs/msg/PointStamped", stamp + 40 * MS, msg))
    # No header: the receive time counts.
    marks = [t0 + 333 * MS]
    for stamp in marks:
        messages.append(("/operator/mark", "std_msgs/msg/Empty", stamp, T["std_msgs/msg/Empty"]()))
    write_messages(bag, messages, b)
    return {
        "interventions": [t0 + i * 100 * MS for i in FLAG_EDGES],
        "estops": estops,
        "marks": marks,
    }


@pytest.fixture(scope="module")
def source_log(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("events_src")
    return write_synthetic_log(root / "log", scans=3, image_size=(40, 30))


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
def test_bag_event_topics_become_event_files(source_log: Path, tmp_path: Path, ros1: bool) -> None:
    drive = write_bag(source_log, tmp_path / ("drive.bag" if ros1 else "drive"), ros1)
    t0 = int(LogFolder(source_log).poses.stamps[0]) + 10**9
    events = tmp_path / ("events.bag" if ros1 else "events")
    expected = write_event_bag(events, ros1, t0)
    topics = tmp_path / "topics.yaml"
    topics.write_text(yaml.safe_dump(TOPICS, sort_keys=False))
    dst = tmp_path / "converted"
    result = run_cli("convert-log", "bag", drive, events, dst, "--topics", topics)
    assert result.code == 0, result.stderr
    assert "2 interventions" in result.stdout
    log = LogFolder(dst)
    assert log.event_names() == sorted(expected)
    for name, stamps in expected.items():
        np.testing.assert_array_equal(log.events(name), stamps, err_msg=name)
    assert log.num_scans() == 3  # the sensors still convert as before


def test_bag_event_topic_bad_inputs(source_log: Path, tmp_path: Path) -> None:
    drive = write_bag(source_log, tmp_path / "drive", ros1=False)
    topics = tmp_path / "topics.yaml"
    dst = tmp_path / "converted"
    plain = {k: v for k, v in TOPICS.items() if k != "events"}
    cases = [
        ({"interventions": {"topic": "/autonomy/intervention"}}, "/autonomy/intervention"),
        ({"interventions": "/autonomy/intervention"}, "event interventions: needs 'topic'"),
        (["/autonomy/intervention"], "'events' must map names"),
        ({"../up": {"topic": "/odom"}}, "event name '../up'"),
        ({"interventions": {"topic": "/top/points"}}, "already the lidar top"),
    ]
    for events, fragment in cases:
        topics.write_text(yaml.safe_dump(dict(plain, events=events), sort_keys=False))
        result = run_cli("convert-log", "bag", drive, dst, "--topics", topics)
        assert_one_line_error(result, fragment)
        assert not dst.exists()


def test_topics_example_documents_a_valid_events_key(tmp_path: Path) -> None:
    from fewshot_seg.formats.logs.topics import read_topics

    example = Path(__file__).resolve().parents[1] / "configs/mapping/topics_example.yaml"
    text = example.read_text()
    assert read_topics(example).events == {}  # commented out: bags without the topic convert
    block = text[text.index("# events:") :]
    uncommented = "\n".join(line.removeprefix("# ") for line in block.splitlines())
    topics = tmp_path / "topics.yaml"
    topics.write_text(text[: text.index("# events:")] + uncommented + "\n")
    cfg = read_topics(topics)
    assert cfg.events == {"interventions": "/autonomy/intervention", "estops": "/estop"}
    assert cfg.topics["/autonomy/intervention"] == ("event", "interventions")
