"""Protobuf schemas built at run time (no protoc) and a numpy codec for fixed-width messages.

A :class:`ProtoLayout` is a flat protobuf message whose fields all have a fixed wire width
(``double``, ``float``, ``sfixed64``, ``fixed64``, ``sfixed32``, ``fixed32``). Such a message, with
every field present, is always the same bytes: ``tag1 value1 tag2 value2 ...``. So a block of ``n``
samples is encoded by filling one packed numpy structured array and calling ``tobytes()`` — no
message object per sample. Foxglove (and :mod:`google.protobuf`) decode the result with the schema
``file_descriptor_set()`` — a serialized ``google.protobuf.FileDescriptorSet``, the MCAP ``protobuf``
schema encoding.

Pure functions and small value classes; no I/O.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cached_property
from typing import Mapping, Sequence

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from rig.recorder.errors import RecorderError

# protobuf scalar type name -> (FieldDescriptorProto type, wire type, numpy little-endian dtype)
_FDP = descriptor_pb2.FieldDescriptorProto
_STRUCT_CODES = {"double": "d", "float": "f", "sfixed64": "q", "fixed64": "Q", "sfixed32": "i", "fixed32": "I"}
FIXED_TYPES: dict[str, tuple[int, int, str]] = {
    "double": (_FDP.TYPE_DOUBLE, 1, "<f8"),
    "float": (_FDP.TYPE_FLOAT, 5, "<f4"),
    "sfixed64": (_FDP.TYPE_SFIXED64, 1, "<i8"),
    "fixed64": (_FDP.TYPE_FIXED64, 1, "<u8"),
    "sfixed32": (_FDP.TYPE_SFIXED32, 5, "<i4"),
    "fixed32": (_FDP.TYPE_FIXED32, 5, "<u4"),
}
_TYPE_BY_FDP = {v[0]: k for k, v in FIXED_TYPES.items()}


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    if value < 0:
        raise ValueError(f"varint needs a non-negative integer, got {value}")
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


@dataclass(frozen=True)
class ProtoField:
    """One field: ``name`` (a protobuf identifier), scalar ``type`` (a key of FIXED_TYPES), ``number``."""

    name: str
    type: str
    number: int

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise RecorderError(f"protobuf field name {self.name!r} is not an identifier")
        if self.type not in FIXED_TYPES:
            raise RecorderError(
                f"protobuf field {self.name!r}: type {self.type!r} is not fixed-width; "
                f"allowed: {', '.join(FIXED_TYPES)}"
            )
        if not 1 <= self.number <= 536_870_911 or 19000 <= self.number <= 19999:
            raise RecorderError(
                f"protobuf field {self.name!r}: number {self.number} outside 1..536870911 (19000-19999 reserved)"
            )

    @property
    def wire_type(self) -> int:
        return FIXED_TYPES[self.type][1]

    @property
    def np_dtype(self) -> np.dtype:
        return np.dtype(FIXED_TYPES[self.type][2])

    @property
    def tag(self) -> bytes:
        return varint((self.number << 3) | self.wire_type)

    @property
    def is_integer(self) -> bool:
        return self.np_dtype.kind in "iu"


class ProtoLayout:
    """A flat fixed-width protobuf message ``package.Name`` with the given fields, in number order.

    ``fields`` is a sequence of :class:`ProtoField` or ``(name, type)`` pairs (numbered 1, 2, ...).
    """

    def __init__(self, full_name: str, fields: Sequence[ProtoField | tuple[str, str]]) -> None:
        parts = full_name.split(".")
        if len(parts) < 2 or not all(p.isidentifier() for p in parts):
            raise RecorderError(f"protobuf message name {full_name!r} must be 'package.Message' identifiers")
        self.full_name = full_name
        self.package = ".".join(parts[:-1])
        self.message_name = parts[-1]
        built: list[ProtoField] = []
        for i, f in enumerate(fields, start=1):
            built.append(f if isinstance(f, ProtoField) else ProtoField(f[0], f[1], i))
        if not built:
            raise RecorderError(f"protobuf message {full_name}: needs at least one field")
        names = [f.name for f in built]
        numbers = [f.number for f in built]
        if len(set(names)) != len(names) or len(set(numbers)) != len(numbers):
            raise RecorderError(f"protobuf message {full_name}: duplicate field names or numbers in {names}")
        self.fields: tuple[ProtoField, ...] = tuple(sorted(built, key=lambda f: f.number))

        self.field_names: tuple[str, ...] = tuple(f.name for f in self.fields)
        self._field_set = frozenset(self.field_names)
        self._struct = struct.Struct("<" + "".join(f"{len(f.tag)}s{_STRUCT_CODES[f.type]}" for f in self.fields))
        self._tags = tuple(f.tag for f in self.fields)
        self._int_fields = frozenset(f.name for f in self.fields if f.is_integer)
        # (name, is_integer) per field, for fill's per-block loop (np_dtype/is_integer build a dtype per call)
        self._fill_fields = tuple((f.name, f.is_integer) for f in self.fields)

    # ---- schema -------------------------------------------------------------------------------------
    def file_descriptor_set(self) -> bytes:
        """Serialized ``FileDescriptorSet`` with one proto3 file defining this message."""
        fdp = descriptor_pb2.FileDescriptorProto(
            name=f"{self.full_name.replace('.', '/')}.proto", package=self.package, syntax="proto3"
        )
        msg = fdp.message_type.add(name=self.message_name)
        for f in self.fields:
            msg.field.add(name=f.name, number=f.number, type=FIXED_TYPES[f.type][0], label=_FDP.LABEL_OPTIONAL)
        return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()

    @classmethod
    def from_file_descriptor_set(cls, data: bytes, full_name: str) -> "ProtoLayout | None":
        """The layout of ``full_name`` in a serialized FileDescriptorSet, or None if it is not a flat
        fixed-width message (then decode it with :func:`message_class`)."""
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
        for fdp in fds.file:
            for msg in fdp.message_type:
                name = f"{fdp.package}.{msg.name}" if fdp.package else msg.name
                if name != full_name:
                    continue
                fields = []
                for fld in msg.field:
                    if fld.type not in _TYPE_BY_FDP or fld.label == _FDP.LABEL_REPEATED or fld.HasField("oneof_index"):
                        return None
                    fields.append(ProtoField(fld.name, _TYPE_BY_FDP[fld.type], fld.number))
                if "." not in full_name:
                    return None
                try:
                    return cls(full_name, fields)
                except RecorderError:
                    return None
        return None

    # ---- wire layout --------------------------------------------------------------------------------
    @cached_property
    def payload_dtype(self) -> np.dtype:
        """Packed structured dtype of one encoded message: ``_tN`` (tag bytes) and the value per field."""
        names, formats, offsets = [], [], []
        off = 0
        for f in self.fields:
            names.append(f"_t{f.number}")
            formats.append(f"V{len(f.tag)}")
            offsets.append(off)
            off += len(f.tag)
            names.append(f.name)
            formats.append(f.np_dtype)
            offsets.append(off)
            off += f.np_dtype.itemsize
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": off})

    @property
    def payload_size(self) -> int:
        """Bytes of one encoded message (every field present)."""
        return self.payload_dtype.itemsize

    @cached_property
    def tag_template(self) -> np.ndarray:
        """One message with all tags set and all values zero (copied into every encoded message)."""
        t = np.zeros(1, dtype=self.payload_dtype)
        for f in self.fields:
            t[f"_t{f.number}"] = np.frombuffer(f.tag, dtype=f"V{len(f.tag)}")[0]
        return t

    def check_fields(self, topic: str, given: Sequence[str]) -> None:
        """Precise error if ``given`` field names are not exactly this message's fields."""
        missing = [n for n in self.field_names if n not in given]
        extra = [n for n in given if n not in self.field_names]
        if missing or extra:
            raise RecorderError(
                f"topic {topic}: fields do not match {self.full_name}: missing {missing}, unknown {extra}; "
                f"expected exactly {list(self.field_names)}"
            )

    def fill(self, out: np.ndarray, topic: str, n: int, columns: Mapping[str, np.ndarray], tags: bool = True) -> None:
        """Write tags and ``columns`` (each length ``n``) into ``out`` (a view with ``payload_dtype``).
        ``tags=False``: ``out`` holds the tags already (copied from a template), only the values are written."""
        if columns.keys() != self._field_set:
            self.check_fields(topic, list(columns))
        if tags:
            out[...] = self.tag_template[0]
        shape = (n,)
        for name, is_integer in self._fill_fields:
            col = np.asarray(columns[name])
            if col.ndim == 0:
                col = np.broadcast_to(col, shape)
            if col.shape != shape:
                raise RecorderError(
                    f"topic {topic}: field {name!r} has shape {col.shape}, expected ({n},) like t_ns"
                )
            kind = col.dtype.kind
            if is_integer and kind not in "iub":
                if kind != "f":
                    raise RecorderError(f"topic {topic}: field {name!r} must be numeric, got dtype {col.dtype}")
                if not np.all(np.isfinite(col)) or not np.array_equal(col, np.round(col)):
                    ftype = next(f.type for f in self.fields if f.name == name)
                    raise RecorderError(
                        f"topic {topic}: field {name!r} is {ftype} (integer) but got non-integer values"
                    )
            elif kind not in "iubf":
                raise RecorderError(f"topic {topic}: field {name!r} must be numeric, got dtype {col.dtype}")
            out[name] = col

    def encode(self, topic: str, n: int, columns: Mapping[str, np.ndarray]) -> np.ndarray:
        """``n`` encoded messages as a structured array (``arr.tobytes()`` = the concatenated messages)."""
        out = np.empty(n, dtype=self.payload_dtype)
        self.fill(out, topic, n, columns)
        return out

    def encode_one(self, topic: str, values: Mapping[str, float]) -> bytes:
        """One encoded message (``struct.pack``, ~1 µs; same bytes as :meth:`encode`)."""
        if values.keys() != self._field_set:
            self.check_fields(topic, list(values))
        args: list = []
        for tag, name in zip(self._tags, self.field_names):
            v = values[name]
            if name in self._int_fields and not isinstance(v, (int, np.integer)):
                fv = float(v)
                if not fv.is_integer():
                    raise RecorderError(f"topic {topic}: field {name!r} is an integer field but got {v!r}")
                v = int(fv)
            args.append(tag)
            args.append(v)
        try:
            return self._struct.pack(*args)
        except struct.error as exc:
            raise RecorderError(f"topic {topic}: cannot encode {dict(values)}: {exc}") from None

    def decode(self, payloads: np.ndarray) -> dict[str, np.ndarray] | None:
        """Decode an ``(n, payload_size)`` uint8 array of messages written with this layout.

        Returns None if any message's tag bytes differ (not this fixed layout; use the generic decoder).
        """
        if payloads.ndim != 2 or payloads.shape[1] != self.payload_size:
            return None
        arr = np.ascontiguousarray(payloads).view(self.payload_dtype).reshape(-1)
        tmpl = self.tag_template[0]
        for f in self.fields:
            key = f"_t{f.number}"
            if not np.all(arr[key] == tmpl[key]):
                return None
        return {f.name: arr[f.name].astype(f.np_dtype.newbyteorder("=")) for f in self.fields}


def message_class(fds_bytes: bytes, full_name: str):
    """The generated protobuf message class for ``full_name`` from a serialized FileDescriptorSet —
    what Foxglove does with the schema. Each call uses a fresh descriptor pool."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    pool = descriptor_pool.DescriptorPool()
    for fdp in fds.file:
        pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))
