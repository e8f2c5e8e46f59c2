"""rosbag2 (Jazzy) compatible MCAP bag writer for raw CDR messages.

A bag is a directory ``<name>/`` holding ``<name>_0.mcap`` and, once closed, ``metadata.yaml``
(version 9).  The MCAP file has profile ``ros2``, one ``ros2msg`` schema per type (full definition,
see :mod:`bee_record.msg_definitions`), one ``cdr`` channel per topic whose metadata carries
``offered_qos_profiles`` (YAML string) and ``topic_type_hash``, zstd/lz4-compressed chunks with
message indexes, a summary with statistics, and a ``rosbag2`` Metadata record with
``serialized_metadata`` written at open and at close (as rosbag2's MCAP storage plugin does).
Messages keep ``log_time`` = receive time and ``publish_time`` = source time (ns), sequence 0.

Crash behaviour: the header is on disk as soon as the writer is constructed, and the open chunk
is written out (``mcap.Writer.flush``) every ``flush_period_s`` of *log* time, so a writer killed
with SIGKILL loses at most the messages since the last flush (plus the summary, footer and
``metadata.yaml``; :func:`bee_record.bag_recover.recover` rebuilds those).  ``metadata.yaml`` is only
written by :meth:`BagWriter.close`, so its presence means "closed cleanly or recovered".
Flushes reach the OS (they survive a killed process) but are not fsync'ed (not a power loss).

Not thread-safe: call from one thread (the recorder node's executor thread) or hold a lock.
Plain Python + ``mcap`` + PyYAML, no rclpy.
"""
from __future__ import annotations

import dataclasses
import errno
import math
import os
import shutil
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import yaml
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from bee_common.atomic_io import atomic_write_text
from bee_record import msg_definitions

if not hasattr(Writer, "flush"):  # periodic flushing is what bounds crash loss
    raise ImportError("bee_record.bag needs mcap >= 1.6 (mcap.writer.Writer.flush)")

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_IDENTIFIER = "mcap"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
ROSBAG2_METADATA_NAME = "rosbag2"
LIBRARY = f"bee_record.bag; {LIBRARY_IDENTIFIER}"

# RMW_DURATION_INFINITE as rosbag2 writes it: {sec: 9223372036, nsec: 854775807}.
INFINITE_DURATION = (9223372036, 854775807)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}
# Values rmw_qos_*_policy_to_str produces (rosbag2 v9 metadata), plus "unknown".
_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "best_available", "unknown")
_DURABILITY = ("system_default", "transient_local", "volatile", "best_available", "unknown")
_LIVELINESS = ("system_default", "automatic", "manual_by_topic", "best_available", "unknown")
_QOS_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan",
             "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions")
_DURATION_KEYS = ("deadline", "lifespan", "liveliness_lease_duration")


def _duration(name: str, value: Any) -> dict[str, int]:
    if isinstance(value, Mapping):
        sec, nsec = value.get("sec"), value.get("nsec")
    elif isinstance(value, (tuple, list)) and len(value) == 2:
        sec, nsec = value
    else:
        raise ValueError(f"{name} must be (sec, nsec) or {{sec, nsec}}, got {value!r}")
    for part in (sec, nsec):
        if isinstance(part, bool) or not isinstance(part, int) or part < 0:
            raise ValueError(f"{name} must hold non-negative integers, got {value!r}")
    return {"sec": sec, "nsec": nsec}


def _choice(name: str, value: Any, allowed: Sequence[str]) -> str:
    if not isinstance(value, str) or value.lower() not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")
    return value.lower()


def qos_profile_dict(reliability: str = "reliable", durability: str = "volatile",
                     history: str = "keep_last", depth: int = 10, *,
                     deadline: Any = INFINITE_DURATION, lifespan: Any = INFINITE_DURATION,
                     liveliness: str = "automatic",
                     liveliness_lease_duration: Any = INFINITE_DURATION,
                     avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One rosbag2 v9 ``offered_qos_profiles`` entry (rosbag2's key order).

    Policies are rmw strings (``reliable``/``best_effort``, ``volatile``/``transient_local``,
    ``keep_last``/``keep_all``, ...); durations are ``(sec, nsec)`` (default: infinite).
    """
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 0:
        raise ValueError(f"depth must be a non-negative integer, got {depth!r}")
    if not isinstance(avoid_ros_namespace_conventions, bool):
        raise ValueError("avoid_ros_namespace_conventions must be a bool, "
                         f"got {avoid_ros_namespace_conventions!r}")
    return {
        "history": _choice("history", history, _HISTORY),
        "depth": depth,
        "reliability": _choice("reliability", reliability, _RELIABILITY),
        "durability": _choice("durability", durability, _DURABILITY),
        "deadline": _duration("deadline", deadline),
        "lifespan": _duration("lifespan", lifespan),
        "liveliness": _choice("liveliness", liveliness, _LIVELINESS),
        "liveliness_lease_duration": _duration("liveliness_lease_duration",
                                               liveliness_lease_duration),
        "avoid_ros_namespace_conventions": avoid_ros_namespace_conventions,
    }


def check_qos_profiles(qos_profiles: Iterable[Mapping[str, Any]]) -> tuple[dict[str, Any], ...]:
    """Validated copies (rosbag2 key order) of v9 QoS entries; ValueError naming qos_profiles."""
    if isinstance(qos_profiles, (str, bytes, Mapping)):
        raise ValueError("qos_profiles must be a list of QoS dicts (see qos_profile_dict)")
    out = []
    for i, profile in enumerate(qos_profiles):
        if not isinstance(profile, Mapping):
            raise ValueError(f"qos_profiles[{i}] must be a dict, got {profile!r}")
        missing = [k for k in _QOS_KEYS if k not in profile]
        if missing:
            raise ValueError(f"qos_profiles[{i}] lacks {', '.join(missing)}")
        try:
            out.append(qos_profile_dict(
                profile["reliability"], profile["durability"], profile["history"],
                profile["depth"], deadline=profile["deadline"], lifespan=profile["lifespan"],
                liveliness=profile["liveliness"],
                liveliness_lease_duration=profile["liveliness_lease_duration"],
                avoid_ros_namespace_conventions=profile["avoid_ros_namespace_conventions"]))
        except ValueError as exc:
            raise ValueError(f"qos_profiles[{i}]: {exc}") from None
    return tuple(out)


def serialize_qos_profiles(qos_profiles: Sequence[Mapping[str, Any]]) -> str:
    """The channel-metadata form of ``offered_qos_profiles``: a YAML string of the v9 sequence."""
    return yaml.safe_dump([dict(p) for p in qos_profiles], sort_keys=False,
                          default_flow_style=False)


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: name, ``pkg/msg/Type``, v9 QoS entries, RIHS01 hash, message count."""

    name: str
    type_name: str
    qos_profiles: tuple[dict[str, Any], ...]
    type_hash: str
    message_count: int


def bag_metadata(*, relative_file: str, topics: Sequence[TopicInfo], start_ns: int, end_ns: int,
                 custom_data: Mapping[str, str]) -> dict[str, Any]:
    """rosbag2 ``BagMetadata`` (v9) as a mapping, in rosbag2's key order.

    ``start_ns``/``end_ns``: earliest/latest log time [ns] (ignored when there are no messages).
    """
    count = sum(t.message_count for t in topics)
    start = start_ns if count else 0
    duration = end_ns - start_ns if count else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_IDENTIFIER,
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type_name,
                                "serialization_format": MESSAGE_ENCODING,
                                "offered_qos_profiles": [dict(p) for p in t.qos_profiles],
                                "type_description_hash": t.type_hash},
             "message_count": t.message_count}
            for t in topics],
        # MCAP chunk compression is internal to the storage: rosbag2 compression stays empty.
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [relative_file],
        "files": [{"path": relative_file,
                   "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration},
                   "message_count": count}],
        "custom_data": dict(custom_data),
        "ros_distro": ROS_DISTRO,
    }


def dump_yaml(data: Any) -> str:
    """Block-style YAML in insertion order (what rosbag2 and rosbags both read)."""
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, allow_unicode=True)


def write_metadata_yaml(bag_dir: Path, metadata: Mapping[str, Any]) -> Path:
    """Write ``bag_dir/metadata.yaml`` atomically (temp file, fsync, rename); returns its path."""
    target = Path(bag_dir) / "metadata.yaml"
    atomic_write_text(target, dump_yaml({"rosbag2_bagfile_information": dict(metadata)}))
    return target


def check_custom_data(custom_data: Mapping[str, str] | None) -> dict[str, str]:
    """A str->str copy of ``custom_data``; ValueError naming it otherwise."""
    if custom_data is None:
        return {}
    if not isinstance(custom_data, Mapping):
        raise ValueError(f"custom_data must be a dict of str to str, got {custom_data!r}")
    for k, v in custom_data.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise ValueError(f"custom_data must map str to str, got {k!r}: {v!r}")
    return dict(custom_data)


class BagWriter:
    """Writes one rosbag2-compatible MCAP bag directory (see module docstring).

    bag_dir: directory to create (must not exist; parents are created).
    compression: chunk compression, ``zstd`` | ``lz4`` | ``none``.
    chunk_size: uncompressed chunk size [bytes] at which a chunk is closed.
    flush_period_s: the open chunk is written out whenever a message's log time is at least
        this far [s] past the previous flush (bounds what a crash loses).
    """

    def __init__(self, bag_dir: str | Path, *, compression: str = "zstd",
                 chunk_size: int = 1024 * 1024, flush_period_s: float = 0.5) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, "
                             f"got {compression!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive integer [bytes], got {chunk_size!r}")
        if (isinstance(flush_period_s, bool) or not isinstance(flush_period_s, (int, float))
                or not math.isfinite(flush_period_s) or flush_period_s <= 0.0):
            raise ValueError(f"flush_period_s must be a finite number > 0 [s], "
                             f"got {flush_period_s!r}")
        path = Path(bag_dir)
        if not path.name or path.name in (".", ".."):
            raise ValueError(f"bag_dir must name a new directory, got {str(bag_dir)!r}")
        if path.exists() or path.is_symlink():
            raise FileExistsError(errno.EEXIST, "refusing to overwrite an existing record",
                                  str(path))
        try:
            path.mkdir(parents=True)
        except FileExistsError:  # created concurrently since the check above
            raise FileExistsError(errno.EEXIST, "refusing to overwrite an existing record",
                                  str(path)) from None
        self._bag_dir = path
        self._mcap_path = path / f"{path.name}_0.mcap"
        self._file = None
        try:
            self._start(chunk_size, compression, flush_period_s)
        except BaseException:   # disk full, I/O error: no half-made record stays behind
            self._remove()
            raise

    def _start(self, chunk_size: int, compression: str, flush_period_s: float) -> None:
        self._file = open(self._mcap_path, "xb")
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression])
        self._flush_period_ns = int(round(flush_period_s * 1e9))
        self._next_flush_ns = 0  # the first message flushes (schemas and channels reach disk)
        self._channel_ids: dict[str, int] = {}
        self._topics: dict[str, tuple[str, tuple[dict[str, Any], ...], str]] = {}
        self._schemas: dict[str, tuple[int, str]] = {}
        self._counts: dict[str, int] = {}
        self._flushed_counts: dict[str, int] = {}
        self._start_ns = 2 ** 64
        self._end_ns = -1
        self._closed = False
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._write_rosbag2_record({})
        self.flush()

    @property
    def path(self) -> Path:
        """The bag directory."""
        return self._bag_dir

    @property
    def mcap_path(self) -> Path:
        """The ``<name>_0.mcap`` file being written."""
        return self._mcap_path

    def add_topic(self, name: str, type_name: str, qos_profiles: Sequence[Mapping[str, Any]],
                  definition_text: str | None = None, type_hash: str | None = None) -> int:
        """Register a topic; returns its MCAP channel id.

        name: fully qualified topic name (``/pose``); type_name: ``pkg/msg/Type``;
        qos_profiles: v9 entries (:func:`qos_profile_dict`) of the publishers, as offered;
        definition_text: full ``ros2msg`` text (default: built by msg_definitions);
        type_hash: ``RIHS01_...`` (default: from the type's ``.json``, ``""`` if absent).
        """
        if self._closed:
            raise ValueError(f"BagWriter for {self._bag_dir} is closed")
        if not isinstance(name, str) or not name.startswith("/") or len(name) < 2:
            raise ValueError(f"name must be a fully qualified topic name like '/pose', "
                             f"got {name!r}")
        if name in self._channel_ids:
            raise ValueError(f"name {name!r}: topic already added")
        type_name = msg_definitions.normalize_type_name(type_name)
        profiles = check_qos_profiles(qos_profiles)
        if definition_text is not None and not isinstance(definition_text, str):
            raise ValueError(f"definition_text must be a string or None, got {definition_text!r}")
        if type_hash is not None and not isinstance(type_hash, str):
            raise ValueError(f"type_hash must be a string or None, got {type_hash!r}")
        if type_name in self._schemas:
            schema_id, known_text = self._schemas[type_name]
            if definition_text is not None and definition_text != known_text:
                raise ValueError(f"definition_text for {type_name} differs from the one already "
                                 "recorded for that type")
        else:
            if definition_text is None:
                definition_text = msg_definitions.message_definition(type_name).text
            schema_id = self._writer.register_schema(
                name=type_name, encoding=msg_definitions.SCHEMA_ENCODING,
                data=definition_text.encode("utf-8"))
            self._schemas[type_name] = (schema_id, definition_text)
        if type_hash is None:
            type_hash = msg_definitions.read_type_hash(type_name)
        channel_id = self._writer.register_channel(
            topic=name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata={"offered_qos_profiles": serialize_qos_profiles(profiles),
                      "topic_type_hash": type_hash})
        self._channel_ids[name] = channel_id
        self._topics[name] = (type_name, profiles, type_hash)
        self._counts[name] = 0
        return channel_id

    def write(self, topic: str, cdr: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one raw CDR message (fast path).

        log_time_ns: receive time [ns]; publish_time_ns: source time [ns]; both >= 0.
        """
        try:
            channel_id = self._channel_ids[topic]
        except KeyError:
            raise self._unknown_topic(topic) from None
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ValueError(f"log_time_ns and publish_time_ns must be >= 0, got "
                             f"{log_time_ns!r}, {publish_time_ns!r}")
        self._writer.add_message(channel_id, log_time_ns, cdr, publish_time_ns)
        self._counts[topic] += 1
        if log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns
        if log_time_ns >= self._next_flush_ns:
            self.flush()
            self._next_flush_ns = log_time_ns + self._flush_period_ns

    def _unknown_topic(self, topic: Any) -> ValueError:
        if self._closed:
            return ValueError(f"BagWriter for {self._bag_dir} is closed")
        return ValueError(f"topic {topic!r} was not added (add_topic first); "
                          f"known: {', '.join(self._channel_ids) or 'none'}")

    def flush(self) -> None:
        """Write the open chunk and everything buffered to the OS (survives a killed process)."""
        if self._closed:
            return
        self._writer.flush()
        self._flushed_counts = dict(self._counts)

    def message_counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        return dict(self._counts)

    def flushed_message_counts(self) -> dict[str, int]:
        """Messages per topic known to be on disk (as of the last flush or close)."""
        return dict(self._flushed_counts)

    def topics(self) -> list[TopicInfo]:
        """The topics added so far, in order, with their current message counts."""
        return [TopicInfo(name, type_name, profiles, type_hash, self._counts[name])
                for name, (type_name, profiles, type_hash) in self._topics.items()]

    def _metadata(self, custom_data: Mapping[str, str]) -> dict[str, Any]:
        return bag_metadata(relative_file=self._mcap_path.name, topics=self.topics(),
                            start_ns=self._start_ns, end_ns=self._end_ns, custom_data=custom_data)

    def _write_rosbag2_record(self, custom_data: Mapping[str, str]) -> dict[str, Any]:
        metadata = self._metadata(custom_data)
        self._writer.add_metadata(ROSBAG2_METADATA_NAME,
                                  {"serialized_metadata": dump_yaml(metadata)})
        return metadata

    def close(self, custom_data: Mapping[str, str] | None = None) -> Path:
        """Finish the MCAP file, write ``metadata.yaml`` atomically; returns the bag directory.

        custom_data: str -> str pairs stored in ``custom_data`` of the bag metadata.
        A second call does nothing and returns the same path.
        """
        if self._closed:
            return self._bag_dir
        custom = check_custom_data(custom_data)
        self._closed = True
        try:
            metadata = self._write_rosbag2_record(custom)
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._channel_ids = {}
        self._flushed_counts = dict(self._counts)
        write_metadata_yaml(self._bag_dir, metadata)
        return self._bag_dir

    def _remove(self) -> None:
        self._closed = True
        self._channel_ids = {}
        if self._file is not None:
            try:
                self._file.close()
            except OSError:      # the buffered tail cannot be written (disk full): it is discarded
                pass
        shutil.rmtree(self._bag_dir)   # a directory this writer created (it refuses existing ones)

    def abort(self) -> Path:
        """Give the record up after a write error (disk full, I/O error): close the file and delete the bag
        directory, so that no half-written record is left for a reader to mistake for a flight. Returns the
        directory that was removed; OSError if it cannot be removed (then it has no metadata.yaml, and
        :mod:`bee_record.bag_recover` names it as crashed)."""
        self._remove()
        return self._bag_dir

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
