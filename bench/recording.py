"""Benchmark: recording cost at the DAQ maximum (6 channels x 41,667 S/s, volts + wrench) plus two
drives' telemetry and the phase at 300 Hz, from prepared numpy blocks (no DAQ or FSM conversion).

Prints CPU time as % of the simulated acquisition time, file size, messages/s; then, for comparison,
the per-message cost of ``mcap.writer.Writer.add_message`` and of ``rig salvage`` / ``read_topics`` on
the file. Run: ``python bench/recording.py [--seconds 60] [--rate 41667] [--block-s 0.1]``.
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.clock import VirtualClock
from rig.recorder import RunRecorder, read_topics, salvage


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def fsm_blocks(seconds: float, rate_hz: float, block_s: float, seed: int = 1):
    """Quantised (16 bit, +-10 V) flapping-like volts and a wrench per block."""
    rng = np.random.default_rng(seed)
    n_block = int(round(rate_hz * block_s))
    n_blocks = int(round(seconds / block_s))
    lsb = 20.0 / 65536
    k = np.arange(n_block)
    m = rng.normal(size=(6, 6)) * 0.3 + np.eye(6) * 4.0
    for b in range(n_blocks):
        t_s = (b * n_block + k) / rate_hz
        base = np.stack([0.8 * np.sin(2 * np.pi * 4 * t_s + i) + 0.1 * np.sin(2 * np.pi * 8 * t_s) for i in range(6)])
        volts = np.round((base + rng.normal(scale=2e-3, size=base.shape)) / lsb) * lsb
        wrench = m @ volts
        t_ns = 10**9 + np.round((b * n_block + k) * (1e9 / rate_hz)).astype(np.int64)
        yield t_ns, volts, wrench


def run(seconds: float, rate_hz: float, block_s: float, drive_hz: float, out: Path, compression: str, level,
        message_indexes: bool = True) -> dict:
    blocks = list(fsm_blocks(seconds, rate_hz, block_s))
    clock = VirtualClock(10**9)
    per_drive = int(seconds * drive_hz)
    t_drive = 10**9 + np.round(np.arange(per_drive) * (1e9 / drive_hz)).astype(np.int64)
    n_drive_per_block = per_drive // len(blocks)
    cpu0, wall0 = _cpu_s(), time.perf_counter()
    with RunRecorder(out, metadata={"bench": True}, clock=clock, compression=compression, compression_level=level,
                     message_indexes=message_indexes, overwrite=True) as rec:
        j = 0
        for t_ns, volts, wrench in blocks:
            clock.sleep_until_ns(int(t_ns[-1]))
            rec.write_fsm(t_ns, volts=volts, wrench=wrench)
            for _ in range(n_drive_per_block):  # telemetry one sample per call, as the runner does
                t = int(t_drive[j])
                for d in (1, 2):
                    rec.write_sample(
                        f"/drive{d}/state", t, t_host_ns=t, tm_us=t // 1000, px_counts=j * 48, vx_counts_s=144000.0,
                        iq_a=0.4, t_write_ns=t - 200_000, t_done_ns=t + 300_000, t_px_ns=t - 600_000,
                        t_iq_ns=t + 1_000_000,
                    )
                rec.write_sample("/phase", t, target_deg=7.0, measured_deg=7.01, error_deg=0.01, trim_counts_s=-3.0)
                j += 1
        rec.write_json("/events", int(t_ns[-1]), {"kind": "run_end", "message": "bench"})
        n_msgs = rec.message_count + 1
        flushes = rec.flush_count
    cpu = _cpu_s() - cpu0
    wall = time.perf_counter() - wall0
    return {
        "cpu_s": cpu, "wall_s": wall, "cpu_pct": 100 * cpu / seconds, "messages": n_msgs,
        "msgs_per_s_of_data": n_msgs / seconds, "msgs_per_cpu_s": n_msgs / cpu, "size_mb": out.stat().st_size / 1e6,
        "flushes": flushes,
    }


def stock_writer_us_per_msg(n: int = 100_000) -> float:
    from mcap.writer import Writer

    w = Writer(io.BytesIO(), chunk_size=256 * 1024)
    w.start()
    c = w.register_channel("/a", "protobuf", w.register_schema("x", "protobuf", b""))
    data = bytes(30)
    t0 = time.process_time()
    for i in range(n):
        w.add_message(c, i, data, i)
    w.finish()
    return (time.process_time() - t0) / n * 1e6


def telemetry_latency(seconds: float, rate_hz: float, block_s: float, out: Path) -> np.ndarray:
    """Real time: an FSM thread writes full-rate blocks while a telemetry thread writes at 300 Hz;
    returns the telemetry thread's write_sample latencies (s) — what the single lock costs it."""
    import threading

    from rig.recorder.schemas import DRIVE_STATE

    blocks = list(fsm_blocks(seconds, rate_hz, block_s))
    waits: list[float] = []
    stop = threading.Event()
    with RunRecorder(out, metadata={}, overwrite=True) as rec:
        def telemetry() -> None:
            i = 0
            while not stop.is_set():
                t0 = time.perf_counter()
                rec.write_sample("/drive1/state", time.monotonic_ns(), **{n: i for n in DRIVE_STATE.field_names})
                waits.append(time.perf_counter() - t0)
                i += 1
                time.sleep(1 / 300)

        th = threading.Thread(target=telemetry)
        th.start()
        t_start = time.monotonic()
        for k, (t, v, w) in enumerate(blocks):
            while time.monotonic() < t_start + block_s * k:
                time.sleep(0.001)
            rec.write_fsm(t, volts=v, wrench=w)
        stop.set()
        th.join()
    return np.array(waits)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=41667.0, help="FSM samples/s per channel")
    ap.add_argument("--block-s", type=float, default=0.1, help="DAQ block length, s")
    ap.add_argument("--drive-hz", type=float, default=300.0)
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    ap.add_argument("--level", type=int, default=None)
    ap.add_argument("--no-index", action="store_true", help="write no per-message index records")
    ap.add_argument("--keep", type=Path, default=None, help="keep the file here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        out = args.keep or Path(d) / "bench.mcap"
        r = run(args.seconds, args.rate, args.block_s, args.drive_hz, out, args.compression, args.level, not args.no_index)
        print(f"recorded {args.seconds:.0f} s: FSM 2 x {args.rate:.0f} msg/s (volts+wrench, 6 float32 each), "
              f"2 drives + phase at {args.drive_hz:.0f} Hz, blocks of {args.block_s} s, {args.compression}"
              f"{'' if args.no_index else ' + message indexes'}")
        print(f"  CPU {r['cpu_s']:.2f} s = {r['cpu_pct']:.1f} % of {args.seconds:.0f} s (target <= 10 % incl. FSM pipeline); "
              f"wall {r['wall_s']:.2f} s")
        print(f"  {r['messages']} messages, {r['msgs_per_s_of_data']:.0f} msg/s of data, "
              f"{r['msgs_per_cpu_s'] / 1e6:.2f} M msg per CPU s; file {r['size_mb']:.1f} MB "
              f"({r['size_mb'] * 1e6 / r['messages']:.1f} B/msg); {r['flushes']} flushes")
        t0 = time.perf_counter()
        data = read_topics(out, ["/fsm/volts"])
        print(f"  read_topics(/fsm/volts): {len(data['/fsm/volts']['t_ns'])} samples in {time.perf_counter() - t0:.2f} s")
        cut = Path(d) / "cut.mcap"
        with open(out, "rb") as f:
            cut.write_bytes(f.read(os.path.getsize(out) // 2))
        t0 = time.perf_counter()
        rep = salvage(cut, force=True)
        print(f"  salvage of the first half: {rep.messages} messages in {time.perf_counter() - t0:.2f} s")
        w = telemetry_latency(min(args.seconds, 10.0), args.rate, args.block_s, Path(d) / "lat.mcap") * 1e6
        print(f"  telemetry write_sample latency while the FSM thread records (real time): median {np.median(w):.0f} us, "
              f"p99 {np.percentile(w, 99):.0f} us, max {w.max():.0f} us")
    print(f"  for comparison, mcap.writer.Writer.add_message: {stock_writer_us_per_msg():.2f} us/msg "
          f"= {stock_writer_us_per_msg() * 2 * args.rate / 1e4:.0f} % CPU at 2 x {args.rate:.0f} msg/s")


if __name__ == "__main__":
    main()
