"""The documented range of every input that sizes a run: robot files, durations, seeds, sample counts.

One table (docs/robot-file.md) lists these limits and the reason for each. A value outside its
range is refused with a :class:`~common.errors.ConfigError` naming it, before anything is
allocated or started (issue 26, finding 5: ``n = 2**63`` raised ``MemoryError``, a FIFO as the
robot file blocked forever, ``--settle 1e9`` asked for 2.26 TiB).

- A robot file (and the ``clarke.robot`` metadata of a recording) is a regular file of at most
  :data:`MAX_ROBOT_FILE_BYTES`, UTF-8 text, its tables and arrays nested at most
  :data:`MAX_NESTING` deep; it has 1 to :data:`MAX_SEGMENTS` segments of 3 to
  :data:`MAX_JOINTS` joints each.
- Durations a user asks for (``framework.t_user_s``, ``--settle``) are finite, in
  [0, :data:`MAX_DURATION_S`] s.
- Seeds are integers in [0, :data:`MAX_SEED`] (numpy's legacy ``RandomState`` rule, so that a
  seed means the same to every generator).
- One simulated run (``clarke simulate``; the open-loop model of ``clarke demo``) has at most
  :data:`MAX_SIMULATED_SAMPLES` samples times segments.
"""

from __future__ import annotations

import math
import os
import stat

from .errors import ConfigError

#: Largest robot file [bytes]: the shipped ones are under 3 KiB, a 64 x 64 robot with every
#: joint's angle, distance and drive written out under 200 KiB.
MAX_ROBOT_FILE_BYTES = 1 << 20
#: Deepest nesting of tables and arrays, the file itself counting 1 (a segment's drive table's
#: ``node_ids`` is at 5). Deeper input made the TOML and JSON parsers raise RecursionError.
MAX_NESTING = 8
#: Most segments of a robot, and most joints of a segment. The CAN protocol carries at most
#: 16 of each (robot_bridge.clarke_can.frames); the offline simulation and the services allow more.
MAX_SEGMENTS = 64
MAX_JOINTS = 64
#: Longest duration a user asks for [s]: a motion's least duration ``t_user_s``, the settle time.
MAX_DURATION_S = 3600.0
#: Largest seed.
MAX_SEED = 2**32 - 1
#: Most samples x segments of one simulated run: about 20 minutes and a few GiB here (43 k took
#: 42 s and 250 MiB for ``clarke simulate``, recordings, figures and export included).
MAX_SIMULATED_SAMPLES = 1_000_000


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_text_file(path, what: str = "robot file", limit: int = MAX_ROBOT_FILE_BYTES) -> str:
    """The UTF-8 text of the regular file ``path``, at most ``limit`` bytes; ``what`` names it in errors.

    Opened without blocking (a FIFO would wait for a writer forever), checked to be a regular
    file, read up to one byte past the limit (``/dev/zero`` never ends), decoded strictly.

    Raises
    ------
    ConfigError
        ``cannot read robot file <path>: <reason>``, or naming the kind, the size or the first
        byte that is not UTF-8.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(f"{what} {path} is {_kind(mode)}, not a regular file")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, limit + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror}") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:
        raise ConfigError(f"{what} {path} is larger than {limit // (1 << 20)} MiB ({limit} bytes), the limit")
    return decode_utf8(data, f"{what} {path}")


def decode_utf8(data: bytes, what: str) -> str:
    """``data`` decoded as UTF-8; a ConfigError names ``what`` and the first bad byte otherwise."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        hint = " (it looks like UTF-16)" if data[:2] in (b"\xff\xfe", b"\xfe\xff") else ""
        raise ConfigError(f"{what} is not UTF-8 text{hint}: byte 0x{data[exc.start]:02x} at offset {exc.start}; "
                          "save it as UTF-8") from None


def nesting_depth(value, stop: int = MAX_NESTING) -> int:
    """How deep dicts and lists nest in ``value`` (a scalar 0, ``{}`` 1), counted up to ``stop + 1``.

    Iterative, so any depth is safe to measure.
    """
    deepest, todo = 0, [(value, 1)]
    while todo:
        item, depth = todo.pop()
        if isinstance(item, dict):
            children = item.values()
        elif isinstance(item, (list, tuple)):
            children = item
        else:
            continue
        deepest = max(deepest, depth)
        if deepest > stop:
            return deepest
        todo.extend((child, depth + 1) for child in children)
    return deepest


def nesting_error(source: str) -> ConfigError:
    """The error of input nested more than :data:`MAX_NESTING` deep (also when a parser's recursion limit said so)."""
    return ConfigError(f"{source}: tables or arrays nested more than {MAX_NESTING} deep (a robot file needs 5)")


def check_nesting(data, source: str) -> None:
    """Raise ConfigError when ``data`` nests deeper than :data:`MAX_NESTING`."""
    if nesting_depth(data) > MAX_NESTING:
        raise nesting_error(source)


def check_duration(name: str, value) -> float:
    """``value`` [s] as float, finite in [0, :data:`MAX_DURATION_S`]; ``name`` labels the error."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            math.isfinite(value) and 0.0 <= value <= MAX_DURATION_S):
        raise ConfigError(f"{name} must be a finite number of seconds in [0, {MAX_DURATION_S:g}], got {value!r}")
    return float(value)


def check_seed(name: str, value) -> int:
    """``value`` as int in [0, :data:`MAX_SEED`]; ``name`` labels the error."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise ConfigError(f"{name} must be an integer in [0, {MAX_SEED}] (2^32 - 1), got {value!r}")
    return value


def check_simulated_samples(samples: int, segments: int, why: str) -> None:
    """Raise ConfigError when ``samples x segments`` exceeds :data:`MAX_SIMULATED_SAMPLES`; ``why`` says what set the length."""
    if samples * segments > MAX_SIMULATED_SAMPLES:
        raise ConfigError(f"the run would simulate {samples} samples x {segments} segments = {samples * segments}, "
                          f"more than the limit of {MAX_SIMULATED_SAMPLES} ({why}): ask for a shorter run")
