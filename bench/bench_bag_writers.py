"""bee_record.bag.BagWriter against rosbags.rosbag2.Writer (v9, MCAP) on the same raw CDR.

Prints, side by side in one run:
  1. write throughput (msg/s) for ~200-byte Float64MultiArray CDR at 10 kHz log time;
  2. what a writer SIGKILLed after N messages leaves (child process kills itself), read back with
     mcap's seeking reader, mcap's NonSeekingReader and rosbags' Reader;
  3. the schema / channel metadata / metadata.yaml differences of a closed bag holding a
     bee_msgs topic (rosbags' typestore loaded from the project's .msg files).

Run (after `source tools/env.sh`):  nice -n 19 python bench/bench_bag_writers.py [n_messages]
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_bag import DT_NS, payloads  # noqa: E402

from bee_record.bag import BagWriter, qos_profile_dict  # noqa: E402

T0_NS = 1_700_000_000_000_000_000
MSG_DIR = Path(__file__).resolve().parents[1] / "ros2_ws" / "src" / "bee_msgs" / "msg"


def typestore():
    """Jazzy typestore plus the project's bee_msgs .msg files."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"bee_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def rosbags_qos():
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    inf = QosTime(9223372036, 854775807)
    return [Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
                inf, inf, QosLiveliness.AUTOMATIC, inf, False)]


class Ours:
    name = "BagWriter"

    def __init__(self, bag_dir: Path, compression: str = "zstd") -> None:
        self.w = BagWriter(bag_dir, compression=compression)
        self.mcap = self.w.mcap_path

    def add(self, topic: str, type_name: str) -> object:
        self.w.add_topic(topic, type_name, [qos_profile_dict()])
        return topic

    def writer(self):
        write = self.w.write
        return lambda conn, cdr, t: write(conn, cdr, t, t - 5000)

    def close(self) -> None:
        self.w.close()


class Rosbags:
    name = "rosbags"

    def __init__(self, bag_dir: Path, compression: str = "zstd", store=None) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
        self.store = store if store is not None else typestore()
        self.w = Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":  # the only chunk compression rosbags offers
            self.w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.w.open()
        self.mcap = bag_dir / f"{bag_dir.name}.mcap"

    def add(self, topic: str, type_name: str) -> object:
        return self.w.add_connection(topic, type_name, typestore=self.store,
                                     offered_qos_profiles=rosbags_qos())

    def writer(self):
        write = self.w.write
        return lambda conn, cdr, t: write(conn, t, cdr)

    def close(self) -> None:
        self.w.close()


WRITERS = {"ours": Ours, "rosbags": Rosbags}


def bench_throughput(root: Path, data: list[bytes]) -> None:
    print(f"1. write throughput, {len(data)} x {len(data[0])} B Float64MultiArray "
          "(machine shared; alternate runs)")
    results: dict[str, list[float]] = {}
    for rep in range(3):
        for key, cls in WRITERS.items():
            for comp in ("zstd", "none"):
                bag_dir = root / f"tp_{key}_{comp}_{rep}"
                t_open = time.perf_counter()
                w = cls(bag_dir, comp)
                conn = w.add("/state", "std_msgs/msg/Float64MultiArray")
                write = w.writer()
                t = T0_NS
                t0 = time.perf_counter()
                for cdr in data:
                    write(conn, cdr, t)
                    t += DT_NS
                t1 = time.perf_counter()
                w.close()
                t2 = time.perf_counter()
                size = w.mcap.stat().st_size
                results.setdefault(f"{w.name:>9} {comp:>4}", []).append(
                    (len(data) / (t1 - t0), len(data) / (t2 - t_open), size / len(data)))
    for label, rows in results.items():
        arr = np.array(rows)
        print(f"   {label}: write {np.median(arr[:, 0]):>8.0f} msg/s  with open+close "
              f"{np.median(arr[:, 1]):>8.0f} msg/s  {arr[0, 2]:6.1f} B/msg on disk "
              f"(median of {len(rows)})")


def child(kind: str, bag_dir: str, n: int) -> None:
    """Write n messages, then SIGKILL ourselves (no close, no atexit)."""
    data = payloads(n, np.random.default_rng(2))
    w = WRITERS[kind](Path(bag_dir), "zstd")
    conn = w.add("/state", "std_msgs/msg/Float64MultiArray")
    write = w.writer()
    t = T0_NS
    for cdr in data:
        write(conn, cdr, t)
        t += DT_NS
    os.kill(os.getpid(), signal.SIGKILL)


def read_back(bag_dir: Path, mcap_path: Path) -> str:
    from mcap.reader import NonSeekingReader, make_reader
    out = []
    try:
        with open(mcap_path, "rb") as f:
            n = sum(1 for _ in make_reader(f).iter_messages())
        out.append(f"mcap seeking {n}")
    except Exception as exc:  # noqa: BLE001 - we report what each reader does
        out.append(f"mcap seeking fails ({type(exc).__name__})")
    n = 0
    try:
        with open(mcap_path, "rb") as f:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                n += 1
        out.append(f"non-seeking {n}")
    except Exception as exc:  # noqa: BLE001
        out.append(f"non-seeking {n} then {type(exc).__name__}")
    from rosbags.rosbag2 import Reader
    for target in (bag_dir, mcap_path):
        try:
            with Reader(target) as r:
                n = sum(1 for _ in r.messages())
            out.append(f"rosbags({'dir' if target == bag_dir else 'file'}) {n}")
        except Exception as exc:  # noqa: BLE001
            out.append(f"rosbags({'dir' if target == bag_dir else 'file'}) fails "
                       f"({type(exc).__name__})")
    from bee_record.bag_recover import recover
    try:
        report = recover(bag_dir)
        with Reader(bag_dir) as r:
            n = sum(1 for _ in r.messages())
        out.append(f"bag_recover keeps {report.total_messages}, then rosbags(dir) {n}")
    except Exception as exc:  # noqa: BLE001
        out.append(f"bag_recover fails ({type(exc).__name__}: {str(exc)[:40]})")
    return "; ".join(out)


def bench_sigkill(root: Path) -> None:
    print("2. SIGKILL after N messages of 10 kHz log time (BagWriter flush_period_s = 0.5 s, "
          "rosbags writes a chunk only when it exceeds 1 MiB)")
    for n in (3_000, 12_000, 50_000):
        for kind in WRITERS:
            bag_dir = root / f"kill_{kind}_{n}"
            proc = subprocess.run([sys.executable, __file__, "--child", kind, str(bag_dir), str(n)],
                                  check=False)
            mcap_path = bag_dir / (f"{bag_dir.name}_0.mcap" if kind == "ours"
                                   else f"{bag_dir.name}.mcap")
            size = mcap_path.stat().st_size if mcap_path.exists() else 0
            print(f"   N={n:>6} ({n * DT_NS / 1e9:.1f} s) {kind:>7}: rc {proc.returncode}, "
                  f"{size / 1e3:7.1f} kB, metadata.yaml "
                  f"{'yes' if (bag_dir / 'metadata.yaml').exists() else 'no'}; "
                  f"{read_back(bag_dir, mcap_path)}")


def keys(d, prefix=""):
    out = set()
    if isinstance(d, dict):
        for k, v in d.items():
            out.add(prefix + k)
            out |= keys(v, prefix + k + ".")
    elif isinstance(d, list) and d:
        out |= keys(d[0], prefix + "[].")
    return out


def bench_layout(root: Path) -> None:
    from mcap.reader import make_reader
    print("3. closed bag with /controller/state (bee_msgs/msg/ControllerState) and /state")
    store = typestore()
    info = {}
    for kind, cls in WRITERS.items():
        bag_dir = root / f"layout_{kind}"
        w = cls(bag_dir, "zstd", store) if kind == "rosbags" else cls(bag_dir, "zstd")
        conns = [w.add("/controller/state", "bee_msgs/msg/ControllerState"),
                 w.add("/state", "std_msgs/msg/Float64MultiArray")]
        w.writer()(conns[1], payloads(1, np.random.default_rng(3))[0], T0_NS)
        w.close()
        with open(w.mcap, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            header = reader.get_header()
            meta = list(reader.iter_metadata())
            msgs = [(m.log_time, m.publish_time) for _, _, m in reader.iter_messages()]
        info[kind] = dict(
            files=sorted(p.name for p in bag_dir.iterdir()),
            profile=header.profile,
            schemas={s.name: (s.encoding, s.data) for s in summary.schemas.values()},
            chan={c.topic: c.metadata for c in summary.channels.values()},
            meta=[m.name for m in meta],
            yaml=yaml.safe_load((bag_dir / "metadata.yaml").read_text()),
            times=msgs, chunks=len(summary.chunk_indexes),
            compression={ci.compression for ci in summary.chunk_indexes})
    a, b = info["ours"], info["rosbags"]
    print(f"   files: ours {a['files']}  rosbags {b['files']}")
    print(f"   header profile: ours {a['profile']!r}  rosbags {b['profile']!r}; chunk compression "
          f"ours {a['compression']} rosbags {b['compression']}")
    for name in a["schemas"]:
        ea, da = a["schemas"][name]
        eb, db = b["schemas"].get(name, ("missing", b""))
        print(f"   schema {name}: encoding {ea}/{eb}, data {'identical' if da == db else 'DIFFER'}"
              f" ({len(da)} / {len(db)} B)")
    for topic in a["chan"]:
        ma, mb = a["chan"][topic], b["chan"].get(topic, {})
        diff = [k for k in sorted(set(ma) | set(mb)) if ma.get(k) != mb.get(k)]
        qa = yaml.safe_load(ma.get("offered_qos_profiles", "[]"))
        qb = yaml.safe_load(mb.get("offered_qos_profiles", "[]"))
        print(f"   channel {topic}: metadata keys differ in value: {diff or 'none'}; "
              f"QoS parsed equal: {qa == qb}")
    print(f"   rosbag2 Metadata records: ours {a['meta']}  rosbags {b['meta']}")
    print(f"   message (log_time - publish_time) ns: ours {a['times'][0][0] - a['times'][0][1]}  "
          f"rosbags {b['times'][0][0] - b['times'][0][1]}")
    ya, yb = a["yaml"]["rosbag2_bagfile_information"], b["yaml"]["rosbag2_bagfile_information"]
    ka, kb = keys(ya), keys(yb)
    print(f"   metadata.yaml keys only in ours: {sorted(ka - kb) or 'none'}; "
          f"only in rosbags: {sorted(kb - ka) or 'none'}")
    for k in ("version", "storage_identifier", "relative_file_paths", "compression_format",
              "compression_mode", "ros_distro"):
        if ya.get(k) != yb.get(k):
            print(f"   metadata.yaml {k}: ours {ya.get(k)!r}  rosbags {yb.get(k)!r}")
    ha = {t["topic_metadata"]["name"]: t["topic_metadata"].get("type_description_hash")
          for t in ya["topics_with_message_count"]}
    hb = {t["topic_metadata"]["name"]: t["topic_metadata"].get("type_description_hash")
          for t in yb["topics_with_message_count"]}
    for topic in ha:
        print(f"   type hash {topic}: {'equal' if ha[topic] == hb.get(topic) else 'DIFFER'} "
              f"(ours {str(ha[topic])[:20]}... rosbags {str(hb.get(topic))[:20]}...)")


def main() -> None:
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], int(sys.argv[4]))
        return
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    data = payloads(n, np.random.default_rng(1))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        bench_throughput(root, data)
        bench_sigkill(root)
        bench_layout(root)


if __name__ == "__main__":
    main()
