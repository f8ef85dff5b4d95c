"""The drive's own recorder: signals sampled at the loop rate inside the drive, uploaded afterwards.

Host telemetry at ~100 Hz cannot see a 30 Hz speed loop's step response; the drive's recorder samples at
the loop rate (4 kHz) and keeps up to RL samples, which ``BH=n`` then uploads one signal at a time.

Commands (reference file): ``RC`` signal mask (≤ 8 signals), ``RG`` gap (every RG loop samples), ``RL``
length, ``RR`` 0 kill / 1 start at the next BG / 2 start now / 3 arm; reading RR: −1 no data, 0 ready,
1–3 waiting/recording. ``BH=n`` uploads signal n as ASCII hex with a 20-byte header.

The signal numbers and the header layout below are the ones the simulated Whistle uses
(``docs/simulated_whistle.md``); the manuals describe the header as 20 bytes without its layout, so check
them against a real drive before trusting an upload from hardware (``parse_upload`` refuses a reply whose
length does not match its own header).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from drivers.elmo.errors import ElmoProtocolError
from drivers.elmo.protocol import Command

SIGNALS = {"PX": 1, "VX": 2, "IQ": 3, "ID": 4, "POS_REF": 5, "SPEED_CMD": 6, "CURRENT_CMD": 7, "PE": 8, "TM": 9}
HEADER = struct.Struct("<HHIIfI")  # signal id, value type (0 int32, 1 float32), n, gap, period s, TM of first
MAX_SIGNALS = 8


@dataclass(frozen=True)
class RecordedSignal:
    signal: int
    values: np.ndarray
    gap: int
    period_s: float  # time between samples (drive time)
    tm0_us: int

    def times_s(self) -> np.ndarray:
        return np.arange(len(self.values)) * self.period_s


def signal_mask(names) -> int:
    mask = 0
    names = list(names)
    if not 1 <= len(names) <= MAX_SIGNALS:
        raise ValueError(f"the recorder takes 1..{MAX_SIGNALS} signals, got {len(names)}")
    for n in names:
        if n not in SIGNALS:
            raise ValueError(f"unknown recorder signal {n!r}; known: {', '.join(SIGNALS)}")
        mask |= 1 << (SIGNALS[n] - 1)
    return mask


def parse_upload(hex_text: str) -> RecordedSignal:
    try:
        raw = bytes.fromhex(hex_text.strip())
    except ValueError:
        raise ElmoProtocolError("recorder upload is not hex", "BH") from None
    if len(raw) < HEADER.size:
        raise ElmoProtocolError(f"recorder upload of {len(raw)} bytes is shorter than its {HEADER.size}-byte header",
                                "BH")
    sid, typ, n, gap, period, tm0 = HEADER.unpack_from(raw)
    if len(raw) != HEADER.size + 4 * n:
        raise ElmoProtocolError(f"recorder upload holds {len(raw) - HEADER.size} data bytes, its header says "
                                f"{n} samples ({4 * n} bytes)", "BH")
    dtype = "<f4" if typ == 1 else ("<u4" if sid == SIGNALS["TM"] else "<i4")
    values = np.frombuffer(raw, dtype=dtype, count=n, offset=HEADER.size).astype(np.float64)
    return RecordedSignal(sid, values, gap, float(period), tm0)


def configure(drive, signals, *, gap: int = 1, length: int = 1000) -> None:
    """RC, RG, RL in one line (the recorder must be idle)."""
    drive.transact([Command("RC", None, signal_mask(signals)), Command("RG", None, int(gap)),
                    Command("RL", None, int(length))])


def arm(drive, start: str = "next_bg") -> None:
    """RR=1 (start at the next BG) or RR=2 (start now)."""
    drive.set("RR", {"next_bg": 1, "now": 2}[start])


def upload(drive, name: str, timeout_s: float | None = None) -> RecordedSignal:
    """``BH=n`` for one signal; the reply is long, so the timeout grows with it unless given."""
    n_max = 16384
    old = drive.timeout_s
    drive.timeout_s = timeout_s if timeout_s is not None else max(old, 2.0 + (40 + 8 * n_max) * drive._byte_time_s)
    try:
        reply = drive.transact([Command("BH", None, SIGNALS[name])])[0]
    finally:
        drive.timeout_s = old
    return parse_upload(reply.value)
