"""Downloads from a hostile or broken server: an overall deadline, a size cap,
checked settings, nothing left behind in the cache.

Every server here listens on 127.0.0.1 only and every slow reply is a bounded
loop that also stops when the test ends, so each test takes a few seconds.
"""

from __future__ import annotations

import errno
import http.server
import shutil
import ssl
import subprocess
import threading
import time
from types import SimpleNamespace

import pytest
from test_data import _closed_port, synthetic_amc, synthetic_asf

from hgp_ppl import DataError, load_skeleton, load_trial
from hgp_ppl import data as hdata

DRIP_S = 0.2  # one byte every DRIP_S seconds: each read is quick, the whole never ends
MAX_DRIPS = 50  # ... but the server gives up by itself after MAX_DRIPS * DRIP_S = 10 s


@pytest.fixture
def hostile(tmp_path, monkeypatch):
    """A CMU look-alike on 127.0.0.1; by subject:

    * 99: a good 99.asf and 99_01.amc;
    * 96: 96.asf declares 50000 bytes, then drips one byte every 0.2 s;
    * 95: 95.asf declares Content-Length 100000000, then one byte every 5 s;
    * 94: 94.asf streams 200 KiB without a Content-Length;
    * 93: 93.asf drips its headers one byte every 0.2 s;
    * 92: 92.asf redirects to ftp://; 91: 91.asf 404s.
    Data dir empty, cache in tmp (not created beforehand), HGP_PPL_TIMEOUT_S=1."""
    stop = threading.Event()
    requests: list[str] = []
    good = {"/subjects/99/99.asf": synthetic_asf().encode(), "/subjects/99/99_01.amc": synthetic_amc().encode()}

    class Handler(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"

        def drip(self, data: bytes, every: float, count: int) -> None:
            for i in range(count):
                if stop.wait(every):
                    return
                try:
                    self.wfile.write(data[i % len(data):][:1])
                    self.wfile.flush()
                except OSError:  # the client hung up
                    return

        def do_GET(self):
            requests.append(self.path)
            if self.path in good:
                body = good[self.path]
                self.send_response(200)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
            elif self.path == "/subjects/96/96.asf":
                self.send_response(200)
                self.send_header("Content-Length", "50000")
                self.end_headers()
                self.drip(b"#", DRIP_S, MAX_DRIPS)
            elif self.path == "/subjects/95/95.asf":
                self.send_response(200)
                self.send_header("Content-Length", "100000000")
                self.end_headers()
                self.drip(b"#", 5.0, 2)
            elif self.path == "/subjects/94/94.asf":
                self.send_response(200)
                self.end_headers()
                for _ in range(50):  # 50 * 4 KiB
                    if stop.is_set():
                        return
                    try:
                        self.wfile.write(b"#" * 4096)
                    except OSError:
                        return
            elif self.path == "/subjects/93/93.asf":
                self.wfile.write(b"HTTP/1.0 200 OK\r\n")
                self.wfile.flush()
                self.drip(b"X-Slow: " + b"a" * MAX_DRIPS, DRIP_S, MAX_DRIPS)
            elif self.path == "/subjects/92/92.asf":
                self.send_response(302)
                self.send_header("Location", f"ftp://127.0.0.1:{_closed_port()}/92.asf")
                self.send_header("Content-Length", "0")
                self.end_headers()
            else:
                self.send_error(404)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    for var in ("http_proxy", "HTTP_PROXY", "https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    cache = tmp_path / "cache"
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("HGP_PPL_CMU_URL", f"http://127.0.0.1:{server.server_address[1]}/subjects")
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(cache))
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(empty))
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "1")
    monkeypatch.delenv("HGP_PPL_MAX_DOWNLOAD_MB", raising=False)
    yield SimpleNamespace(requests=requests, cache=cache, tmp=tmp_path)
    stop.set()
    server.shutdown()
    server.server_close()
    thread.join(5)


def _fails(fn, match: str) -> tuple[str, float]:
    """The one-line DataError message of ``fn()`` and the seconds it took."""
    start = time.monotonic()
    with pytest.raises(DataError, match=match) as err:
        fn()
    message = str(err.value)
    assert "\n" not in message
    return message, time.monotonic() - start


# ---------------------------------------------------------------- an overall deadline


def test_deadline_is_for_the_whole_download_not_each_read(hostile):
    # Each byte comes well inside 1 s, so a per-read timeout never fires.
    message, took = _fails(lambda: load_skeleton("96"), "HGP_PPL_TIMEOUT_S")
    assert "96.asf" in message and "within 1 s" in message
    assert took < 3.5, took
    assert not hostile.cache.exists()  # no file, no .part, no empty folder


def test_deadline_covers_headers_that_never_end(hostile):
    message, took = _fails(lambda: load_skeleton("93"), "HGP_PPL_TIMEOUT_S")
    assert "93.asf" in message
    assert took < 3.5, took
    assert not hostile.cache.exists()


# ---------------------------------------------------------------- a size cap


def test_content_length_over_the_cap_is_refused_before_reading(hostile, monkeypatch):
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "20")  # the cap, not the deadline, must stop it
    message, took = _fails(lambda: load_skeleton("95"), "Content-Length 100000000")
    assert "HGP_PPL_MAX_DOWNLOAD_MB" in message and "64 MiB" in message
    assert took < 2.5, took
    assert hostile.requests == ["/subjects/95/95.asf"]
    assert not hostile.cache.exists()


def test_body_over_the_cap_stops_the_download(hostile, monkeypatch):
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "10")
    monkeypatch.setenv("HGP_PPL_MAX_DOWNLOAD_MB", "0.05")  # 52 KiB; the server sends 200 KiB
    message, _ = _fails(lambda: load_skeleton("94"), "stopped")
    assert "0.05 MiB" in message and "HGP_PPL_MAX_DOWNLOAD_MB" in message
    assert not hostile.cache.exists()


def test_cap_and_deadline_leave_good_downloads_alone(hostile, monkeypatch):
    monkeypatch.setenv("HGP_PPL_MAX_DOWNLOAD_MB", "1")
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "5")
    t = load_trial("99_01", [1, 3])
    assert list(t.frame_numbers) == [1, 3]
    assert sorted(p.name for p in (hostile.cache / "99").iterdir()) == ["99.asf", "99_01.amc"]


# ---------------------------------------------------------------- settings


@pytest.mark.parametrize("var, value", [
    ("HGP_PPL_TIMEOUT_S", "abc"), ("HGP_PPL_TIMEOUT_S", "-1"), ("HGP_PPL_TIMEOUT_S", "0"),
    ("HGP_PPL_TIMEOUT_S", "nan"), ("HGP_PPL_TIMEOUT_S", "inf"), ("HGP_PPL_TIMEOUT_S", "1e300"),
    ("HGP_PPL_MAX_DOWNLOAD_MB", "abc"), ("HGP_PPL_MAX_DOWNLOAD_MB", "0"), ("HGP_PPL_MAX_DOWNLOAD_MB", "-5"),
    ("HGP_PPL_MAX_DOWNLOAD_MB", "nan"),
])
def test_bad_settings_are_one_line_errors_naming_the_variable(hostile, monkeypatch, var, value):
    monkeypatch.setenv(var, value)
    _fails(lambda: load_trial("99_01"), f"^{var}='{value}': expected a number of ")
    assert hostile.requests == []  # checked before any request
    assert not hostile.cache.exists()


@pytest.mark.parametrize("url", ["ftp://127.0.0.1/subjects", "notaurl", "file:///etc", "http://", "http://h\nx/"])
def test_bad_cmu_url_names_the_variable(hostile, monkeypatch, url):
    monkeypatch.setenv("HGP_PPL_CMU_URL", url)
    _fails(lambda: load_skeleton("99"), "^HGP_PPL_CMU_URL=.*expected an http:// or https:// URL")
    assert not hostile.cache.exists()


def test_default_url_is_https(monkeypatch):
    # mocap.cs.cmu.edu serves the same /subjects/SS/FILE paths over HTTPS.
    monkeypatch.delenv("HGP_PPL_CMU_URL", raising=False)
    assert hdata.DEFAULT_CMU_URL == "https://mocap.cs.cmu.edu/subjects"
    assert hdata.cmu_url() == hdata.DEFAULT_CMU_URL
    monkeypatch.setenv("HGP_PPL_CMU_URL", "http://mocap.cs.cmu.edu/subjects/")
    assert hdata.cmu_url() == "http://mocap.cs.cmu.edu/subjects"


def test_redirect_off_http_is_refused(hostile):
    message, took = _fails(lambda: load_skeleton("92"), "refused a redirect")
    assert "ftp://" in message and took < 2.5
    assert not hostile.cache.exists()


# ---------------------------------------------------------------- nothing left behind


def test_failed_downloads_leave_no_folder(hostile, monkeypatch):
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "5")
    _fails(lambda: load_trial("91_01"), "404")
    assert not hostile.cache.exists()
    # The skeleton downloads, the trial does not: only the skeleton is left.
    _fails(lambda: load_trial("99_02"), "404")
    assert sorted(p.name for p in hostile.cache.rglob("*")) == ["99", "99.asf"]


def test_a_failed_write_removes_the_folders_it_made(hostile, monkeypatch):
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "5")
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(hostile.tmp / "new" / "cache"))

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(hdata.tempfile, "mkstemp", disk_full)
    message, _ = _fails(lambda: load_skeleton("99"), "No space left on device")
    assert "HGP_PPL_CACHE_DIR" in message
    assert not (hostile.tmp / "new").exists()


def test_cache_dir_that_is_a_file(hostile, monkeypatch):
    (hostile.tmp / "afile").write_text("")
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(hostile.tmp / "afile"))
    _fails(lambda: load_skeleton("99"), "HGP_PPL_CACHE_DIR")
    assert (hostile.tmp / "afile").read_text() == ""


# ---------------------------------------------------------------- over HTTPS (the default scheme)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command to make a certificate")
def test_https_download_deadline_and_no_downgrade(tmp_path, monkeypatch):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "2", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True, timeout=30)
    stop = threading.Event()
    body = synthetic_asf().encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.0"

        def do_GET(self):
            if self.path == "/subjects/92/92.asf":  # https -> http: refused
                self.send_response(302)
                self.send_header("Location", f"http://127.0.0.1:{_closed_port()}/92.asf")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)) if self.path == "/subjects/99/99.asf" else "50000")
            self.end_headers()
            if self.path == "/subjects/99/99.asf":
                self.wfile.write(body)
                return
            for _ in range(MAX_DRIPS):
                if stop.wait(DRIP_S):
                    return
                try:
                    self.wfile.write(b"#")
                    self.wfile.flush()
                except OSError:
                    return

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    context.load_cert_chain(cert, key)
    server.socket = context.wrap_socket(server.socket, server_side=True)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        for var in ("https_proxy", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
            monkeypatch.delenv(var, raising=False)
        monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
        monkeypatch.setenv("SSL_CERT_FILE", str(cert))  # trust the test certificate
        monkeypatch.setenv("HGP_PPL_CMU_URL", f"https://127.0.0.1:{server.server_address[1]}/subjects")
        monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
        monkeypatch.setenv("HGP_PPL_DATA_DIR", "")
        monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "1")
        assert load_skeleton("99").path == str(tmp_path / "cache" / "99" / "99.asf")
        message, took = _fails(lambda: load_skeleton("96"), "within 1 s")
        assert message.startswith("download of https://") and took < 3.5, took
        _fails(lambda: load_skeleton("92"), "refused a redirect")
        assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == ["99"]
    finally:
        stop.set()
        server.shutdown()
        server.server_close()
        thread.join(5)
