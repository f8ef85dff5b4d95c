"""The numpy protobuf codec against google.protobuf (what Foxglove uses) and hand-built wire bytes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.recorder import ProtoLayout, RecorderError, message_class
from rig.recorder.protobuf_dynamic import ProtoField, varint
from rig.recorder.schemas import DRIVE_STATE, FSM_VOLTS, PROTO_TOPICS


def test_varint_matches_the_protobuf_spec_examples():
    # examples from the protobuf encoding guide: 1 -> 01, 150 -> 96 01, 300 -> ac 02
    assert varint(1) == b"\x01"
    assert varint(150) == b"\x96\x01"
    assert varint(300) == b"\xac\x02"


def test_hand_built_wire_bytes():
    layout = ProtoLayout("t.M", [("a", "double"), ("b", "float"), ("c", "sfixed64")])
    got = layout.encode_one("/t", {"a": 1.5, "b": -2.0, "c": -3})
    # field 1 wire type 1 -> tag 0x09; field 2 wire type 5 -> 0x15; field 3 wire type 1 -> 0x19
    want = b"\x09" + struct.pack("<d", 1.5) + b"\x15" + struct.pack("<f", -2.0) + b"\x19" + struct.pack("<q", -3)
    assert got == want
    assert layout.encode("/t", 1, {"a": [1.5], "b": [-2.0], "c": [-3]}).tobytes() == want


def test_two_byte_tags_for_field_numbers_above_15():
    layout = ProtoLayout("t.M", [ProtoField("x", "double", 16), ProtoField("y", "fixed32", 2047)])
    data = layout.encode_one("/t", {"x": 2.0, "y": 7})
    msg = message_class(layout.file_descriptor_set(), "t.M").FromString(data)
    assert (msg.x, msg.y) == (2.0, 7)
    assert data[:2] == varint((16 << 3) | 1)


def test_schema_is_a_file_descriptor_set_foxglove_can_load():
    for topic, layout in PROTO_TOPICS.items():
        fds = descriptor_pb2.FileDescriptorSet.FromString(layout.file_descriptor_set())
        assert fds.file[0].syntax == "proto3"
        cls = message_class(layout.file_descriptor_set(), layout.full_name)
        assert [f.name for f in cls.DESCRIPTOR.fields] == list(layout.field_names), topic


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
f32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
i64 = st.integers(-(2**63), 2**63 - 1)


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(st.tuples(i64, i64, i64, finite, finite, i64, i64, i64, i64), min_size=1, max_size=20))
def test_numpy_encoder_equals_google_protobuf(rows):
    cols = {name: np.array([r[i] for r in rows], dtype=DRIVE_STATE.fields[i].np_dtype) for i, name in enumerate(DRIVE_STATE.field_names)}
    block = DRIVE_STATE.encode("/drive1/state", len(rows), cols).tobytes()
    cls = message_class(DRIVE_STATE.file_descriptor_set(), DRIVE_STATE.full_name)
    size = DRIVE_STATE.payload_size
    for k, r in enumerate(rows):
        one = block[k * size : (k + 1) * size]
        msg = cls.FromString(one)
        assert tuple(getattr(msg, n) for n in DRIVE_STATE.field_names) == r
        # google's own serializer gives the same bytes except that proto3 omits zero fields
        ref = cls(**dict(zip(DRIVE_STATE.field_names, r))).SerializeToString()
        if all(v != 0 for v in r):
            assert ref == one
        assert DRIVE_STATE.encode_one("/x", dict(zip(DRIVE_STATE.field_names, r))) == one
    back = DRIVE_STATE.decode(np.frombuffer(block, np.uint8).reshape(len(rows), size))
    for i, name in enumerate(DRIVE_STATE.field_names):
        assert back[name].tolist() == [r[i] for r in rows]


@settings(max_examples=40, deadline=None)
@given(rows=st.lists(st.tuples(*[f32] * 6), min_size=1, max_size=30))
def test_float_fields_round_trip(rows):
    arr = np.array(rows, dtype=np.float32)
    enc = FSM_VOLTS.encode("/fsm/volts", len(rows), {f"v{i + 1}": arr[:, i] for i in range(6)}).tobytes()
    back = FSM_VOLTS.decode(np.frombuffer(enc, np.uint8).reshape(len(rows), -1))
    assert np.array_equal(np.stack([back[f"v{i + 1}"] for i in range(6)], axis=1), arr)


def test_decode_refuses_foreign_layout():
    layout = ProtoLayout("t.M", [("a", "double")])
    other = ProtoLayout("t.M", [ProtoField("a", "double", 2)])
    enc = other.encode("/t", 2, {"a": [1.0, 2.0]}).tobytes()
    assert layout.decode(np.frombuffer(enc, np.uint8).reshape(2, -1)) is None


def test_layout_from_descriptor_set_round_trip():
    back = ProtoLayout.from_file_descriptor_set(DRIVE_STATE.file_descriptor_set(), "rig.DriveState")
    assert back is not None and back.fields == DRIVE_STATE.fields
    # a varint field is not a fixed layout
    fdp = descriptor_pb2.FileDescriptorProto(name="x.proto", package="x", syntax="proto3")
    fdp.message_type.add(name="M").field.add(name="n", number=1, type=descriptor_pb2.FieldDescriptorProto.TYPE_INT32)
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()
    assert ProtoLayout.from_file_descriptor_set(fds, "x.M") is None


@pytest.mark.parametrize(
    "fields, match",
    [
        ([("a", "int32")], "not fixed-width"),
        ([("a", "double"), ("a", "float")], "duplicate"),
        ([("1a", "double")], "not an identifier"),
        ([], "at least one field"),
    ],
)
def test_bad_layouts_are_refused(fields, match):
    with pytest.raises(RecorderError, match=match):
        ProtoLayout("t.M", fields)


def test_field_errors_name_the_field():
    with pytest.raises(RecorderError, match=r"missing \['v6'\]"):
        FSM_VOLTS.encode("/fsm/volts", 1, {f"v{i}": [0.0] for i in range(1, 6)})
    with pytest.raises(RecorderError, match="px_counts"):
        DRIVE_STATE.encode_one("/d", {**{n: 0 for n in DRIVE_STATE.field_names}, "px_counts": 1.5})
    cols = {n: np.zeros(3) for n in DRIVE_STATE.field_names}
    cols["px_counts"] = np.array([0.0, 0.5, 1.0])
    with pytest.raises(RecorderError, match="px_counts"):
        DRIVE_STATE.encode("/d", 3, cols)
    cols["px_counts"] = np.zeros(2)
    with pytest.raises(RecorderError, match=r"shape \(2,\)"):
        DRIVE_STATE.encode("/d", 3, cols)
