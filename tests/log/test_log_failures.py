"""Issue 14: a full disk or a log directory removed mid-run. The recorder keeps taking
records, counts every one it could not write, and says so (``close()`` -> ``LogFailures``;
the commands: one line on stderr, exit status 1)."""

from __future__ import annotations

import errno
import io
import os
import shutil
import subprocess
import time
from collections import Counter

import pytest
from log_fakes import FakeResult, fake_trace

from vinjector.log import schema as S
from vinjector.log.mcap_recorder import McapRecorder
from vinjector.log.reader import LogFile
from vinjector.log.sink import McapSink


@pytest.fixture
def small_fs(tmp_path):
    """A real 2 MB filesystem (tmpfs; needs root, as on the development VM and in CI)."""
    mount = tmp_path / "small"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)],
                          capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()} "
                    "(test_sink_counts_what_a_full_device_refused covers the logic)")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def _in_file(path) -> Counter:
    """Messages readable in the file, by item kind."""
    got: Counter = Counter()
    for m in LogFile(path).messages():
        parsed = S.parse_injector_topic(m.topic)
        if parsed:
            got[parsed[1]] += 1
        elif m.topic in (S.TOPIC_RX, S.TOPIC_TX):
            got["frame"] += 1
        elif m.topic == S.TOPIC_STATUS:
            got["status"] += 1
    return got


def _feed(rec, n: int, start: int = 0) -> Counter:
    import can

    offered: Counter = Counter()
    msg = can.Message(arbitration_id=0x100, data=bytes(8), timestamp=time.time())
    for i in range(start, start + n):
        rec.frame("rx", msg)
        rec.command({"cylinder": 1 + i % 4, "counter": i, "status": "ACCEPTED"})
        rec.shot(1 + i % 4, time.time_ns(), FakeResult(trace=fake_trace(200, seed=i % 7)))
        rec.result({"cylinder": 1 + i % 4, "cmd_counter": i, "status": "OK"})
        offered.update(frame=1, command=1, shot=1, result=1)
    return offered


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_full_disk_every_record_counted(small_fs, writer):
    path = small_fs / "run.mcap"
    rec = McapRecorder(path, writer=writer)
    offered = _feed(rec, 8000)   # a few kB a command with its trace: 2 MB fill up
    failures = rec.close()
    assert failures is not None
    assert "No space left on device" in failures.first_error
    got = _in_file(path)
    assert got["command"] > 100, got   # what fitted is readable
    for kind in ("frame", "command", "shot", "result"):
        # every record is either in the file or counted: nothing unaccounted
        assert got[kind] + failures.not_written.get(kind, 0) == offered[kind], kind
    # a shot's own trace goes out with its shot: every shot in the file has its trace, and
    # every trace not in the file is that of a shot counted as not written
    assert got["trace"] == got["shot"]
    line = failures.line()
    assert line.startswith(f"vinjector: log {path}: ") and "\n" not in line
    assert f"{failures.not_written['command']:,} command" in line


def test_log_directory_removed(tmp_path):
    folder = tmp_path / "logs"
    folder.mkdir()
    rec = McapRecorder(folder / "run.mcap")
    offered = _feed(rec, 200)
    assert rec.flush()
    shutil.rmtree(folder)
    offered += _feed(rec, 200, start=200)
    failures = rec.close()
    assert failures is not None and "no longer exists" in failures.first_error
    # what went out after the removal is counted; nothing is claimed written that was not
    assert failures.not_written["command"] >= 200
    assert sum(offered.values()) >= failures.total


class _SmallDevice(io.RawIOBase):
    """A file object that takes ``room`` bytes, then fails as a full disk does."""

    def __init__(self, room: int) -> None:
        self.data = bytearray()
        self.room = room

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return len(self.data)

    def seek(self, offset: int, whence: int = 0) -> int:
        return len(self.data)

    def truncate(self, size=None) -> int:
        del self.data[size:]
        return size

    def write(self, b) -> int:
        left = self.room - len(self.data)
        if left <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.data += bytes(b)[:left]
        return min(len(b), left)


def test_sink_counts_what_a_full_device_refused(tmp_path):
    dev = _SmallDevice(40_000)
    sink = McapSink(dev, chunk_size=4096)
    offered: Counter = Counter()
    for i in range(3000):
        sink.handle(("command", time.time_ns(), {"cylinder": 1, "counter": i}))
        offered["command"] += 1
        if i % 50 == 0:
            sink.flush()
    sink.finish()
    assert sink.failed and "No space left" in sink.first_error
    (tmp_path / "cut.mcap").write_bytes(dev.data)
    got = _in_file(tmp_path / "cut.mcap")
    assert 0 < got["command"] < 3000
    assert got["command"] == sink.written["command"]
    assert got["command"] + sink.not_written["command"] == offered["command"]


def test_full_disk_counts_the_recomputed_traces_it_could_not_write(small_fs, held_trace_stage):
    """Shots written before the disk filled announce traces (``has_trace``) that came back
    from the trace stage after: counted as not written (they were counted written, and
    close() said nothing was lost)."""
    from vinjector import default_parameters, simulate_shot

    params = default_parameters()
    shots = [simulate_shot(300e-6 + i * 10e-6, 800e5, params) for i in range(10)]
    path = small_fs / "run.mcap"
    rec = McapRecorder(path)
    rec.injector_parameters(1, params)
    start = time.time_ns()
    for i, shot in enumerate(shots):
        rec.shot(1, start + i, shot)
    assert rec.flush()   # the shots are in the file; their traces wait for the held stage
    st = os.statvfs(small_fs)
    try:
        (small_fs / "filler").write_bytes(bytes(st.f_bavail * st.f_frsize))
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    held_trace_stage.release()
    failures = rec.close()
    assert failures is not None and "No space left on device" in failures.first_error
    assert failures.not_written == {"trace": 10}
    shots_in_file = [m.data for m in LogFile(path).messages("/injector/1/shot")]
    assert len(shots_in_file) == 10 and all(s["has_trace"] for s in shots_in_file)
    assert _in_file(path)["trace"] == 0
    assert rec.stats()["traces"]["requested"] == 10
    assert rec.stats()["traces"]["written"] == 0


def test_sink_counts_recomputed_traces_once_written_out():
    """The recomputed traces (the trace stage's) the sink reports written are those that
    reached the output: not those added since, nor those lost to a failed write-out."""
    import numpy as np

    from vinjector.log.trace_codec import trace_messages

    trace = np.stack([np.arange(50, dtype=float) * (k + 1) for k in range(len(S.TRACE_SIGNALS))])
    dev = _SmallDevice(10**6)
    sink = McapSink(dev, chunk_size=1 << 20)
    t = time.time_ns()
    sink.add_trace_messages(1, trace_messages(1, t, t, trace))
    assert (sink.recomputed_pending, sink.recomputed_written) == (1, 0)
    assert sink.flush()
    assert (sink.recomputed_pending, sink.recomputed_written) == (0, 1)
    dev.room = len(dev.data)   # full from now on
    sink.add_trace_messages(1, trace_messages(1, t + 1, t + 1, trace))
    assert not sink.flush()
    sink.add_trace_messages(1, trace_messages(1, t + 2, t + 2, trace))   # after the failure
    assert (sink.recomputed_pending, sink.recomputed_written) == (0, 1)
    assert sink.written["trace"] == 1 and sink.not_written["trace"] == 2


def test_serve_reports_a_full_disk(small_fs, capsys):
    """``serve`` keeps answering, then says what its log lost, in one line, exit 1."""
    from vinjector.cli import main

    st = os.statvfs(small_fs)
    # room for the start of the log (~half of the demo's 50 kB), not for all of it
    (small_fs / "filler").write_bytes(bytes(st.f_bavail * st.f_frsize - 24 * 1024))
    code = main(["serve", "--demo", "--timing", "immediate", "--log", str(small_fs / "run.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert err[-1].startswith("vinjector: log ") and "records not written" in err[-1]
    assert "No space left on device" in err[-1]


def test_a_writer_that_cannot_start_fails_the_log_not_the_caller(tmp_path):
    """The process writer starts in the background; one that cannot write its first bytes
    (here /dev/full: it opens, every write is ENOSPC) makes the log fail with its reason, and
    every record handed in is counted, none silently lost."""
    rec = McapRecorder("/dev/full", writer="process", trace_interval_s=None)
    rec.metadata("run", {"test": "full"})
    for n in range(5):
        rec.command({"cylinder": 1, "n": n})
    failures = rec.close()
    assert failures is not None
    assert failures.not_written == {"metadata": 1, "command": 5}
    assert "cannot write /dev/full" in failures.line()
    assert "No space left on device" in failures.line()


def test_a_log_path_that_cannot_be_opened_is_refused_at_once(tmp_path):
    with pytest.raises(OSError, match=r"cannot write .*/no-dir/x.mcap: .*No such file"):
        McapRecorder(tmp_path / "no-dir" / "x.mcap", writer="process")
