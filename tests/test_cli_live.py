"""``sonarkit msis live``: bad sources make no output, undecodable streams warn, the receive
thread's queue counts what it drops."""

import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest

from sonarkit.cli import main
from sonarkit.io.base import write_beams
from sonarkit.io.live import ByteSource, QueuedSource, live_beams
from test_cli import run, tank_beams


def refused_port() -> int:
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                      # nobody listens there now
    return port


@pytest.mark.parametrize("source, words", [("http://x", "not a live source"), ("udp://127.0.0.1", "HOST:PORT"),
                                           ("udp://127.0.0.1:abc", "HOST:PORT"), ("tcp://127.0.0.1:{port}", "cannot connect")])
def test_bad_source_makes_no_output(source, words, tmp_path, capsys):
    source = source.format(port=refused_port())
    out = tmp_path / "new" / "OUT"
    code, _, err = run(["msis", "live", source, "--out", str(out), "--idle-timeout", "1"], capsys)
    assert code == 2
    assert err.strip().splitlines() == [f"sonarkit: error: {source}: " + err.split(f"{source}: ", 1)[1].strip()]
    assert words in err
    assert not (tmp_path / "new").exists()


def live_stdin(data: bytes, tmp_path, fmt="seanet"):
    p = subprocess.run([sys.executable, "-m", "sonarkit.cli", "msis", "live", "-", "--format", fmt, "--out",
                        str(tmp_path / "o"), "--plots", "0", "--idle-timeout", "5"],
                       input=data, capture_output=True, timeout=120)
    return p.returncode, p.stdout.decode(), p.stderr.decode()


def test_stdin_that_decodes_to_nothing_is_an_error(tmp_path):
    junk = np.random.default_rng(3).bytes(20000).replace(b"@", b"?")
    v4 = tmp_path / "t.V4LOG"
    write_beams(v4, tank_beams(1), format="seanet")          # a file, not a packet stream
    for data, extra in ((junk, None), (v4.read_bytes(), "V4LOG")):
        code, out, err = live_stdin(data, tmp_path)
        assert code == 2, err                                # bad input: as `msis corners` of no beams
        # one line: the reader's warning of the bytes it skipped is not printed before the error
        errs = err.strip().splitlines()
        assert len(errs) == 1 and errs[0].startswith("sonarkit: error: -: ") and "Traceback" not in err, err
        assert f"{len(data)} bytes read" in errs[0] and "no seanet beam" in errs[0]
        if extra:
            assert extra in errs[0]
        assert not (tmp_path / "o").exists()


def test_beams_but_no_complete_scan_warns(tmp_path, capsys):
    """150 beams (135 degrees) on a TCP stream, full turns asked for: beams, but no scan."""
    from test_io_live import tcp_server

    rec = tmp_path / "half.ping360.bin"
    write_beams(rec, tank_beams(1)[:150], format="ping360")
    port = tcp_server(rec.read_bytes())
    code, out, err = run(["msis", "live", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "o"),
                          "--idle-timeout", "5", "--scan-mode", "full", "--plots", "0"], capsys)
    assert code == 0 and "0 scans" in out
    assert "150 beams read but no complete scan in them with --scan-mode full" in err


def fake_source(chunks, lossy):
    """A source that gives ``chunks`` as fast as it is read; ``.exhausted`` is set once it has
    given them all (every chunk was then queued or dropped)."""
    it = iter(chunks)
    exhausted = threading.Event()

    def read(n):
        b = next(it, b"")
        if not b:
            exhausted.set()
        return b

    src = ByteSource("fake", read, lambda: None, 5.0, lossy=lossy)
    src.exhausted = exhausted
    return src


def wait_receiver_done(q: QueuedSource):
    assert q.src.exhausted.wait(10)                # the consumer was busy all along


def drain(q):
    got = []
    while True:
        b = q.read(65536)
        if not b:
            return got
        got.append(b)


def test_lossy_source_drops_what_overflows_the_queue_and_counts_it():
    chunks = [bytes([i]) * 100 for i in range(50)]
    q = QueuedSource(fake_source(chunks, lossy=True), max_chunks=4)
    wait_receiver_done(q)                          # the consumer was busy the whole time
    got = drain(q)
    assert got == chunks[:4]                       # the oldest kept, in order
    assert (q.n_dropped, q.n_dropped_bytes) == (46, 4600)
    assert q.n_bytes == 5000


def test_stream_source_waits_instead_of_dropping():
    chunks = [bytes([i]) * 100 for i in range(50)]
    q = QueuedSource(fake_source(chunks, lossy=False), max_chunks=4)
    time.sleep(0.05)
    assert drain(q) == chunks and q.n_dropped == 0


def test_source_errors_reach_the_consumer():
    from sonarkit.core.errors import InputError

    def bad(n):
        raise OSError(5, "Input/output error")

    q = QueuedSource(ByteSource("dev", bad, lambda: None, 1.0), max_chunks=4)
    with pytest.raises(InputError, match="dev: read failed"):
        q.read(10)


def test_dropped_datagrams_are_reported_once_at_the_end(tmp_path):
    """A Ping360 stream as datagrams into a queue of 8 while the consumer is busy: the beams of
    the kept datagrams come out, and one warning counts the rest."""
    from sonarkit.io import ping360

    rec = tmp_path / "r.ping360.bin"
    write_beams(rec, tank_beams(1)[:40], format="ping360")
    data = rec.read_bytes()
    msgs = [data[o:o + 10 + len(p)] for o, _m, _s, _d, p in ping360.iter_messages(data)]
    assert len(msgs) >= 40
    q = QueuedSource(fake_source(msgs, lossy=True), max_chunks=8)
    wait_receiver_done(q)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        beams = list(live_beams(q, "ping360"))
    assert 1 <= len(beams) <= 8
    drops = [str(x.message) for x in w if "dropped" in str(x.message)]
    assert len(drops) == 1 and f"{len(msgs) - 8} chunks" in drops[0]


def test_live_beams_opens_the_source_at_once():
    """The source is opened when live_beams is called, not at the first beam."""
    from sonarkit.core.errors import InputError

    with pytest.raises(InputError, match="cannot connect"):
        live_beams(f"tcp://127.0.0.1:{refused_port()}", "ping360", idle_timeout_s=1)


def test_closing_before_the_first_beam_stops_the_receiver():
    stop = threading.Event()

    def read(n):
        stop.wait(0.05)
        return b"x"

    src = ByteSource("slow", read, stop.set, 5.0)
    beams = live_beams(src, "seanet")
    beams.close()
    assert src.closed and not beams.source._thread.is_alive()   # noqa: SLF001


@pytest.mark.parametrize("fmt", ["ping360", "seanet"])
def test_empty_stdin_warns_and_makes_no_output(fmt, tmp_path):
    """Nothing on standard input: exit 0 with one warning for either format, no OUT folder."""
    p = subprocess.run([sys.executable, "-m", "sonarkit.cli", "msis", "live", "-", "--format", fmt, "--out",
                        str(tmp_path / "new" / "o"), "--idle-timeout", "1"],
                       stdin=subprocess.DEVNULL, capture_output=True, timeout=120)
    err = p.stderr.decode()
    assert p.returncode == 0, err
    assert "0 scans" in p.stdout.decode()
    assert err.strip().splitlines() == ["sonarkit: warning: -: no bytes arrived "
                                        "(ended after 1 s of silence or by the peer)"]
    assert not (tmp_path / "new").exists()


def test_ping360_stdin_that_decodes_to_nothing_is_an_error(tmp_path):
    """Random bytes read as Ping360: not the file reader's 'not a Ping360 recording' error, but
    the command's one line naming what was read, exit 2 (as `msis corners` on a file of no beams);
    no output."""
    junk = np.random.default_rng(4).bytes(20000).replace(b"BR", b"xx")
    code, out, err = live_stdin(junk, tmp_path, fmt="ping360")
    assert code == 2, err
    assert "Traceback" not in err and "not a Ping360 recording" not in err
    lines = err.strip().splitlines()                     # the error alone, no skip warning before it
    assert len(lines) == 1 and lines[0].startswith("sonarkit: error: -: ")
    assert f"{len(junk)} bytes read" in lines[0] and "no ping360 beam" in lines[0], err
    assert not (tmp_path / "o").exists()


def silent_tcp_server(hold_s: float = 3.0):
    """A one-shot TCP server on loopback that accepts and sends nothing for ``hold_s`` seconds."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    srv.settimeout(10)

    def serve():
        try:
            c, _ = srv.accept()
            with c:
                time.sleep(hold_s)
        finally:
            srv.close()

    threading.Thread(target=serve, daemon=True).start()
    return srv.getsockname()[1]


@pytest.mark.parametrize("fmt", ["ping360", "seanet"])
def test_silent_tcp_peer_warns_names_the_url_and_makes_no_output(fmt, tmp_path, capsys):
    port = silent_tcp_server()
    source = f"tcp://127.0.0.1:{port}"
    out = tmp_path / "o"
    code, stdout, err = run(["msis", "live", source, "--format", fmt, "--out", str(out),
                             "--idle-timeout", "1", "--plots", "0"], capsys)
    assert code == 0 and "0 scans" in stdout, err
    assert err.strip().splitlines() == [f"sonarkit: warning: {source}: no bytes arrived "
                                        "(ended after 1 s of silence or by the peer)"]
    assert not out.exists()


def test_existing_out_folder_is_left_as_it_was_when_no_scan_completes(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    port = silent_tcp_server(1.0)
    code, _, err = run(["msis", "live", f"tcp://127.0.0.1:{port}", "--out", str(out), "--idle-timeout", "1"], capsys)
    assert code == 0 and list(out.iterdir()) == []


def test_ping360_stream_errors_keep_the_url_whole(tmp_path):
    """The source name reaches the reader's messages as given (not as Path('tcp://...'))."""
    from test_io_live import tcp_server

    rec = tmp_path / "r.ping360.bin"
    write_beams(rec, tank_beams(1)[:20], format="ping360")
    data = rec.read_bytes()
    port = tcp_server(data[:len(data) // 2] + b"\0" * 50)   # cut in the middle of a message
    source = f"tcp://127.0.0.1:{port}"
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        beams = list(live_beams(source, "ping360", idle_timeout_s=5))
    assert 1 <= len(beams) < 20
    msgs = [str(x.message) for x in w]
    assert msgs and all(m.startswith(f"{source}: ") for m in msgs), msgs


def test_corners_jsonl_is_written_once_a_scan_completes(tmp_path, capsys):
    from test_io_live import tcp_server

    rec = tmp_path / "two.ping360.bin"
    write_beams(rec, tank_beams(2), format="ping360")
    port = tcp_server(rec.read_bytes())
    out = tmp_path / "new" / "o"
    code, stdout, err = run(["msis", "live", f"tcp://127.0.0.1:{port}", "--out", str(out),
                             "--idle-timeout", "5", "--plots", "0"], capsys)
    assert code == 0, err
    lines = (out / "corners.jsonl").read_text().splitlines()
    assert len(lines) >= 1 and f"{len(lines)} scans" in stdout


def test_stdin_left_open_ends_after_the_idle_timeout_and_a_rerun_replaces_the_file(tmp_path):
    """A producer that stops sending but keeps the pipe open: the run ends after --idle-timeout
    of silence (it had waited for the pipe to close), with its scans; a second run into the same
    folder replaces the first run's corners.jsonl instead of appending to it."""
    rec = tmp_path / "t.ping360.bin"
    write_beams(rec, tank_beams(2), format="ping360")
    for _ in range(2):
        p = subprocess.Popen([sys.executable, "-m", "sonarkit.cli", "msis", "live", "-", "--format", "ping360",
                              "--out", str(tmp_path / "o"), "--plots", "0", "--idle-timeout", "2"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        p.stdin.write(rec.read_bytes())
        p.stdin.flush()
        try:
            p.wait(timeout=60)                      # the pipe stays open all the while
        finally:
            p.stdin.close()
            if p.poll() is None:
                p.kill()
        assert p.returncode == 0, p.stderr.read().decode()
        assert "2 scans" in p.stdout.read().decode()
        lines = (tmp_path / "o" / "corners.jsonl").read_text().splitlines()
        assert len(lines) == 2
