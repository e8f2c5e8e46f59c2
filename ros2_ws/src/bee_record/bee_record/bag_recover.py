"""Recover a bag whose writer was killed mid-record (no MCAP summary/footer, no metadata.yaml).

``recover(bag_dir)`` streams ``<name>_0.mcap`` from the start (CRC-checked) and stops at the first
record that cannot be read: a killed writer leaves its last flushed chunk complete and at most
a torn record after it, so every message up to the last flush is recovered.  It then

1. writes a complete MCAP file (same header profile, schemas, channels with their QoS/type-hash
   metadata, messages, other metadata and attachments, plus a final ``rosbag2`` Metadata record)
   to the hidden temp file ``.<name>_0.mcap.recovering`` in the bag directory and fsyncs it,
   while the original stays untouched;
2. keeps the crashed original beside the bag as ``<name>_0.mcap.crashed`` (a hard link, or a copy
   where links are not supported): it is the raw flight record, kept for forensics and in case
   the reader stopped too early; no bag reader looks at that name;
3. atomically renames the temp file over ``<name>_0.mcap`` (so the canonical path is always
   either the crashed original or the complete rewrite) and fsyncs the directory;
4. writes ``metadata.yaml`` atomically (temp + rename), with ``custom_data`` from the last
   ``rosbag2`` record found plus ``recovered: "true"`` and ``recovery_stop_reason``.

A bag whose MCAP file is complete but lacks ``metadata.yaml`` (killed inside ``close``) only gets
its ``metadata.yaml`` rebuilt.  A complete bag is left as it is, so ``recover`` is idempotent;
an interrupted recovery can be rerun.  A path that is not a bag raises
:class:`bee_record.bag_read.BagError` (a ValueError) saying why.

Plain Python + ``mcap`` + PyYAML, no rclpy.
"""
from __future__ import annotations

import dataclasses
import filecmp
import os
import shutil
from pathlib import Path
from typing import Any, BinaryIO, Mapping

import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import SeekingReader
from mcap.records import (Attachment, Channel, DataEnd, Footer, Header, Message, Metadata,
                          Schema)
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from bee_common.atomic_io import fsync_dir
from bee_record import bag
from bee_record.bag_read import BagError, check_bag_dir, check_mcap_magic, read_summary

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


@dataclasses.dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` did.

    path: bag directory; mcap_path: its ``<name>_0.mcap``;
    messages_recovered: topic -> messages in the (now complete) file;
    rewritten: the MCAP file was rebuilt from its readable prefix;
    metadata_written: ``metadata.yaml`` was (re)written;
    backup_path: where the crashed original is kept (None if nothing was rewritten);
    stop_reason: why reading the crashed file stopped ("" if nothing was rewritten);
    bytes_discarded: unreadable bytes at the end of the crashed file.
    """

    path: Path
    mcap_path: Path
    messages_recovered: dict[str, int]
    rewritten: bool
    metadata_written: bool
    backup_path: Path | None
    stop_reason: str
    bytes_discarded: int

    @property
    def total_messages(self) -> int:
        return sum(self.messages_recovered.values())


def _custom_data_of(record: Metadata) -> dict[str, str]:
    try:
        doc = yaml.safe_load(record.metadata.get("serialized_metadata", ""))
        data = doc.get("custom_data") or {}
        return {str(k): str(v) for k, v in data.items()}
    except (yaml.YAMLError, AttributeError, TypeError):
        return {}


def _parse_qos(channel: Channel) -> tuple[dict[str, Any], ...]:
    try:
        parsed = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "") or "[]")
    except yaml.YAMLError:
        return ()
    return tuple(parsed) if isinstance(parsed, list) else ()


def _topics(channels: Mapping[int, Channel], schema_names: Mapping[int, str],
            counts: Mapping[int, int]) -> list[bag.TopicInfo]:
    return [bag.TopicInfo(name=ch.topic, type_name=schema_names.get(ch.schema_id, ""),
                          qos_profiles=_parse_qos(ch),
                          type_hash=ch.metadata.get("topic_type_hash", ""),
                          message_count=counts.get(cid, 0))
            for cid, ch in sorted(channels.items())]


def _counts_by_topic(topics: list[bag.TopicInfo]) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in topics:
        out[t.name] = out.get(t.name, 0) + t.message_count
    return out


def _find_mcap(path: Path) -> Path:
    mcap_path = path / f"{path.name}_0.mcap"
    if mcap_path.is_file():
        return mcap_path
    others = sorted(p.name for p in path.glob("*.mcap"))
    if others:
        raise BagError(f"{str(path)!r} holds {others} but not {mcap_path.name!r}: "
                       "not a bag written by bee_record.bag.BagWriter")
    raise BagError(f"{str(path)!r} is not a bag: no {mcap_path.name!r}")


def _rebuild_metadata_only(path: Path, mcap_path: Path) -> RecoveryReport:
    with open(mcap_path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        custom: dict[str, str] = {}
        for record in reader.iter_metadata():
            if record.name == bag.ROSBAG2_METADATA_NAME:
                custom = _custom_data_of(record)
    stats = summary.statistics
    topics = _topics(summary.channels, {i: s.name for i, s in summary.schemas.items()},
                     stats.channel_message_counts)
    custom.update({"recovered": "true",
                   "recovery_stop_reason": "complete MCAP file; metadata.yaml rebuilt"})
    bag.write_metadata_yaml(path, bag.bag_metadata(
        relative_file=mcap_path.name, topics=topics, start_ns=stats.message_start_time,
        end_ns=stats.message_end_time, custom_data=custom))
    return RecoveryReport(path, mcap_path, _counts_by_topic(topics), rewritten=False,
                          metadata_written=True, backup_path=None, stop_reason="",
                          bytes_discarded=0)


def _keep_original(mcap_path: Path) -> Path:
    backup = mcap_path.with_name(mcap_path.name + ".crashed")
    if backup.exists():
        if os.path.samefile(backup, mcap_path) or filecmp.cmp(backup, mcap_path, shallow=False):
            return backup  # left by an interrupted earlier recovery
        raise BagError(f"{str(backup)!r} exists and differs from the crashed {mcap_path.name!r}; "
                       "move it away before recovering")
    try:
        os.link(mcap_path, backup)
    except OSError:
        shutil.copy2(mcap_path, backup)
    return backup


@dataclasses.dataclass
class _Prefix:
    """What was copied from a crashed file (channel and schema ids are the new file's)."""

    started: bool = False
    schema_names: dict[int, str] = dataclasses.field(default_factory=dict)
    channels: dict[int, Channel] = dataclasses.field(default_factory=dict)
    counts: dict[int, int] = dataclasses.field(default_factory=dict)
    start_ns: int = 2 ** 64
    end_ns: int = -1
    custom_data: dict[str, str] = dataclasses.field(default_factory=dict)
    last_good: int = 0
    stop_reason: str = ""


def _copy_readable_prefix(src: BinaryIO, writer: Writer) -> _Prefix:
    """Copy every complete record of ``src`` to ``writer`` (not finished) until one fails."""
    out = _Prefix()
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    try:
        for rec in StreamReader(src, validate_crcs=True).records:
            if isinstance(rec, Header):
                writer.start(profile=rec.profile, library=f"{bag.LIBRARY} (recovered)")
                out.started = True
            elif not out.started:
                out.stop_reason = f"first record is {type(rec).__name__}, not Header"
                break
            elif isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                    out.schema_names[schema_ids[rec.id]] = rec.name
            elif isinstance(rec, Channel):
                if rec.id not in channel_ids:
                    if rec.schema_id != 0 and rec.schema_id not in schema_ids:
                        out.stop_reason = f"channel {rec.topic!r} refers to an unknown schema"
                        break
                    schema_id = schema_ids.get(rec.schema_id, 0)
                    new_id = writer.register_channel(rec.topic, rec.message_encoding, schema_id,
                                                     dict(rec.metadata))
                    channel_ids[rec.id] = new_id
                    out.channels[new_id] = Channel(id=new_id, topic=rec.topic,
                                                   message_encoding=rec.message_encoding,
                                                   metadata=dict(rec.metadata),
                                                   schema_id=schema_id)
            elif isinstance(rec, Message):
                new_id = channel_ids.get(rec.channel_id)
                if new_id is None:
                    out.stop_reason = f"message on unknown channel {rec.channel_id}"
                    break
                writer.add_message(new_id, rec.log_time, rec.data, rec.publish_time,
                                   rec.sequence)
                out.counts[new_id] = out.counts.get(new_id, 0) + 1
                out.start_ns = min(out.start_ns, rec.log_time)
                out.end_ns = max(out.end_ns, rec.log_time)
            elif isinstance(rec, Metadata):
                if rec.name == bag.ROSBAG2_METADATA_NAME:
                    out.custom_data = _custom_data_of(rec)  # the last one wins, as in rosbag2
                else:
                    writer.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type,
                                      rec.data)
            elif isinstance(rec, (DataEnd, Footer)):
                out.stop_reason = "data section complete (summary unreadable)"
                out.last_good = src.tell()
                break
            out.last_good = src.tell()
    except EndOfFile:
        out.stop_reason = f"end of file after byte {out.last_good}"
    except Exception as exc:  # any unreadable record ends the readable prefix
        out.stop_reason = (f"unreadable record after byte {out.last_good} "
                           f"({type(exc).__name__}: {exc})")
    return out


def recover(bag_dir: str | Path, *, compression: str = "zstd",
            chunk_size: int = 1024 * 1024) -> RecoveryReport:
    """Make ``bag_dir`` a complete bag again (see module docstring); returns what was done.

    compression, chunk_size: chunking of the rewritten file (as for BagWriter).
    """
    if compression not in _COMPRESSION:
        raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, "
                         f"got {compression!r}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer [bytes], got {chunk_size!r}")
    path = check_bag_dir(bag_dir)
    mcap_path = _find_mcap(path)
    check_mcap_magic(mcap_path)
    summary = read_summary(mcap_path)
    if summary is not None:
        if (path / "metadata.yaml").is_file():
            stats = summary.statistics
            topics = _topics(summary.channels, {i: s.name for i, s in summary.schemas.items()},
                             stats.channel_message_counts)
            return RecoveryReport(path, mcap_path, _counts_by_topic(topics), rewritten=False,
                                  metadata_written=False, backup_path=None, stop_reason="",
                                  bytes_discarded=0)
        return _rebuild_metadata_only(path, mcap_path)

    tmp = path / f".{mcap_path.name}.recovering"
    size = mcap_path.stat().st_size
    with open(mcap_path, "rb") as src, open(tmp, "wb") as dst:
        writer = Writer(dst, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        prefix = _copy_readable_prefix(src, writer)
        if not prefix.started:
            dst.close()
            tmp.unlink()
            raise BagError(f"{str(mcap_path)!r} holds nothing recoverable (no readable MCAP "
                           f"header): {prefix.stop_reason}")
        topics = _topics(prefix.channels, prefix.schema_names, prefix.counts)
        custom = dict(prefix.custom_data)
        custom.update({"recovered": "true",
                       "recovery_stop_reason": prefix.stop_reason or "end of file"})
        metadata = bag.bag_metadata(relative_file=mcap_path.name, topics=topics,
                                    start_ns=prefix.start_ns, end_ns=prefix.end_ns,
                                    custom_data=custom)
        writer.add_metadata(bag.ROSBAG2_METADATA_NAME,
                            {"serialized_metadata": bag.dump_yaml(metadata)})
        writer.finish()
        dst.flush()
        os.fsync(dst.fileno())
    backup = _keep_original(mcap_path)
    os.replace(tmp, mcap_path)
    fsync_dir(path)
    bag.write_metadata_yaml(path, metadata)
    return RecoveryReport(path, mcap_path, _counts_by_topic(topics), rewritten=True,
                          metadata_written=True, backup_path=backup,
                          stop_reason=prefix.stop_reason,
                          bytes_discarded=size - prefix.last_good)


def main(argv: list[str] | None = None) -> int:
    """``python -m bee_record.bag_recover BAG_DIR...``: recover records of crashed recorders."""
    import sys
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: python -m bee_record.bag_recover BAG_DIR [BAG_DIR ...]")
        return 0 if args else 2
    code = 0
    for d in args:
        try:
            r = recover(d)
            print(f"{d}: {sum(r.messages_recovered.values())} messages ({r.stop_reason})")
        except (ValueError, OSError) as exc:
            print(f"{d}: {exc}", file=sys.stderr)
            code = 1
    return code


if __name__ == "__main__":
    raise SystemExit(main())
