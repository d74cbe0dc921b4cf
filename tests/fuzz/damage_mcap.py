"""Real damaged MCAP files made from real recordings: bad schema text, bad message payloads, corrupt chunks."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from mcap.reader import make_reader
from mcap.records import Schema
from mcap.writer import CompressionType, Writer


def rewrite(src: Path, dst: Path, compression: str = "zstd", schema_data: Callable[[Schema], bytes] | None = None,
            payload: Callable[[str, bytes], bytes] | None = None) -> Path:
    """Copy src to dst record by record with the mcap library, changing schema texts and message payloads."""
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out, compression=CompressionType[compression.upper()])
        writer.start(profile=reader.get_header().profile, library="damage_mcap")
        for meta in reader.iter_metadata():
            writer.add_metadata(meta.name, meta.metadata)
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                data = schema_data(schema) if schema_data else schema.data
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas.get(channel.schema_id, 0), channel.metadata)
            data = payload(channel.topic, msg.data) if payload else msg.data
            writer.add_message(channels[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
        writer.finish()
    return dst


def corrupt_first_chunk(src: Path, dst: Path) -> Path:
    """dst: src with bytes in the middle of its first chunk's compressed records flipped (lengths and CRCs kept)."""
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        chunk = min(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    for k in range(middle, middle + 64):
        data[k] ^= 0xA5
    dst.write_bytes(bytes(data))
    return dst
