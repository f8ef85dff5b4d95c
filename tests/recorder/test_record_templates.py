"""Blocks of protobuf samples are made from a per-channel template (opcode, length, channel id and the field
tags copied as bytes, values written after): every message must still decode, with the official protobuf
classes, to the values written — for blocks smaller and larger than the template, on two interleaved topics,
and with the MCAP sequence numbers counting on across blocks."""

from __future__ import annotations

import numpy as np
from mcap.reader import make_reader

from drivers.clock import VirtualClock
from rig.recorder import RunRecorder, message_class, read_topics
from rig.recorder.writer import FSM_VOLTS_TOPIC, FSM_WRENCH_TOPIC


def test_blocks_of_every_size_decode_to_what_was_written(tmp_path):
    clock = VirtualClock()
    path = tmp_path / "t.mcap"
    rec = RunRecorder(path, metadata={}, clock=clock, chunk_size=64 * 1024)
    rng = np.random.default_rng(1)
    sizes = [1, 7, 4096, 5000, 3, 9000, 2]  # around and beyond the template's first size (4096)
    t0 = 0
    want_t, want_v, want_w = [], [], []
    for n in sizes:
        t = t0 + np.arange(n, dtype=np.int64) * 24_000
        t0 = int(t[-1]) + 24_000
        volts = rng.uniform(-10, 10, size=(6, n))
        wrench = rng.uniform(-50, 50, size=(6, n))
        rec.write_fsm(t, volts=volts, wrench=wrench)
        want_t.append(t)
        want_v.append(volts)
        want_w.append(wrench)
    rec.close()
    t_all = np.concatenate(want_t)
    topics = read_topics(path)
    for topic, want in ((FSM_VOLTS_TOPIC, np.concatenate(want_v, axis=1)),
                        (FSM_WRENCH_TOPIC, np.concatenate(want_w, axis=1))):
        got = topics[topic]
        assert np.array_equal(got["t_ns"].astype(np.int64), t_all)
        names = [k for k in got if k != "t_ns"]
        assert len(names) == 6
        for i, name in enumerate(names):
            # the payload is float32 or float64 by the schema: compare at that precision
            assert np.allclose(got[name], want[i].astype(got[name].dtype), rtol=0, atol=0), (topic, name)
    # the plain MCAP reader + generated protobuf classes: sequence numbers, channel ids, values
    with open(path, "rb") as f:
        reader = make_reader(f)
        seqs: dict[str, list[int]] = {}
        first: dict[str, object] = {}
        for schema, channel, message in reader.iter_messages(topics=[FSM_VOLTS_TOPIC, FSM_WRENCH_TOPIC],
                                                             log_time_order=False):
            seqs.setdefault(channel.topic, []).append(message.sequence)
            assert message.publish_time == message.log_time
            if channel.topic not in first:
                first[channel.topic] = message_class(schema.data, schema.name).FromString(message.data)
    for topic in (FSM_VOLTS_TOPIC, FSM_WRENCH_TOPIC):
        assert sorted(seqs[topic]) == list(range(sum(sizes)))
    fields = [f.name for f in first[FSM_VOLTS_TOPIC].DESCRIPTOR.fields]
    assert np.isclose(getattr(first[FSM_VOLTS_TOPIC], fields[0]), want_v[0][0, 0], rtol=1e-6)
