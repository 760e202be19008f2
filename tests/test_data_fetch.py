"""Datasets by name (issue 15): fetch from a local HTTP server, cache hit, resume, corruption,
unlicensed datasets refused, hashes recorded for files the registry has none for."""

from __future__ import annotations

import hashlib
import http.server
import json
import threading
from functools import partial
from pathlib import Path

import pytest

pytest.importorskip("pooch")

from conftest import require_data

from uwbml.cli import main  # noqa: E402
from uwbml.datasets import fetch as F  # noqa: E402
from uwbml.datasets.catalogue import CATALOGUE, DatasetInfo  # noqa: E402
from uwbml.paths import data_root  # noqa: E402


class _RangeHandler(http.server.SimpleHTTPRequestHandler):
    """Static files with HTTP range requests (which http.server lacks), counting every GET."""

    def log_message(self, *a):  # quiet
        pass

    def do_GET(self):
        self.server.requests.append((self.path, self.headers.get("Range")))
        path = Path(self.translate_path(self.path))
        if not path.is_file():
            self.send_error(404)
            return
        data = path.read_bytes()
        rng = self.headers.get("Range")
        if rng and rng.startswith("bytes="):
            start = int(rng[6:].split("-")[0])
            if start >= len(data):
                self.send_response(416)
                self.end_headers()
                return
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            data = data[start:]
        else:
            self.send_response(200)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "served"
    root.mkdir()
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), partial(_RangeHandler, directory=str(root)))
    httpd.requests = []
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    yield root, f"http://127.0.0.1:{httpd.server_address[1]}/", httpd.requests
    httpd.shutdown()


@pytest.fixture
def toy(server, monkeypatch):
    """A dataset 'toy' of three files on the local server, two with registered hashes."""
    root, url, requests = server
    files = {"a/one.csv": b"x,y\n" + b"1,2\n" * 5000, "two.bin": bytes(range(256)) * 400, "new.txt": b"hello\n"}
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(data)
    reg = {"toy": {"files": {rel: {"sha256": hashlib.sha256(d).hexdigest() if rel != "new.txt" else None,
                                   "size": len(d)} for rel, d in files.items()}},
           "toy_nolicence": {"files": {}}}
    reg["toy"]["files"]["missing.txt"] = {"sha256": None, "size": None}  # listed, not at the source
    # in the record we copied, not in the repository: never requested
    reg["toy"]["files"]["old.csv"] = {"sha256": "ab" * 32, "size": 3, "not_in_repository": True}
    monkeypatch.setattr(F, "registry", lambda: reg)
    info = dict(title="t", holds="h", licence_source="s", citation="c", base_url=url, importer=None, homepage="hp")
    monkeypatch.setitem(CATALOGUE, "toy", DatasetInfo(name="toy", licence="CC-BY-4.0", **info))
    monkeypatch.setitem(CATALOGUE, "toy_nolicence", DatasetInfo(name="toy_nolicence", licence=None, **info))
    return root, files, requests


def test_fetch_then_cache_hit_then_recorded_hash(toy, tmp_path, capsys):
    root, files, requests = toy
    rep = F.fetch("toy", tmp_path / "cache", progress=False)
    got = tmp_path / "cache" / "toy"
    for rel, data in files.items():
        assert (got / rel).read_bytes() == data
    assert sorted(rep.downloaded) == sorted(files) and sorted(rep.not_at_source) == ["missing.txt", "old.csv"]
    assert not any(path == "/old.csv" for path, _ in requests)
    # the file without a registered hash: its hash recorded and said
    h = hashlib.sha256(files["new.txt"]).hexdigest()
    assert rep.recorded == {"new.txt": h}
    assert json.loads((got / F.RECORDED).read_text()) == {"new.txt": h}
    assert "recorded sha256" in capsys.readouterr().err
    n = len(requests)
    rep2 = F.fetch("toy", tmp_path / "cache", progress=False)
    assert sorted(rep2.cached) == sorted(files) and rep2.downloaded == []
    assert len(requests) == n + 1  # only the file the source does not have is asked for again
    # the recorded hash now guards new.txt: a changed copy on disk is fetched again and checked
    (got / "new.txt").write_bytes(b"tampered\n")
    rep3 = F.fetch("toy", tmp_path / "cache", progress=False)
    assert rep3.downloaded == ["new.txt"] and (got / "new.txt").read_bytes() == files["new.txt"]


def test_an_interrupted_download_resumes_with_a_range_request(toy, tmp_path):
    root, files, requests = toy
    target = tmp_path / "cache" / "toy"
    url = CATALOGUE["toy"].base_url + "two.bin"
    part = target / F.PARTIAL / (hashlib.sha1(url.encode()).hexdigest() + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(files["two.bin"][:40000])  # what an interrupted run left
    rep = F.fetch("toy", tmp_path / "cache", files="two.bin", progress=False)
    assert (target / "two.bin").read_bytes() == files["two.bin"]
    assert rep.resumed == {url: 40000}
    assert ("/two.bin", "bytes=40000-") in requests
    assert not part.exists()


def test_a_corrupted_file_is_refused_and_not_kept(toy, tmp_path):
    root, files, _ = toy
    (root / "a" / "one.csv").write_bytes(files["a/one.csv"].replace(b"1,2", b"1,3", 1))  # one byte flipped
    with pytest.raises(F.FetchError, match=r"toy/a/one.csv: checksum mismatch"):
        F.fetch("toy", tmp_path / "cache", files="a/*", progress=False)
    assert not (tmp_path / "cache" / "toy" / "a" / "one.csv").exists()


def test_unlicensed_and_unknown_datasets_are_refused(toy, tmp_path):
    with pytest.raises(F.FetchError, match="states no licence"):
        F.fetch("toy_nolicence", tmp_path, progress=False)
    with pytest.raises(F.FetchError, match="unknown dataset 'nope'"):
        F.fetch("nope", tmp_path, progress=False)
    with pytest.raises(F.FetchError, match="no registered file matches"):
        F.fetch("toy", tmp_path, files="*.h5", progress=False)
    # the real IDLab set states no licence: never fetched
    assert CATALOGUE["ghent_idlab"].licence is None


def test_cli_data_list_and_fetch(toy, tmp_path, capsys):
    assert main(["data", "list", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["toy"]["files"] == 5 and rows["toy"]["files_with_hash"] == 3
    assert rows["ghent_idlab"]["licence"].startswith("none stated")
    assert main(["data", "fetch", "toy", "--to", str(tmp_path), "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["downloaded"] == 3 and sorted(out["not_at_source"]) == ["missing.txt", "old.csv"]
    assert main(["data", "fetch", "toy_nolicence", "--to", str(tmp_path)]) == 2
    assert "states no licence" in capsys.readouterr().err


def test_the_fetched_folder_is_a_data_root(monkeypatch, tmp_path):
    monkeypatch.delenv("UWBML_DATA", raising=False)
    monkeypatch.setenv("UWBML_CACHE", str(tmp_path / "c"))
    monkeypatch.setattr("uwbml.paths.repo_root", lambda: tmp_path / "no" / "checkout")
    assert data_root(required=False) is None
    (tmp_path / "c").mkdir()
    assert data_root() == tmp_path / "c"
    monkeypatch.setenv("UWBML_DATA", str(tmp_path / "typo"))
    with pytest.raises(Exception, match=r"typo \(from \$UWBML_DATA\) does not exist"):
        data_root()


def test_registry_hashes_match_the_shared_copies(server, monkeypatch, tmp_path):
    """The packaged registry against the shared copies, served over HTTP and fetched."""
    require_data("kolakowski2018", "results", "pairs.csv", what="the shared copy of kolakowski2018")
    root, url, _ = server
    src = require_data("kolakowski2018")
    base = src.parent
    for rel in ("results/pairs.csv", "results/labels.csv", "results/anchors.csv", "results/tags.csv", "results/1.log"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes((src / rel).read_bytes())
    rep = F.fetch("kolakowski2018", tmp_path, files="results/*.csv", base_url=url, progress=False)
    assert sorted(rep.downloaded) == ["results/anchors.csv", "results/labels.csv", "results/pairs.csv", "results/tags.csv"]
    assert rep.recorded == {}  # every file we hold has its hash in the registry
    # resume a real log from an interrupted half, then a corrupted copy on the server is refused
    log = (src / "results" / "1.log").read_bytes()
    part = tmp_path / "kolakowski2018" / F.PARTIAL / (hashlib.sha1((url + "results/1.log").encode()).hexdigest() + ".part")
    part.parent.mkdir(parents=True, exist_ok=True)
    part.write_bytes(log[: len(log) // 2])
    rep = F.fetch("kolakowski2018", tmp_path, files="results/[17].log", base_url=url, progress=False)
    assert rep.downloaded == ["results/1.log"] and rep.resumed == {url + "results/1.log": len(log) // 2}
    assert (tmp_path / "kolakowski2018" / "results" / "1.log").read_bytes() == log
    assert rep.not_at_source == ["results/7.log"]  # listed by the publisher (pairs.csv), not in our copy
    rep = F.fetch("kolakowski2018", tmp_path, files="results/*.csv", base_url=url, progress=False)
    assert len(rep.cached) == 4 and rep.downloaded == []  # cache hit
    (root / "results" / "2.log").write_bytes(log)  # the server has the wrong file under 2.log
    with pytest.raises(F.FetchError, match="kolakowski2018/results/2.log: checksum mismatch"):
        F.fetch("kolakowski2018", tmp_path, files="results/2.log", base_url=url, progress=False)
    reg = F.registry()["hanyang2025"]["files"]
    some = sorted(reg)[0]
    assert hashlib.sha256((base / "hanyang2025" / some).read_bytes()).hexdigest() == reg[some]["sha256"]
