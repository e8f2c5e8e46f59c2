"""Throughput of bee_record.bag.BagWriter for a 10 kHz-like stream of ~200-byte CDR messages.

Prints messages/s of the ``write`` loop (and including ``close``), bytes per message on disk and
the file size for each chunk compression, then read-back and crash-recovery speed.

Run:  PYTHONPATH=ros2_ws/src/bee_ilc /tmp/vt/.venv/bin/python bench/bench_bag.py [n_messages]
"""
from __future__ import annotations

import shutil
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bee_record.bag import BagWriter, qos_profile_dict
from bee_record.bag_read import open_bag
from bee_record.bag_recover import recover

DT_NS = 100_000  # 10 kHz
N_VALUES = 24    # 24 float64 -> a 212-byte std_msgs/msg/Float64MultiArray
# CDR of Float64MultiArray: encapsulation, layout.dim = [], layout.data_offset = 0,
# data length, 4 bytes of padding to the 8-byte alignment of the doubles.
HEADER = b"\x00\x01\x00\x00" + struct.pack("<III", 0, 0, N_VALUES) + b"\x00" * 4


def payloads(n: int, rng: np.random.Generator) -> list[bytes]:
    """n realistic-looking state vectors (smooth signals plus sensor noise), as CDR bytes."""
    t = np.arange(n)[:, None] * (DT_NS * 1e-9)
    freq = rng.uniform(0.2, 20.0, N_VALUES)
    values = np.sin(2 * np.pi * freq * t) + 1e-3 * rng.standard_normal((n, N_VALUES))
    return [HEADER + row.tobytes() for row in values]


def check_payload(cdr: bytes) -> None:
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    msg = store.deserialize_cdr(cdr, "std_msgs/msg/Float64MultiArray")
    assert len(msg.data) == N_VALUES


def bench_write(root: Path, data: list[bytes], compression: str) -> Path:
    bag_dir = root / f"bench_{compression}"
    t_open = time.perf_counter()
    w = BagWriter(bag_dir, compression=compression)
    w.add_topic("/state", "std_msgs/msg/Float64MultiArray", [qos_profile_dict()])
    write = w.write
    t0 = time.perf_counter()
    log_ns = 1_700_000_000_000_000_000
    for cdr in data:
        write("/state", cdr, log_ns, log_ns - 5000)
        log_ns += DT_NS
    t1 = time.perf_counter()
    w.close()
    t2 = time.perf_counter()
    n = len(data)
    size = (bag_dir / f"{bag_dir.name}_0.mcap").stat().st_size
    print(f"{compression:>5}: write {n / (t1 - t0):>9.0f} msg/s  "
          f"(with open+close {n / (t2 - t_open):>9.0f} msg/s)  "
          f"file {size / 1e6:7.2f} MB  {size / n:6.1f} B/msg "
          f"(payload {len(data[0])} B)  = {n / 1e4:.0f} s of 10 kHz")
    return bag_dir


def bench_read(bag_dir: Path) -> None:
    t0 = time.perf_counter()
    n = sum(1 for _ in open_bag(bag_dir).messages())
    t1 = time.perf_counter()
    print(f"bag_read: {n / (t1 - t0):>9.0f} msg/s ({n} messages)")


def bench_recover(bag_dir: Path, data: list[bytes]) -> None:
    crashed = bag_dir.parent / "crashed" / bag_dir.name
    shutil.copytree(bag_dir, crashed)
    mcap_path = crashed / f"{crashed.name}_0.mcap"
    mcap_path.write_bytes(mcap_path.read_bytes()[: mcap_path.stat().st_size * 9 // 10])
    (crashed / "metadata.yaml").unlink()
    t0 = time.perf_counter()
    report = recover(crashed)
    t1 = time.perf_counter()
    print(f"recover: {report.total_messages / (t1 - t0):>9.0f} msg/s "
          f"({report.total_messages} of {len(data)} kept from a file cut at 90 %)")


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200_000
    data = payloads(n, np.random.default_rng(1))
    check_payload(data[0])
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        dirs = {c: bench_write(root, data, c) for c in ("zstd", "lz4", "none")}
        bench_read(dirs["zstd"])
        bench_recover(dirs["zstd"], data)


if __name__ == "__main__":
    main()
