"""Read back a rosbag2 MCAP bag directory as raw CDR messages (used by the ILC server).

``open_bag(bag_dir)`` checks the directory (``metadata.yaml`` of version <= 9 with storage
``mcap``, every listed ``.mcap`` file present, starting with the MCAP magic and ending with a
footer and summary), and returns a :class:`BagReader`.  The reader gives types and bytes only;
the node deserialises with ``rclpy.serialization.deserialize_message``.

Every problem with the path raises :class:`BagError` (a ValueError) saying what is wrong; a record
whose writer crashed (no ``metadata.yaml`` or no MCAP summary) is reported as such, with the
hint to run :func:`bee_record.bag_recover.recover`.

Plain Python + ``mcap`` + PyYAML, no rclpy.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple

import yaml
from mcap.reader import SeekingReader
from mcap.summary import Summary

MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagError(ValueError):
    """The path is not a readable, complete rosbag2 MCAP bag (the message says why)."""


class BagMessage(NamedTuple):
    """One message: topic, ``pkg/msg/Type``, receive and source time [ns], raw CDR bytes."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def recover_hint(bag_dir: Path) -> str:
    return f"run bee_record.bag_recover.recover({str(bag_dir)!r}) to rebuild it"


def check_bag_dir(bag_dir: str | Path) -> Path:
    """``bag_dir`` as a Path if it is an existing directory; BagError otherwise."""
    path = Path(bag_dir)
    if not path.exists():
        raise BagError(f"bag path {str(path)!r} does not exist")
    if not path.is_dir():
        raise BagError(f"bag path {str(path)!r} is a file, expected a bag directory "
                       "(holding <name>_0.mcap and metadata.yaml)")
    return path


def check_mcap_magic(path: Path) -> None:
    """BagError unless ``path`` starts with the MCAP magic."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise BagError(f"cannot read {str(path)!r}: {exc}") from None
    if head != MCAP_MAGIC:
        what = "is empty" if not head else "does not start with the MCAP magic"
        raise BagError(f"{str(path)!r} {what}: not an MCAP file")


def read_summary(path: Path) -> Summary | None:
    """The summary of a finished MCAP file, or None if it is truncated/unfinished."""
    try:
        with open(path, "rb") as f:
            summary = SeekingReader(f).get_summary()
    except Exception:  # any parse failure of the file's tail means "not finished"
        return None
    if summary is None or summary.statistics is None:
        return None
    return summary


def _load_metadata(bag_dir: Path) -> dict[str, Any]:
    meta_path = bag_dir / "metadata.yaml"
    if not meta_path.is_file():
        if any(bag_dir.glob("*.mcap")):
            raise BagError(f"bag {str(bag_dir)!r} has no metadata.yaml: the record was not closed "
                           f"(writer crashed?); {recover_hint(bag_dir)}")
        raise BagError(f"{str(bag_dir)!r} is not a bag: no metadata.yaml and no .mcap file")
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise BagError(f"cannot parse {str(meta_path)!r}: {exc}") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{str(meta_path)!r} lacks the rosbag2_bagfile_information mapping")
    for key in ("version", "storage_identifier", "relative_file_paths",
                "topics_with_message_count"):
        if key not in info:
            raise BagError(f"{str(meta_path)!r} lacks the key {key!r}")
    if not isinstance(info["version"], int) or info["version"] > 9:
        raise BagError(f"{str(meta_path)!r}: metadata version {info['version']!r} not supported "
                       "(<= 9)")
    if info["storage_identifier"] != "mcap":
        raise BagError(f"{str(meta_path)!r}: storage {info['storage_identifier']!r} is not mcap")
    if info.get("compression_mode") not in (None, "", "none", "None", "NONE"):
        raise BagError(f"{str(meta_path)!r}: rosbag2 {info['compression_mode']!r} compression "
                       "is not supported (MCAP chunk compression is)")
    return info


class BagReader:
    """A checked bag directory (build it with :func:`open_bag`); holds no open file."""

    def __init__(self, bag_dir: Path, files: tuple[Path, ...], summaries: tuple[Summary, ...],
                 metadata: Mapping[str, Any]) -> None:
        self._bag_dir = bag_dir
        self._files = files
        self._summaries = summaries
        self._metadata = dict(metadata)
        types: dict[str, str] = {}
        counts: dict[str, int] = {}
        for summary in summaries:
            stats = summary.statistics
            for channel_id, channel in summary.channels.items():
                schema = summary.schemas.get(channel.schema_id)
                types.setdefault(channel.topic, schema.name if schema else "")
                counts[channel.topic] = (counts.get(channel.topic, 0)
                                         + stats.channel_message_counts.get(channel_id, 0))
        self._types = types
        self._counts = counts

    @property
    def path(self) -> Path:
        """The bag directory."""
        return self._bag_dir

    @property
    def files(self) -> tuple[Path, ...]:
        """The ``.mcap`` files, in metadata order."""
        return self._files

    def topics(self) -> dict[str, str]:
        """Topic name -> ``pkg/msg/Type``."""
        return dict(self._types)

    def counts(self) -> dict[str, int]:
        """Topic name -> message count (from the MCAP statistics)."""
        return dict(self._counts)

    def custom_data(self) -> dict[str, str]:
        """The bag's ``custom_data`` (str -> str)."""
        data = self._metadata.get("custom_data") or {}
        return {str(k): str(v) for k, v in data.items()}

    def time_range_ns(self) -> tuple[int, int] | None:
        """(earliest, latest) log time [ns] over all files, or None for an empty bag."""
        stats = [s.statistics for s in self._summaries if s.statistics.message_count > 0]
        if not stats:
            return None
        return (min(s.message_start_time for s in stats), max(s.message_end_time for s in stats))

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """Messages in log-time order (per file): ``(topic, type_name, log_time_ns,
        publish_time_ns, data)`` named tuples.

        topics: names to keep (default all; an unknown name raises ValueError);
        start_ns, end_ns: keep log times in [start_ns, end_ns) [ns].
        """
        wanted: set[str] | None = None
        if topics is not None:
            if isinstance(topics, str):
                topics = [topics]
            wanted = set(topics)
            unknown = sorted(wanted - set(self._types))
            if unknown:
                raise ValueError(f"topics {unknown!r} are not in bag {str(self._bag_dir)!r}; "
                                 f"known: {sorted(self._types)}")
        for path in self._files:
            with open(path, "rb") as f:
                reader = SeekingReader(f)
                for schema, channel, message in reader.iter_messages(
                        topics=None if wanted is None else sorted(wanted),
                        starting_at=start_ns, ending_before=end_ns, log_time_order=True):
                    yield BagMessage(channel.topic, schema.name if schema else "",
                                     message.log_time, message.publish_time, bytes(message.data))


def open_bag(bag_dir: str | Path) -> BagReader:
    """Open a bag directory for reading; BagError (ValueError) naming what is wrong."""
    path = check_bag_dir(bag_dir)
    info = _load_metadata(path)
    rel = info["relative_file_paths"]
    if not isinstance(rel, list) or not rel:
        raise BagError(f"{str(path / 'metadata.yaml')!r}: relative_file_paths is empty")
    files = tuple(path / Path(str(p)).name for p in rel)
    summaries = []
    for f in files:
        if not f.is_file():
            raise BagError(f"bag {str(path)!r}: file {f.name!r} listed in metadata.yaml is missing")
        check_mcap_magic(f)
        summary = read_summary(f)
        if summary is None:
            raise BagError(f"{str(f)!r} is truncated or unfinished (no MCAP footer/summary); "
                           f"{recover_hint(path)}")
        summaries.append(summary)
    reader = BagReader(path, files, tuple(summaries), info)
    listed = {}
    for entry in info["topics_with_message_count"] or []:
        try:
            listed[entry["topic_metadata"]["name"]] = int(entry["message_count"])
        except (KeyError, TypeError, ValueError):
            raise BagError(f"{str(path / 'metadata.yaml')!r}: malformed topics_with_message_count "
                           f"entry {entry!r}") from None
    counts = reader.counts()
    mismatched = {t: (n, counts.get(t)) for t, n in listed.items() if counts.get(t) != n}
    if mismatched:
        raise BagError(f"bag {str(path)!r}: metadata.yaml counts disagree with the MCAP files "
                       f"(topic: (yaml, mcap)) {mismatched}")
    return reader
