"""Crash-safe recordings (recordings/recording.py): chunks bounded in time and size, and files cut short read back.

A writer killed at any moment leaves a prefix of its file. These tests cut a finished
recording at many byte offsets (every offset of the header and metadata, both sides of every
chunk boundary, random offsets) and require that reading and recovering the prefix never
raise anything but :class:`ClarkeError`, and return exactly the messages of the chunks that
are whole in the prefix. The expected counts come from the complete file's own chunk index,
read with the mcap library alone.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer

from common import keys, schema
from common.errors import ClarkeError
from common.robot import paper_demo
from recordings.recording import CHUNK_SPAN_S, McapRecorder, read_recording, recover_recording

ROOT = Path(__file__).resolve().parents[3]
ROBOT = paper_demo(2)
STEP_NS = 10_000_000          # 100 Hz per key
T0_NS = 1_700_000_000_000_000_000


def _write(path: Path, seconds: float, **chunking) -> list[tuple[str, int]]:
    """A recording of ``seconds`` of command and measured on two segments; returns (topic, stamp) in write order."""
    written = []
    with McapRecorder(path, ROBOT, {"loop": "closed", "source": "test"}, **chunking) as rec:
        for k in range(int(round(seconds * 1e9 / STEP_NS))):
            stamp = T0_NS + k * STEP_NS
            for s in range(2):
                for kind, fields in (("command", dict(position=[1e-3, 0])),
                                     ("measured", dict(position=[1e-3, 0], joints=[0.0] * 5))):
                    topic = keys.segment_key(ROBOT.name, s, kind)
                    rec.write(topic, stamp, schema.encode(kind, k, stamp, **fields), k)
                    written.append((topic, stamp))
    return written


def _chunks(path: Path) -> list[tuple[int, int]]:
    """(end offset, message count) of every chunk of a complete file, from its chunk index."""
    out = []
    with open(path, "rb") as f:
        for index in make_reader(f).get_summary().chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            count = sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))
            out.append((index.chunk_start_offset + index.chunk_length, count))
    return out


def _metadata_ends(path: Path) -> dict[str, int]:
    """End offset of each metadata record, by name."""
    with open(path, "rb") as f:
        return {i.name: i.offset + i.length for i in make_reader(f).get_summary().metadata_indexes}


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "complete.mcap"
    written = _write(path, 3.0)
    ends = _metadata_ends(path)
    assert ends["clarke.robot"] < ends["clarke.run"] < _chunks(path)[0][0]
    return path, written, _chunks(path), ends


def _offsets(size: int, chunks, metadata_ends: dict[str, int]) -> list[int]:
    rng = np.random.default_rng(20261216)
    cuts = set(range(0, metadata_ends["clarke.run"] + 2))
    for end, _ in chunks:
        cuts |= {end - 1, end, end + 1}
    cuts |= set(rng.integers(0, size, 80).tolist())
    cuts |= {size - 1, size}
    return sorted(c for c in cuts if 0 <= c <= size)


CLEAR_ERROR = re.compile(r"is empty|inside the MCAP magic|no clarke\.robot metadata record")


def test_a_recording_cut_at_any_byte_reads_back_every_whole_chunk(complete, tmp_path):
    """read_recording on any prefix returns exactly the messages of the chunks whole in it, or a ClarkeError naming why."""
    path, written, chunks, ends = complete
    data = path.read_bytes()
    assert len(chunks) >= 6
    cut_path = tmp_path / "cut.mcap"
    refused = read = 0
    for cut in _offsets(len(data), chunks, ends):
        cut_path.write_bytes(data[:cut])
        expected = sum(n for end, n in chunks if end <= cut)
        try:
            rec = read_recording(cut_path)
        except ClarkeError as exc:
            assert cut < ends["clarke.robot"], f"cut at {cut}: refused a file whose robot metadata is whole: {exc}"
            assert str(cut_path) in str(exc) and CLEAR_ERROR.search(str(exc)), str(exc)
            refused += 1
            continue
        read += 1
        assert rec.truncated == (cut < len(data)), cut
        assert rec.recovered == expected, f"cut at {cut}: recovered {rec.recovered}, whole chunks hold {expected}"
        assert rec.robot.to_dict() == ROBOT.to_dict()
        assert rec.run_info == ({"loop": "closed", "source": "test"} if cut >= ends["clarke.run"] else {})
        got = sum(len(st) for st in rec.streams.values())
        assert got == expected and not rec.rejected
        if rec.truncated:
            assert "bytes are intact" in rec.problem
        for st in rec.streams.values():
            assert np.all(np.diff(st.stamp_ns) > 0)
    assert refused > 0 and read > 100


def test_recover_writes_a_complete_indexed_copy_of_every_whole_chunk(complete, tmp_path):
    """recover_recording on a prefix writes a complete file with a summary holding the whole chunks' messages, metadata and channels."""
    path, written, chunks, ends = complete
    data = path.read_bytes()
    cut_path, fixed = tmp_path / "cut.mcap", tmp_path / "fixed.mcap"
    cuts = _offsets(len(data), chunks, ends)[::4] + [ends["clarke.robot"], ends["clarke.run"], len(data)]
    for cut in cuts:
        cut_path.write_bytes(data[:cut])
        expected = sum(n for end, n in chunks if end <= cut)
        try:
            r = recover_recording(cut_path, fixed)
        except ClarkeError as exc:
            assert cut < ends["clarke.robot"] and CLEAR_ERROR.search(str(exc)), f"cut at {cut}: {exc}"
            assert not (tmp_path / "fixed.mcap.part").exists()
            continue
        metadata = 2 if cut >= ends["clarke.run"] else 1
        assert (r.messages, r.complete, r.metadata) == (expected, cut == len(data), metadata), cut
        with open(fixed, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics.message_count == expected
            got = [(c.topic, m.log_time) for _, c, m in reader.iter_messages(log_time_order=False)]
            assert [m.name for m in reader.iter_metadata()] == ["clarke.robot", "clarke.run"][:metadata]
        assert got == written[:expected], f"cut at {cut}: the recovered messages are not the first {expected} written"
        assert r.channels == len({t for t, _ in got})
        again = read_recording(fixed)
        assert not again.truncated and again.recovered == expected


def test_a_complete_file_is_read_through_its_index(complete, monkeypatch):
    """A file with an intact summary is read through its chunk index, never scanned as a stream."""
    from recordings import recording

    def no_scan(*args):
        raise AssertionError("a complete file was scanned as a stream")
    monkeypatch.setattr(recording, "_read_stream", no_scan)
    path, written, _, _ = complete
    rec = read_recording(path)
    assert not rec.truncated and rec.recovered == len(written) and rec.problem == ""


def test_a_damaged_chunk_ends_the_reading_at_the_chunk_before_it(complete, tmp_path):
    """A flipped byte in a chunk's compressed data is caught by its CRC or decompression: reading and recovery stop before that chunk, even with an intact summary."""
    path, _, chunks, _ = complete
    data = bytearray(path.read_bytes())
    rng = np.random.default_rng(3)
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    for k in (0, 2, len(indexes) - 1):
        index = indexes[k]
        end = index.chunk_start_offset + index.chunk_length
        at = int(rng.integers(end - index.compressed_size, end))
        bad = bytearray(data)
        bad[at] ^= 0xFF
        damaged = tmp_path / f"damaged{k}.mcap"
        damaged.write_bytes(bytes(bad))
        expected = sum(n for _, n in chunks[:k])
        rec = read_recording(damaged)
        assert rec.truncated and rec.recovered == expected, (k, rec.recovered, expected)
        assert f"damaged record at byte {index.chunk_start_offset}" in rec.problem, rec.problem
        r = recover_recording(damaged, tmp_path / "fixed.mcap")
        assert r.messages == expected and not r.complete


def test_chunks_are_bounded_in_log_time():
    """Messages spanning 5 s make at least 5 chunks, none spanning more than CHUNK_SPAN_S (0.5 s) of log time."""
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "span.mcap"
        _write(path, 5.0)
        with open(path, "rb") as f:
            indexes = make_reader(f).get_summary().chunk_indexes
    assert len(indexes) >= 5 / CHUNK_SPAN_S
    for index in indexes:
        assert index.message_end_time - index.message_start_time <= CHUNK_SPAN_S * 1e9


def test_chunks_are_bounded_in_size(tmp_path):
    """Large messages with one stamp (no time bound applies) close a chunk once it holds chunk_bytes."""
    path = tmp_path / "size.mcap"
    payload = msgpack.packb({"v": 1, "seq": 0, "stamp": T0_NS, "blob": bytes(5000)})
    with McapRecorder(path, ROBOT, chunk_bytes=64 * 1024) as rec:
        for k in range(200):
            rec.write("clarke/demo/0/blob", T0_NS, payload, k)
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    assert len(indexes) >= 200 * 5000 // (64 * 1024)
    assert max(i.uncompressed_size for i in indexes) <= 64 * 1024 + 5100
    assert rec.chunks == len(indexes)


def test_metadata_and_closed_chunks_are_on_disk_while_the_writer_is_open(tmp_path):
    """Before the first message the file already holds the robot; after end_chunk_older_than every earlier message is readable, the writer still open."""
    path = tmp_path / "live.mcap"
    rec = McapRecorder(path, ROBOT, {"loop": "closed"})
    try:
        early = read_recording(path)
        assert early.robot.to_dict() == ROBOT.to_dict() and early.truncated and early.recovered == 0
        stamp = T0_NS
        for k in range(30):   # 0.29 s of log time: below the span bound, the chunk stays open
            rec.write(keys.segment_key("demo", 0, "command"), stamp + k * STEP_NS,
                      schema.encode("command", k, stamp + k * STEP_NS, position=[0.0, 0.0]), k)
        assert not rec.end_chunk_older_than(10.0)
        assert read_recording(path).recovered == 0
        time.sleep(0.06)
        assert rec.end_chunk_older_than(0.05)
        live = read_recording(path)
        assert live.truncated and live.recovered == 30 and len(live.stream(0, "command")) == 30
    finally:
        rec.close()
    assert not read_recording(path).truncated


def test_files_that_are_not_recordings_are_refused_with_one_clear_error(tmp_path):
    """Empty, foreign and metadata-less files raise ClarkeError naming the file and the reason, from both readers."""
    cases = {"empty.mcap": (b"", "is empty"),
             "text.mcap": (b"hello, this is not MCAP\n" * 10, "is not an MCAP file"),
             "magic.mcap": (b"\x89MCA", "inside the MCAP magic")}
    for name, (data, needle) in cases.items():
        (tmp_path / name).write_bytes(data)
    plain = tmp_path / "plain.mcap"
    with open(plain, "wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("clarke/demo/0/command", "msgpack", 0)
        w.add_message(ch, T0_NS, schema.encode("command", 0, T0_NS, position=[0, 0]), T0_NS)
        w.finish()
    cases["plain.mcap"] = (None, "no clarke.robot metadata record")
    for name, (_, needle) in cases.items():
        for call in (lambda p: read_recording(p), lambda p: recover_recording(p, tmp_path / "out.mcap")):
            with pytest.raises(ClarkeError, match=re.escape(needle)) as info:
                call(tmp_path / name)
            assert str(tmp_path / name) in str(info.value)
        assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.part").exists()
    with pytest.raises(ClarkeError, match="is the input file"):
        recover_recording(plain, plain)


def _docs_reader():
    """The `messages(path)` recipe of docs/protocol.md, executed as written."""
    text = (ROOT / "docs" / "protocol.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    code = next(b for b in blocks if "def messages(path)" in b)
    namespace: dict = {}
    exec(compile(code, "docs/protocol.md", "exec"), namespace)
    return namespace["messages"]


def test_the_reader_shown_in_the_docs_reads_complete_and_cut_short_files(complete, tmp_path, capsys):
    """The recipe of docs/protocol.md returns every message of a complete file and every whole chunk's of a prefix."""
    messages = _docs_reader()
    path, written, chunks, _ = complete
    assert sorted((t, s) for t, s, _ in messages(path)) == sorted(written)
    data = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    for end, _ in chunks[1:4]:
        for cut in (end - 1, end):
            cut_path.write_bytes(data[:cut])
            expected = sum(n for e, n in chunks if e <= cut)
            got = [(t, s) for t, s, msg in messages(cut_path)]
            assert got == written[:expected], cut
    assert "is truncated" in capsys.readouterr().out
