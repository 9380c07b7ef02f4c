"""The MCAP writer: its own files, and another file's data section copied as it is."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from mcapfuse.recording.mcapwriter import ChunkedWriter
from mcapfuse.recording.writer import Compression, McapOutput


def source_file(path: Path, compression: CompressionType) -> Path:
    """Write a file with mcap's own Writer: two channels over several chunks, extras."""
    with path.open("wb") as f:
        w = Writer(f, chunk_size=4096, compression=compression)
        w.start(profile="x", library="test")
        s = w.register_schema("raw", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", s, {"k": "v"})
        b = w.register_channel("/b", "json", s)
        for i in range(300):
            w.add_message(a, log_time=1000 + 10 * i, data=b"a%d" % i * 20, publish_time=i)
            if i % 3 == 0:
                w.add_message(b, log_time=1005 + 10 * i, data=b"b%d" % i, publish_time=i)
        w.add_attachment(5, 7, "calib.txt", "text/plain", b"P0: 1 2 3")
        w.add_metadata("kitti", {"drive": "0052"})
        w.finish()
    return path


def chunks(path: Path) -> list[bytes]:
    with path.open("rb") as f:
        return [r.data for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


@pytest.mark.parametrize("kernel_copy", [True, False], ids=["copy_file_range", "read-write"])
@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4])
def test_copy_keeps_the_source_and_adds_new_channels(
    tmp_path: Path, compression: CompressionType, kernel_copy: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not kernel_copy:
        monkeypatch.delattr(os, "copy_file_range", raising=False)
    src = source_file(tmp_path / "src.mcap", compression)
    out = tmp_path / "out.mcap"
    with src.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    with McapOutput(out, compression="zstd") as w:
        w.copy_recording(src, summary)
        for i in range(50):
            w.write("/log", Log(message=f"line {i}"), 1003 + 40 * i)
    with src.open("rb") as f:
        reader = make_reader(f)
        want = [(c.id, c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
        src_summary = reader.get_summary()
    with out.open("rb") as f:
        reader = make_reader(f)
        got = list(reader.iter_messages(log_time_order=True))
        out_summary = reader.get_summary()
        assert out_summary is not None and out_summary.statistics is not None
        stats = out_summary.statistics
        attachments = [(a.name, a.data) for a in reader.iter_attachments()]
        metadata = [(m.name, m.metadata) for m in reader.iter_metadata()]
    # Every source message, with its channel id, and the new ones, in log-time order.
    copied = [(c.id, c.topic, m.log_time, m.data) for _, c, m in got if c.topic != "/log"]
    assert copied == want
    logs = [m for _, c, m in got if c.topic == "/log"]
    assert [Log.FromString(m.data).message for m in logs] == [f"line {i}" for i in range(50)]
    times = [m.log_time for _, _, m in got]
    assert times == sorted(times)
    new_id = next(c.id for _, c, _ in got if c.topic == "/log")
    assert src_summary is not None
    assert new_id == max(src_summary.channels) + 1
    # The source's chunks are in the output byte for byte, its compression kept.
    assert set(chunks(src)) <= set(chunks(out))
    # Statistics add up; attachments and metadata come along.
    assert stats.message_count == len(want) + 50
    assert stats.channel_message_counts[new_id] == 50
    assert stats.chunk_count == len(chunks(out))
    assert (stats.message_start_time, stats.message_end_time) == (1000, max(times))
    assert attachments == [("calib.txt", b"P0: 1 2 3")]
    assert metadata == [("kitti", {"drive": "0052"})]


def test_copy_must_come_first(tmp_path: Path) -> None:
    src = source_file(tmp_path / "src.mcap", CompressionType.ZSTD)
    with src.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    w = ChunkedWriter(io.BytesIO(), compression="zstd", chunk_size=1024)
    w.start(profile="", library="test")
    w.register_schema("s", "jsonschema", b"{}")
    with src.open("rb") as f, pytest.raises(ValueError, match="before any schema"):
        w.copy_data_section(f, summary)
    with pytest.raises(ValueError, match="compression"):
        ChunkedWriter(io.BytesIO(), compression="gzip", chunk_size=1024)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_own_files_read_back_with_indexes(tmp_path: Path, compression: Compression) -> None:
    out = tmp_path / "own.mcap"
    with McapOutput(out, compression=compression, chunk_size=2048) as w:
        for i in range(200):
            w.write("/log" if i % 2 else "/other", Log(message="x" * i), 10 * i)
        w.attach("a.txt", b"abc", 5)
        w.metadata("m", {"a": "b"})
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [(c.topic, Log.FromString(m.data).message) for _, c, m in reader.iter_messages()]
        assert len(list(reader.iter_attachments())) == 1
        assert [m.name for m in reader.iter_metadata()] == ["m"]
    assert got == [("/log" if i % 2 else "/other", "x" * i) for i in range(200)]
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 200
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 1
    # Every chunk index points at a message index of each of its channels.
    for index in summary.chunk_indexes:
        assert index.message_index_offsets
        assert index.compression == {"none": ""}.get(compression, compression)


def test_copy_into_a_stream_without_a_file(tmp_path: Path) -> None:
    """A writer on a BytesIO copies by reading and writing: the same file as on disk."""
    src = source_file(tmp_path / "src.mcap", CompressionType.ZSTD)
    with src.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    outputs = []
    for stream in (io.BytesIO(), (tmp_path / "out.mcap").open("w+b")):
        w = ChunkedWriter(stream, compression="zstd", chunk_size=1024)
        w.start(profile="", library="test")
        with src.open("rb") as f:
            w.copy_data_section(f, summary)
        w.finish()
        stream.flush()
        stream.seek(0)
        outputs.append(stream.read())
        stream.close()
    assert outputs[0] == outputs[1]
    reader = make_reader(io.BytesIO(outputs[0]))
    assert sum(1 for _ in reader.iter_messages()) == summary.statistics.message_count


def write_mixed(path: Path, threads: int, compression: Compression = "zstd") -> None:
    """PNG-like (random) images, compressible scans and small messages, interleaved."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    rng = np.random.default_rng(0)
    with McapOutput(path, compression=compression, chunk_size=200_000, threads=threads) as w:
        for i in range(12):
            w.write("/log", Log(message=f"frame {i}"), 10 * i)
            image = CompressedImage(format="png", data=rng.bytes(150_000))
            w.write("/image", image, 10 * i + 1)
            w.write("/scan", Log(message="x" * 300_000 + str(i)), 10 * i + 2)


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_precompressed_payloads_stored_as_they_are_and_threads_change_no_byte(
    tmp_path: Path, compression: Compression
) -> None:
    one, many = tmp_path / "one.mcap", tmp_path / "many.mcap"
    write_mixed(one, 1, compression)
    write_mixed(many, 4, compression)
    assert one.read_bytes() == many.read_bytes()
    with one.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        for chunk in summary.chunk_indexes:
            held = {topics[c] for c in chunk.message_index_offsets}
            assert ("/image" in held) != ("/scan" in held), held  # one large kind a chunk
            assert chunk.compression == ("" if "/image" in held else compression)
            if chunk.compression:
                assert chunk.compressed_size < chunk.uncompressed_size / 10
        times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        assert times == sorted(times)  # stored in the order written
        assert len(times) == 36


def test_serialise_with_bytes_is_protobufs_own_serialisation() -> None:
    """The spliced parts join to what protobuf serialises with the field set: a field
    numbered last (PointCloud.data), one with fields after it (CompressedImage.data:
    format and frame_id follow), one with none of those set, and no bytes at all."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    from mcapfuse.messages import timestamp
    from mcapfuse.recording.writer import serialise_with_bytes

    data = np.random.default_rng(1).bytes(300_000)  # a length of 3 varint bytes
    cloud = PointCloud(
        timestamp=timestamp(1_317_046_800_123_456_789),
        frame_id="velo_link",
        point_stride=16,
        fields=[PackedElementField(name="x", offset=0, type=PackedElementField.FLOAT32)],
    )
    image = CompressedImage(timestamp=timestamp(5), frame_id="camera_color_left", format="png")
    bare = CompressedImage(timestamp=timestamp(5))
    for message in (cloud, image, bare, CompressedImage()):
        for payload in (data, b"\x89PNG", b""):
            parts = serialise_with_bytes(message, "data", payload)
            full: Any = type(message)()
            full.CopyFrom(message)
            full.data = payload
            assert b"".join(parts) == full.SerializeToString()
            if payload:
                assert any(p is payload for p in parts)  # the bytes themselves, not a copy
    with pytest.raises(ValueError, match="set already"):
        serialise_with_bytes(CompressedImage(data=b"x"), "data", data)


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_message_given_in_parts_is_stored_as_its_joined_bytes(compression: str) -> None:
    """Parts give the same file as their joined bytes, on one thread or several (the
    CRC worked out in the pool), and mcap's reader checks every chunk's CRC."""
    rng = np.random.default_rng(2)
    payloads = [[rng.bytes(n) for n in (40, 70_000, 3)] for _ in range(20)]

    def write(joined: bool, threads: int) -> bytes:
        stream = io.BytesIO()
        w = ChunkedWriter(stream, compression=compression, chunk_size=100_000, threads=threads)
        w.start(profile="", library="test")
        schema = w.register_schema("raw", "jsonschema", b"{}")
        channel = w.register_channel("/p", "raw", schema, {})
        for i, parts in enumerate(payloads):
            w.add_message(channel, 10 * i, b"".join(parts) if joined else parts, 10 * i)
        w.finish()
        return stream.getvalue()

    files = {write(joined, threads) for joined in (True, False) for threads in (1, 3)}
    assert len(files) == 1
    reader = make_reader(io.BytesIO(files.pop()), validate_crcs=True)
    got = [m.data for _, _, m in reader.iter_messages()]
    assert got == [b"".join(parts) for parts in payloads]
