"""``./bee bag info DIR``: what ``ros2 bag info`` prints, from metadata.yaml *and* the MCAP files
(plain Python + ``mcap`` + PyYAML, no rclpy).

:func:`inspect` reads both sources independently: ``metadata.yaml`` (what rosbag2 tools trust) and
each ``.mcap`` file's summary statistics, or, for a file without summary (a recorder killed
mid-record), a CRC-checked scan of every complete record up to the first unreadable one. It returns
a :class:`BagInfo` whose ``problems`` say where the two disagree (per-topic counts, types,
time range, files) or that the bag is a crashed one; :func:`format_info` prints it in
``ros2 bag info``'s layout plus those lines. A path that is no bag raises :class:`BagInfoError`.
"""
from __future__ import annotations

import dataclasses
import datetime
from pathlib import Path
from typing import Any

import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import SeekingReader
from mcap.records import Channel, DataEnd, Footer, Message, Schema
from mcap.stream_reader import StreamReader

from bee_record.bag_read import BagError, check_mcap_magic
RECOVER_HINT = "python -m bee_record.bag_recover"


class BagInfoError(ValueError):
    """The path is not a bag directory or MCAP file (one line saying why)."""


@dataclasses.dataclass
class TopicStats:
    name: str
    type_name: str
    count: int
    serialization: str


@dataclasses.dataclass
class Source:
    """One view of the bag: from metadata.yaml or from the MCAP files."""
    topics: dict[str, TopicStats]
    start_ns: int | None
    end_ns: int | None
    message_count: int

    @property
    def duration_ns(self) -> int:
        return 0 if self.start_ns is None or self.end_ns is None else self.end_ns - self.start_ns


@dataclasses.dataclass
class BagInfo:
    path: Path
    files: list[Path]
    size_bytes: int
    storage_id: str
    ros_distro: str
    metadata: Source | None           # None: no (readable) metadata.yaml
    mcap: Source                      # summaries, or scans of files without one
    crashed_files: dict[str, str]     # file name -> why it has no summary / where the scan stopped
    custom_data: dict[str, str]
    problems: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems


def _check_magic(path: Path) -> None:
    """BagInfoError unless ``path`` is an MCAP file (bee_record's check, under this module's error)."""
    try:
        check_mcap_magic(path)
    except BagError as exc:
        raise BagInfoError(str(exc)) from None


def _read_summary(path: Path):
    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f).get_summary()
    except Exception:  # any failure to parse the file's tail: no summary (unfinished file)
        return None
    return summary if summary is not None and summary.statistics is not None else None


def _scan(path: Path) -> tuple[dict[str, TopicStats], int | None, int | None, str]:
    """Counts from every complete record of a file without summary; and where the scan stopped."""
    schemas: dict[int, str] = {}
    channels: dict[int, Channel] = {}
    topics: dict[str, TopicStats] = {}
    start = end = None
    stop = "end of file"
    with open(path, "rb") as f:
        last = 0
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    topics.setdefault(rec.topic, TopicStats(rec.topic, schemas.get(rec.schema_id, ""), 0,
                                                            rec.message_encoding))
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        stop = f"message on unknown channel {rec.channel_id} after byte {last}"
                        break
                    topics[ch.topic].count += 1
                    start = rec.log_time if start is None else min(start, rec.log_time)
                    end = rec.log_time if end is None else max(end, rec.log_time)
                elif isinstance(rec, (DataEnd, Footer)):
                    stop = "data section complete, summary unreadable"
                    break
                last = f.tell()
        except EndOfFile:
            stop = f"file ends inside a record after byte {last}"
        except Exception as exc:  # any unreadable record ends what can be counted
            stop = f"unreadable record after byte {last} ({type(exc).__name__})"
    return topics, start, end, stop


def _from_summary(summary) -> tuple[dict[str, TopicStats], int | None, int | None]:
    stats = summary.statistics
    topics: dict[str, TopicStats] = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        t = topics.setdefault(ch.topic, TopicStats(ch.topic, schema.name if schema else "", 0, ch.message_encoding))
        t.count += stats.channel_message_counts.get(cid, 0)
    if stats.message_count == 0:
        return topics, None, None
    return topics, stats.message_start_time, stats.message_end_time


def _load_metadata(path: Path) -> tuple[dict[str, Any] | None, str]:
    meta = path / "metadata.yaml"
    if not meta.is_file():
        return None, ""
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError
    except (OSError, yaml.YAMLError, UnicodeDecodeError, KeyError, TypeError) as exc:
        return None, f"metadata.yaml unreadable ({type(exc).__name__}); ros2 bag info would refuse this bag"
    return info, ""


def _metadata_source(info: dict[str, Any]) -> Source:
    topics: dict[str, TopicStats] = {}
    for entry in info.get("topics_with_message_count") or []:
        tm = entry.get("topic_metadata", {}) if isinstance(entry, dict) else {}
        name = str(tm.get("name", "?"))
        topics[name] = TopicStats(name, str(tm.get("type", "")), int(entry.get("message_count", 0) or 0),
                                  str(tm.get("serialization_format", "")))
    count = int(info.get("message_count", 0) or 0)
    start = int((info.get("starting_time") or {}).get("nanoseconds_since_epoch", 0) or 0)
    duration = int((info.get("duration") or {}).get("nanoseconds", 0) or 0)
    return Source(topics, start if count else None, start + duration if count else None, count)


def inspect(bag: str | Path) -> BagInfo:
    """Both views of a bag directory (or of one ``.mcap`` file) and where they disagree."""
    path = Path(bag)
    if not path.exists():
        raise BagInfoError(f"bag path {str(path)!r} does not exist")
    problems: list[str] = []
    info, meta_problem = (None, "") if path.is_file() else _load_metadata(path)
    if meta_problem:
        problems.append(meta_problem)
    if path.is_file():
        files = [path]
    elif info is not None and info.get("relative_file_paths"):
        files = [path / Path(str(p)).name for p in info["relative_file_paths"]]
        missing = [f.name for f in files if not f.is_file()]
        if missing:
            problems.append(f"metadata.yaml lists file(s) {missing} that are missing")
            files = [f for f in files if f.is_file()]
        extra = sorted(set(p.name for p in path.glob("*.mcap")) - {f.name for f in files})
        if extra:
            problems.append(f"MCAP file(s) {extra} are not listed in metadata.yaml")
    else:
        files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagInfoError(f"{str(path)!r} is not a bag: no .mcap file"
                           + ("" if info is not None or meta_problem else " and no metadata.yaml"))
    mcap_topics: dict[str, TopicStats] = {}
    starts, ends, crashed = [], [], {}
    for f in files:
        _check_magic(f)
        summary = _read_summary(f)
        if summary is not None:
            topics, start, end = _from_summary(summary)
        else:
            topics, start, end, stop = _scan(f)
            crashed[f.name] = stop
        for name, t in topics.items():
            acc = mcap_topics.setdefault(name, TopicStats(name, t.type_name, 0, t.serialization))
            acc.count += t.count
        if start is not None:
            starts.append(start)
            ends.append(end)
    mcap = Source(mcap_topics, min(starts) if starts else None, max(ends) if ends else None,
                  sum(t.count for t in mcap_topics.values()))
    for name, why in crashed.items():
        problems.append(f"{name} has no MCAP summary/footer: crashed recorder (counted by a scan: {why}); "
                        f"rebuild it with `{RECOVER_HINT} {path}`")
    metadata = _metadata_source(info) if info is not None else None
    if path.is_dir() and info is None and not meta_problem:
        problems.append(f"no metadata.yaml: the record was not closed (crashed recorder?); "
                        f"ros2 bag info refuses it; rebuild it with `{RECOVER_HINT} {path}`")
    if metadata is not None:
        problems += _disagreements(metadata, mcap)
    custom = {str(k): str(v) for k, v in ((info or {}).get("custom_data") or {}).items()}
    return BagInfo(path=path, files=files, size_bytes=sum(f.stat().st_size for f in files),
                   storage_id=str((info or {}).get("storage_identifier", "mcap")),
                   ros_distro=str((info or {}).get("ros_distro", "")), metadata=metadata, mcap=mcap,
                   crashed_files=crashed, custom_data=custom, problems=problems)


def _disagreements(meta: Source, mcap: Source) -> list[str]:
    out = []
    for name in sorted(set(meta.topics) | set(mcap.topics)):
        a, b = meta.topics.get(name), mcap.topics.get(name)
        if a is None:
            out.append(f"topic {name}: in the MCAP file ({b.count} messages) but not in metadata.yaml")
        elif b is None:
            out.append(f"topic {name}: in metadata.yaml ({a.count} messages) but not in the MCAP file")
        else:
            if a.count != b.count:
                out.append(f"topic {name}: metadata.yaml says {a.count} messages, the MCAP file holds {b.count}")
            if a.type_name != b.type_name:
                out.append(f"topic {name}: metadata.yaml type {a.type_name}, MCAP schema {b.type_name}")
    if meta.message_count != sum(t.count for t in meta.topics.values()):
        out.append(f"metadata.yaml message_count {meta.message_count} is not the sum of its topics' counts")
    if (meta.start_ns, meta.end_ns) != (mcap.start_ns, mcap.end_ns):
        out.append(f"time range: metadata.yaml {_range(meta)}, MCAP file {_range(mcap)}")
    return out


def _range(s: Source) -> str:
    return "empty" if s.start_ns is None else f"{s.start_ns}..{s.end_ns} ns"


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    t = datetime.datetime.fromtimestamp(ns // 1_000_000_000, tz=datetime.timezone.utc)
    return f"{t:%b %d %Y %H:%M:%S}.{ns % 1_000_000_000:09d} UTC ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def format_info(b: BagInfo) -> str:
    """``ros2 bag info``'s layout (from metadata.yaml when present, else the MCAP files), then
    the MCAP files' own figures and every disagreement."""
    shown = b.metadata if b.metadata is not None else b.mcap
    label = "metadata.yaml" if b.metadata is not None else "MCAP files (no metadata.yaml)"
    w = 20
    lines = [f"{'Files:':<{w}}{b.files[0].name}"] + [" " * w + f.name for f in b.files[1:]]
    lines += [f"{'Bag size:':<{w}}{_size(b.size_bytes)}",
              f"{'Storage id:':<{w}}{b.storage_id}",
              f"{'ROS Distro:':<{w}}{b.ros_distro or '-'}",
              f"{'Duration:':<{w}}{shown.duration_ns / 1e9:.9f}s",
              f"{'Start:':<{w}}{_stamp(shown.start_ns)}",
              f"{'End:':<{w}}{_stamp(shown.end_ns)}",
              f"{'Messages:':<{w}}{shown.message_count}"]
    topics = sorted(shown.topics.values(), key=lambda t: t.name)
    if topics:
        nw = max(len(t.name) for t in topics)
        tw = max(len(t.type_name) for t in topics)
        for i, t in enumerate(topics):
            head = "Topic information: " if i == 0 else ""
            lines.append(f"{head:<{w}}Topic: {t.name:<{nw}} | Type: {t.type_name:<{tw}} | Count: {t.count} | "
                         f"Serialization Format: {t.serialization}")
    else:
        lines.append(f"{'Topic information:':<{w}}")
    lines.append(f"{'(source)':<{w}}{label}")
    if b.metadata is not None:
        lines.append(f"{'MCAP files:':<{w}}{b.mcap.message_count} messages, {_range(b.mcap)}"
                     + (" (scanned: no summary)" if b.crashed_files else " (summary statistics)"))
    if b.custom_data:
        lines.append(f"{'Custom data:':<{w}}" + ", ".join(f"{k}={v}" for k, v in sorted(b.custom_data.items())))
    if b.problems:
        lines += [f"WARNING: {p}" for p in b.problems]
    else:
        lines.append("metadata.yaml and the MCAP file agree")
    return "\n".join(lines)
