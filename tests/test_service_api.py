"""The job server's HTTP contract against a real `mrpca serve` process: API keys, limits
and bad input (always a JSON error with a reason and a 4xx status, never a 500), the
OGC discovery documents, and a bounded schemathesis run over the OpenAPI schema."""

from __future__ import annotations

import shutil
import zlib

import laspy
import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.params import PARAMETERS
from test_service_serve import Server, execute, upload, wait_job

KEY_A, KEY_B = "key-of-alice", "key-of-bob"
LIMIT = 64 * 1024
SMALL = dict(k=10, iterations=1)


def nan_ply(path, n=60, bad=17):
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(n, 3))
    pts[bad, 1] = np.nan
    rows = "\n".join(" ".join(repr(float(v)) for v in p) for p in pts)
    path.write_text(f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty double x\n"
                    f"property double y\nproperty double z\nend_header\n{rows}\n")
    return path


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    base = tmp_path_factory.mktemp("api")
    root = base / "root"
    (root / "sub").mkdir(parents=True)
    shutil.copy(shared_file("las/simple.laz"), root / "sub" / "simple.laz")
    nan_ply(root / "nan.ply")
    (root / "notes.docx").write_bytes(b"PK\x03\x04 not a cloud")
    outside = base / "outside"
    outside.mkdir()
    shutil.copy(shared_file("las/simple.laz"), outside / "secret.laz")
    (root / "escape.laz").symlink_to(outside / "secret.laz")
    (root / "escape-dir").symlink_to(outside, target_is_directory=True)
    return root


@pytest.fixture(scope="module")
def server(root):
    srv = Server(root.parent / "data", "--workers", "1", "--data-root", str(root),
                 "--max-upload-bytes", str(LIMIT), env={"MRPCA_API_KEYS": f"{KEY_A},{KEY_B}"},
                 key=KEY_A)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def alice(server):
    with server.http(KEY_A) as h:
        yield h


@pytest.fixture(scope="module")
def bob(server):
    with server.http(KEY_B) as h:
        yield h


@pytest.fixture(scope="module")
def alices_job(alice):
    up = upload(alice, shared_file("las/simple.laz"))
    assert up.status_code == 201, up.text
    r = execute(alice, up.json()["href"], **SMALL)
    assert r.status_code == 201, r.text
    job = wait_job(alice, r.json()["jobID"])
    assert job["status"] == "successful", job
    return {"id": job["jobID"], "upload": up.json()}


def problem(r, status: int, *words: str) -> str:
    """``r`` is the one error shape with ``status``; its detail holds every word."""
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/json"), r.headers
    doc = r.json()
    assert set(doc) == {"type", "title", "status", "detail"} and doc["status"] == status, doc
    for w in words:
        assert w in doc["detail"], doc
    return doc["detail"]


def job_routes(job_id: str, upload_id: str) -> list[tuple[str, str, dict]]:
    return [("GET", "/jobs", {}), ("GET", f"/jobs/{job_id}", {}),
            ("GET", f"/jobs/{job_id}/results", {}), ("GET", f"/jobs/{job_id}/results/cloud", {}),
            ("GET", f"/jobs/{job_id}/results/report", {}), ("DELETE", f"/jobs/{job_id}", {}),
            ("POST", "/processes/mrpca/execution",
             {"json": {"inputs": {"cloud": {"href": f"/uploads/{upload_id}"}}}}),
            ("POST", "/uploads", {"params": {"filename": "a.laz"}, "content": b"x"}),
            ("GET", f"/uploads/{upload_id}", {}), ("DELETE", f"/uploads/{upload_id}", {})]


# -- auth --------------------------------------------------------------------------------

@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer not-a-key"},
                                     {"X-API-Key": "not-a-key"}, {"Authorization": "Basic eA=="}],
                         ids=["no-key", "wrong-bearer", "wrong-x-api-key", "basic"])
def test_no_key_or_a_wrong_key_is_401_on_every_job_route(server, alices_job, headers):
    import httpx

    with httpx.Client(base_url=server.url, headers=headers, timeout=30) as h:
        for method, path, kw in job_routes(alices_job["id"], alices_job["upload"]["id"]):
            r = h.request(method, path, **kw)
            problem(r, 401, "API key")
            assert r.headers.get("www-authenticate") == "Bearer", (method, path)
    with server.http(KEY_A) as a:  # nothing was dismissed or deleted by those calls
        assert a.get(f"/jobs/{alices_job['id']}").json()["status"] == "successful"


@pytest.mark.parametrize("value", [KEY_A, f"Token {KEY_A}"], ids=["bare-key", "token"])
def test_an_authorization_header_without_the_bearer_scheme_says_so(server, value):
    import httpx

    with httpx.Client(base_url=server.url, headers={"Authorization": value}) as h:
        detail = problem(h.get("/jobs"), 401, "needs the Bearer scheme",
                         "'Authorization: Bearer <key>'")
    assert "is required" not in detail and KEY_A not in detail, detail


def test_either_header_carries_the_key(server, alices_job):
    import httpx

    with httpx.Client(base_url=server.url, headers={"X-API-Key": KEY_A}) as h:
        assert h.get(f"/jobs/{alices_job['id']}").status_code == 200


def test_other_owners_job_is_a_404_on_every_job_route(alice, bob, alices_job):
    job_id = alices_job["id"]
    missing = "0" * 32
    for path in (f"/jobs/{job_id}", f"/jobs/{job_id}/results", f"/jobs/{job_id}/results/cloud",
                 f"/jobs/{job_id}/results/report"):
        theirs = problem(bob.get(path), 404, "no job")
        nobody = problem(bob.get(path.replace(job_id, missing)), 404, "no job")
        assert theirs.replace(job_id, missing) == nobody, "a 404 must not tell that it exists"
    problem(bob.delete(f"/jobs/{job_id}"), 404, f"no job {job_id}")
    assert job_id not in [j["jobID"] for j in bob.get("/jobs").json()["jobs"]]
    up = alices_job["upload"]
    problem(bob.get(f"/uploads/{up['id']}"), 404, "no upload")
    problem(execute(bob, up["href"], **SMALL), 404, "no upload")
    problem(bob.delete(f"/uploads/{up['id']}"), 404, "no upload")
    long = "x" * 5_000  # an error repeats the start of an ID, not all of it
    assert problem(bob.get(f"/jobs/{long}"), 404) == f"no job {'x' * 80}... (5000 characters)"
    # Alice still has everything
    assert alice.get(f"/jobs/{job_id}").json()["status"] == "successful"
    assert job_id in [j["jobID"] for j in alice.get("/jobs").json()["jobs"]]
    assert alice.get(f"/jobs/{job_id}/results").status_code == 200


def test_store_keeps_a_hash_of_the_key_never_the_key(server, alices_job):
    raw = (server.data_dir / "jobs.sqlite").read_bytes()
    wal = server.data_dir / "jobs.sqlite-wal"
    raw += wal.read_bytes() if wal.exists() else b""
    assert KEY_A.encode() not in raw and KEY_B.encode() not in raw


# -- limits and bad input ------------------------------------------------------------------

def test_oversize_upload_is_413_and_leaves_nothing(server, alice):
    before = set((server.data_dir / "uploads").glob("*"))
    r = alice.post("/uploads", params={"filename": "big.laz"}, content=b"\0" * (LIMIT + 1))
    problem(r, 413, str(LIMIT))

    def chunks():  # no Content-Length: the limit is enforced while the body streams in
        for _ in range(LIMIT // 4096 + 2):
            yield b"\0" * 4096

    problem(alice.post("/uploads", params={"filename": "big.laz"}, content=chunks()), 413)
    assert set((server.data_dir / "uploads").glob("*")) == before


def test_unknown_format_is_415(alice):
    problem(alice.post("/uploads", params={"filename": "scan.e57"}, content=b"abc"), 415,
            "scan.e57", "unsupported file format")
    problem(execute(alice, "notes.docx", **SMALL), 415, "notes.docx", "unsupported")


def test_truncated_las_is_422_with_the_reason(alice, tmp_path):
    data = shared_file("las/simple.las").read_bytes()
    cut = tmp_path / "cut.las"
    cut.write_bytes(data[:len(data) // 3])
    problem(upload(alice, cut), 422, "cut.las", "truncated")


def test_nan_in_a_ply_is_422(alice, tmp_path, root):
    problem(upload(alice, nan_ply(tmp_path / "bad.ply")), 422, "bad.ply", "NaN",
            "index 17")
    problem(execute(alice, "nan.ply", **SMALL), 422, "nan.ply", "NaN")


@pytest.mark.parametrize("ext", ["csv", "txt", "xyz"])
def test_an_upload_names_the_text_format_it_was_sent_in(alice, tmp_path, ext):
    src = tmp_path / f"scan.{ext}"
    sep = "," if ext == "csv" else " "
    src.write_text("\n".join(sep.join(map(str, (i % 7, i // 7, (i * 37) % 11 / 100)))
                              for i in range(60)) + "\n")
    up = upload(alice, src)
    assert up.status_code == 201, up.text
    assert up.json()["format"] == ext and up.json()["points"] == 60


def test_a_bare_string_for_the_cloud_is_422_not_a_path(alice):
    r = alice.post("/processes/mrpca/execution", json={"inputs": {"cloud": "sub/simple.laz"}})
    assert r.status_code == 422, r.text


def test_k_larger_than_the_cloud_is_422(alice):
    up = upload(alice, shared_file("las/simple.laz")).json()
    problem(execute(alice, up["href"], k=5000), 422, "1065 point(s)", "K=5000")


@pytest.mark.parametrize("inputs, words", [
    (dict(k=2), ["k (K)", "got 2", ">= 3"]),
    (dict(sigma_theta=0), ["sigma_theta", "> 0"]),
    (dict(tau="big"), ["tau", "'big'"]),
    (dict(iterations=1.5), ["iterations", "1.5"]),
    # a run stops between outer iterations only: no request may hold a worker for good
    (dict(iterations=10**9), ["iterations", "<= 100", "1000000000"]),
    (dict(rpca_iters=10**9), ["rpca_iters", "<= 1000"]),
    (dict(lambda0={"value": -1}), ["lambda0", "-1"]),
    (dict(flavour=3), ["unknown input(s) flavour"]),
    (dict(format="e57"), ["format must be one of"]),
    (dict(format="off", outlier_score=True), ["OFF has no place for the outlier score"]),
    (dict(orient="viewpoint"), ["needs viewpoint"]),
    (dict(normals="yes"), ["normals must be true or false"]),
    (dict(preset="magic"), ["preset must be one of"]),
    # the value as the caller's JSON spells it (found by a user test: "got True")
    (dict(k=True), ["k (K) must be", "got true"]),
    (dict(orient=False), ["orient must be one of", "got false"]),
    (dict(orient="viewpoint", viewpoint=[True, None, 1]), ["got [true, null, 1]"]),
    (dict(classes=[2, 300]), ["classes", "0-255", "got 300"]),
    (dict(classes=[]), ["classes is empty"]),
    (dict(classes="2,6"), ["classes must be a list", "got '2,6'"]),
    (dict(classes=[True]), ["classes", "got true"]),
])
def test_invalid_parameters_are_422_naming_them(alice, inputs, words):
    problem(execute(alice, "sub/simple.laz", **inputs), 422, *words)


@pytest.mark.parametrize("href", ["../outside/secret.laz", "sub/../../outside/secret.laz",
                                  "escape.laz", "escape-dir/secret.laz", "/etc/hostname",
                                  "file:///etc/hostname"])
def test_path_outside_the_data_root_is_403(alice, href):
    problem(execute(alice, href, **SMALL), 403, "outside the server's data root")


@pytest.mark.parametrize("href", [".", "sub/..", "./"])
def test_the_data_root_itself_is_named_a_folder_not_outside_it(alice, root, href):
    detail = problem(execute(alice, href, **SMALL), 422, "the data root itself, a folder",
                     "a file under it")
    assert "outside" not in detail and str(root) not in detail, detail


def test_orient_input_on_a_cloud_without_normals_is_422_before_a_job(alice, root):
    before = alice.get("/jobs").json()["numberMatched"]
    # a data-root file and an upload: both named as the caller named them
    detail = problem(execute(alice, "sub/simple.laz", orient="input", **SMALL), 422,
                     "orient 'input'", "simple.laz has none")
    assert str(root) not in detail, detail
    up = upload(alice, shared_file("las/simple.laz"), "scan-1.laz").json()
    detail = problem(execute(alice, up["href"], orient="Input", **SMALL), 422,
                     "scan-1.laz has none", "use orient 'up'")
    assert up["id"] not in detail and str(root.parent) not in detail, detail
    assert alice.get("/jobs").json()["numberMatched"] == before, "a job was accepted"
    # a cloud with normals of its own is accepted
    rng = np.random.default_rng(5)
    rows = "\n".join(f"{x:.6f} {y:.6f} 0 0 0 1" for x, y in rng.random((60, 2)))
    (root / "with-normals.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 60\n" + "".join(
            f"property double {n}\n" for n in ("x", "y", "z", "nx", "ny", "nz"))
        + f"end_header\n{rows}\n")
    r = execute(alice, "with-normals.ply", orient="input", **SMALL)
    assert r.status_code == 201, r.text
    wait_job(alice, r.json()["jobID"])


def test_a_job_denoises_the_classes_asked_and_writes_the_others_as_they_were(alice, root,
                                                                             tmp_path):
    before = alice.get("/jobs").json()["numberMatched"]
    rows = "\n".join(f"{x:.6f} {y:.6f} 0" for x, y in np.random.default_rng(6).random((60, 2)))
    (root / "plain.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 60\n" + "".join(
            f"property double {n}\n" for n in "xyz") + f"end_header\n{rows}\n")
    problem(execute(alice, "plain.ply", classes=[2], **SMALL), 422,
            "plain.ply has no 'classification' field")
    assert alice.get("/jobs").json()["numberMatched"] == before, "a job was accepted"
    r = execute(alice, "sub/simple.laz", classes=[2], **SMALL)
    assert r.status_code == 201, r.text
    job = wait_job(alice, r.json()["jobID"])
    assert job["status"] == "successful", job
    report = alice.get(f"/jobs/{job['jobID']}/results/report").json()
    src = laspy.read(shared_file("las/simple.laz"))
    ground = np.asarray(src.classification) == 2
    assert report["classes"] == [2] and report["count"] == ground.sum() < report["total"]
    out = tmp_path / "out.laz"
    out.write_bytes(alice.get(f"/jobs/{job['jobID']}/results").content)
    got = laspy.read(out)
    for dim in ("X", "Y", "Z"):
        assert np.array_equal(got[dim][~ground], src[dim][~ground]), f"{dim} of the rest"
    assert (np.asarray(got.Z)[ground] != np.asarray(src.Z)[ground]).any()
    r = execute(alice, "sub/simple.laz", classes=[9], **SMALL)
    job = wait_job(alice, r.json()["jobID"])
    assert job["status"] == "failed" and "no point has classification 9" in job["message"]


def test_a_path_under_the_data_root_runs(alice):
    r = execute(alice, "sub/simple.laz", **SMALL)
    assert r.status_code == 201, r.text
    assert wait_job(alice, r.json()["jobID"])["status"] == "successful"
    # an older client's "mode": "async" is the one way jobs run anyway
    r = alice.post("/processes/mrpca/execution", json={
        "inputs": {"cloud": {"href": "sub/simple.laz"}, **SMALL}, "mode": "async"})
    assert r.status_code == 201, r.text
    assert wait_job(alice, r.json()["jobID"])["status"] == "successful"


def test_mrpca_submit_on_server_needs_no_local_file(server, alice, tmp_path, monkeypatch,
                                                     capsys):
    from mrpca.service.cli import main
    from mrpca.service.client import Client

    sent, submit = [], Client.submit

    def recording(self, source, **inputs):
        sent.append(inputs)
        return submit(self, source, **inputs)

    monkeypatch.setattr(Client, "submit", recording)
    monkeypatch.chdir(tmp_path)  # sub/simple.laz is under the server's root, not here
    assert main(["submit", "sub/simple.laz", "--on-server", "--server", server.url,
                 "--api-key", KEY_A, "--k", "10", "--iterations", "1"]) == 0
    job_id = capsys.readouterr().out.strip()
    assert wait_job(alice, job_id)["status"] == "successful"
    # what was given only: the server's defaults for the rest (and a server of another
    # version is not sent a parameter it may not know)
    assert sent == [dict(on_server=True, k=10, iterations=1)]


def test_other_addresses_are_never_fetched(alice):
    problem(execute(alice, "http://192.0.2.1/x.laz", **SMALL), 400, "fetches nothing")
    problem(execute(alice, "ftp://127.0.0.1/x.laz", **SMALL), 400, "unsupported scheme")


@pytest.mark.parametrize("kw, status, words", [
    (dict(content=b"{not json", headers={"Content-Type": "application/json"}), 400,
     ["not valid JSON"]),
    (dict(content=b'{"inputs": {}}', headers={"Content-Type": "text/plain"}), 415,
     ["must be JSON"]),
    (dict(json={"inputs": 5}), 422, ["inputs"]),
    (dict(json=[1, 2]), 422, []),
    (dict(json={"inputs": {"cloud": {"href": 7}}}), 422, ["inputs.cloud.href"]),
    (dict(json={"inputs": {"cloud": {"href": "sub/simple.laz"}}, "response": "fax"}), 422,
     ["response"]),
    (dict(json={"inputs": {"cloud": {"href": "sub/simple.laz"}}, "outputs": {"x": {}}}), 422,
     ["unknown output"]),
    (dict(json={"inputs": {"cloud": {"href": "sub/simple.laz"}}, "outputs": {"cloud": 5}}),
     422, ["outputs.cloud must be an object"]),
    # a misspelt field is refused, not ignored (the job would run with the default)
    (dict(json={"inputs": {"cloud": {"href": "sub/simple.laz"}}, "respnse": "document"}),
     422, ["respnse"]),
    (dict(content=b"", headers={"Content-Type": "application/json"}), 400,
     ["the body is empty"]),
    (dict(json={"inputs": {"cloud": {"href": "sub/simple.laz"}}, "mode": "sync"}), 422,
     ["always asynchronous"]),
    (dict(json={"inputs": {"cloud": {"href": "sub/simple.laz"}},
                "subscriber": {"successUri": "http://127.0.0.1:9/done"}}), 422,
     ["subscriber callbacks are not offered"]),
])
def test_malformed_execution_requests_are_4xx_json(alice, kw, status, words):
    problem(alice.post("/processes/mrpca/execution", **kw), status, *words)


def test_the_client_escapes_ids_and_checks_where_it_writes(server, alice, alices_job,
                                                           tmp_path):
    from mrpca.core.errors import InvalidParameters, MRPCAError
    from mrpca.service.client import Client, Job
    from mrpca.service.errors import NotFound
    up = upload(alice, shared_file("las/simple.laz")).json()
    with Client(server.url, api_key=KEY_A) as c:
        # an ID is one path segment: none reaches another route (this one would have
        # deleted the upload)
        for bad in ("", ".", "..", f"../uploads/{up['id']}", "?", "#x",
                    "x/../../processes/mrpca"):
            with pytest.raises(NotFound):
                Job(c, bad).dismiss()
        assert alice.get(f"/uploads/{up['id']}").status_code == 200
        job = c.job(alices_job["id"])
        with pytest.raises(InvalidParameters, match="the job wrote a laz cloud"):
            job.download(tmp_path / "out.xyz")
        with pytest.raises(MRPCAError, match="cannot write") as cut:
            job.download(tmp_path / "no-such-folder" / "out.laz")
        assert cut.value.exit_code == 1, cut.value  # as a writer's "cannot write"
        assert list(tmp_path.iterdir()) == []
        assert job.download(tmp_path / "out.laz").stat().st_size > 0


def test_an_upload_cut_off_mid_file_leaves_nothing_and_no_traceback(server, alice):
    import socket
    import time
    body = shared_file("las/simple.laz").read_bytes()
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall((f"POST /uploads?filename=cut.laz HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      f"Authorization: Bearer {KEY_A}\r\n"
                      f"Content-Type: application/octet-stream\r\n"
                      f"Content-Length: {len(body)}\r\n\r\n").encode()
                     + body[:len(body) // 3])
        time.sleep(0.5)
    deadline = time.monotonic() + 10
    while "disconnected" not in server.log() and time.monotonic() < deadline:
        time.sleep(0.1)
    log = server.log()
    assert "upload cut.laz: the client disconnected after" in log, log
    assert "Traceback" not in log, log
    assert not [p for p in (server.data_dir / "uploads").rglob("cut.laz")]


def test_malformed_uploads_and_routes_are_4xx_json(alice):
    problem(alice.post("/uploads", content=b"x"), 400, "filename")
    problem(alice.post("/uploads", params={"filename": "a.laz"}, content=b"--x--",
                       headers={"Content-Type": "multipart/form-data; boundary=x"}), 415,
            "the file itself")
    problem(alice.post("/uploads", params={"filename": "empty.laz"}, content=b""), 422,
            "empty.laz")
    problem(alice.get("/no/such/route"), 404, "/no/such/route")
    problem(alice.put("/jobs"), 405, "PUT")
    problem(alice.get("/processes/other"), 404, "no process other")
    problem(alice.post("/processes/other/execution", json={"inputs": {
        "cloud": {"href": "sub/simple.laz"}}}), 404, "no process")
    problem(alice.get("/jobs", params={"status": "sleeping"}), 422, "status")
    problem(alice.get("/jobs", params={"limit": 0}), 422, "limit")


def test_a_job_that_fails_says_why_and_has_no_results(alice, root):
    (root / "flat.xyz").write_text("1 2 3\n" * 200)  # readable, but nothing to fit
    r = execute(alice, "flat.xyz", **SMALL)
    assert r.status_code == 201, r.text
    job_id = r.json()["jobID"]
    done = wait_job(alice, job_id)
    assert done["status"] == "failed" and "all points are identical" in done["message"], done
    for path in ("results", "results/cloud", "results/report"):
        problem(alice.get(f"/jobs/{job_id}/{path}"), 409, "failed", "identical")
    assert not (root.parent / "data" / "jobs" / job_id / "work").exists(), "work files kept"
    assert not (root.parent / "data" / "jobs" / job_id).exists(), "an empty job folder kept"
    # dismissed afterwards, it keeps its reason and its finishing time
    gone = alice.delete(f"/jobs/{job_id}").json()
    assert gone["status"] == "dismissed", gone
    reason = done["message"].removeprefix("failed: ")
    assert gone["message"] == f"dismissed; it had failed: {reason}", gone
    assert gone["finished"] == done["finished"], (gone, done)


def test_a_data_root_file_of_any_name_can_be_downloaded_in_its_format(server, alice, root,
                                                                      tmp_path):
    from mrpca.core.errors import InvalidParameters
    from mrpca.service.client import Client

    odd = 'sub/雪 "a".laz'  # not Latin-1, and a quote that would end a quoted filename
    shutil.copy(shared_file("las/simple.laz"), root / odd)
    r = execute(alice, odd, **SMALL)
    assert r.status_code == 201, r.text
    job_id = r.json()["jobID"]
    assert wait_job(alice, job_id)["status"] == "successful"
    got = alice.get(f"/jobs/{job_id}/results/cloud")
    assert got.status_code == 200, got.text
    assert got.headers["content-disposition"] == (
        "attachment; filename=\"___a_-denoised.laz\"; "
        "filename*=UTF-8''%E9%9B%AA%20%22a%22-denoised.laz")
    with Client(server.url, api_key=KEY_A) as c:
        with pytest.raises(InvalidParameters, match="the job wrote a laz cloud"):
            c.job(job_id).download(tmp_path / "wrong.ply")
        assert not (tmp_path / "wrong.ply").exists()
        c.job(job_id).download(tmp_path / "right.laz")
    assert (tmp_path / "right.laz").read_bytes() == got.content


def test_each_caller_lists_their_own_uploads_newest_first(server, alice, bob, tmp_path):
    from mrpca.service.client import Client

    a = upload(alice, shared_file("las/simple.laz"), "first.laz").json()
    b = upload(alice, shared_file("las/simple.laz"), "second.laz").json()
    listed = alice.get("/uploads")
    assert listed.status_code == 200, listed.text
    ids = [u["id"] for u in listed.json()["uploads"]]
    assert ids.index(b["id"]) < ids.index(a["id"])
    assert listed.json()["uploads"][ids.index(a["id"])] == alice.get(a["href"]).json()
    assert not {a["id"], b["id"]} & {u["id"] for u in bob.get("/uploads").json()["uploads"]}
    with Client(server.url, api_key=KEY_A) as c:
        assert [u.id for u in c.uploads()] == ids
        c.delete_upload(a["id"])
        assert a["id"] not in [u.id for u in c.uploads()]
    assert alice.delete(b["href"]).status_code == 204


def test_submit_on_server_refuses_an_output_that_is_its_input_here(server, root, capsys):
    from mrpca.service.cli import main

    src = root / "sub" / "simple.laz"
    before = src.read_bytes()
    assert main(["submit", str(src), "--on-server", "--server", server.url, "--api-key",
                 KEY_A, "-o", str(src), "--k", "10"]) == 2
    assert "is the server's input (the same file here)" in capsys.readouterr().err
    assert src.read_bytes() == before


# -- IDs, links and inputs -----------------------------------------------------------------

def test_an_escaped_slash_in_a_job_id_reaches_no_other_route(server, alice, alices_job,
                                                              capsys):
    from mrpca.service.cli import main

    job_id, up = alices_job["id"], alices_job["upload"]["id"]
    for tail in ("%2Fresults%2Freport", "%2Fresults", "%2fresults%2Fcloud", "%2F"):
        for method in ("GET", "DELETE"):
            r = alice.request(method, f"/jobs/{job_id}{tail}")
            assert problem(r, 404, "no job").startswith(f"no job {job_id}/"), tail
            assert r.json()["type"].endswith("no-such-job")
    problem(alice.delete(f"/uploads/{up}%2F"), 404, "no upload")
    problem(alice.get("/processes/mrpca%2Fexecution"), 404, "no process")
    problem(alice.get("/no%2Fsuch"), 404, "no route /no/such")
    assert alice.get(f"/jobs/{job_id}").json()["status"] == "successful", "dismissed!"
    # the commands refuse such an ID before anything is sent
    remote = ["--server", server.url, "--api-key", KEY_A]
    for cmd, tail in (("status", "/results/report"), ("status", "/results"),
                      ("dismiss", "/results")):
        assert main([cmd, job_id + tail, *remote]) == 9
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"mrpca: error: no job {job_id}{tail}:")
        assert "unexpected" not in err[0], err
    assert alice.get(f"/jobs/{job_id}").json()["status"] == "successful"


def test_job_list_links_keep_every_query_parameter(alice, alices_job):
    from urllib.parse import parse_qs, urlsplit

    for _ in range(2):  # at least three successful jobs
        r = execute(alice, "sub/simple.laz", **SMALL)
        assert wait_job(alice, r.json()["jobID"])["status"] == "successful"
    query = "status=successful&status=failed&limit=1&offset=1"
    doc = alice.get(f"/jobs?{query}").json()
    links = {link["rel"]: link["href"] for link in doc["links"]}
    assert links["self"].endswith(f"/jobs?{query}"), links
    for rel, offset in (("next", "2"), ("prev", "0")):
        q = parse_qs(urlsplit(links[rel]).query)
        assert q == {"status": ["successful", "failed"], "limit": ["1"],
                     "offset": [offset]}, (rel, links[rel])
    after = alice.get(links["next"]).json()
    assert after["numberMatched"] == doc["numberMatched"]
    assert after["jobs"][0]["status"] in ("successful", "failed")
    # past the end, prev is the last page of the same paging that has jobs
    total = alice.get("/jobs").json()["numberMatched"]
    for limit, offset in ((1, 1000), (2, total + 7), (1000, total)):
        past = alice.get("/jobs", params={"limit": limit, "offset": offset}).json()
        assert past["jobs"] == [] and past["numberMatched"] == total, past
        prev = {link["rel"]: link["href"] for link in past["links"]}["prev"]
        at = int(parse_qs(urlsplit(prev).query)["offset"][0])
        # the last page of its paging (offsets a limit apart), or the first
        aligned = (offset - at) % limit == 0 or at == 0
        assert at < total and aligned and at + limit >= total, (limit, offset, at)
        assert alice.get(prev).json()["jobs"], prev
    # the pages through the client and the command line
    from mrpca.service.client import Client

    with Client(alice.base_url.__str__(), api_key=KEY_A) as c:
        page = c.jobs(status=("successful", "failed"), limit=1, offset=1)
        assert len(page) == 1 and page.total == doc["numberMatched"] and page.more
        assert page[0].id == doc["jobs"][0]["jobID"]


def test_mrpca_jobs_pages_with_offset_and_says_when_there_are_more(server, alices_job,
                                                                   capsys):
    from mrpca.service.cli import main

    remote = ["--server", server.url, "--api-key", KEY_A]
    with server.http(KEY_A) as h:
        execute(h, "sub/simple.laz", **SMALL)  # two jobs at least, with Alice's

    def ids() -> list[str]:
        return [line.split()[0] for line in capsys.readouterr().out.strip().splitlines()]

    assert main(["jobs", *remote]) == 0
    every = ids()
    assert len(every) >= 2
    assert main(["jobs", "--limit", "1", "--offset", "1", *remote]) == 0
    err = capsys.readouterr().err
    assert main(["jobs", "--limit", "1", "--offset", "1", *remote]) == 0
    assert ids() == [every[1]]
    assert err.strip() == (f"mrpca: 2-2 of {len(every)} jobs shown; the next ones: "
                           f"--offset 2"), err
    assert main(["jobs", "--offset", str(len(every) - 1), *remote]) == 0
    out, err = capsys.readouterr()
    assert [line.split()[0] for line in out.strip().splitlines()] == [every[-1]]
    assert err == ""


def test_the_commands_name_their_key_options(server, capsys, monkeypatch):
    from mrpca.service.cli import main

    monkeypatch.delenv("MRPCA_API_KEY", raising=False)
    assert main(["jobs", "--server", server.url]) == 8
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--api-key" in err[0] and "MRPCA_API_KEY" in err[0], err
    assert "Authorization" not in err[0], err
    monkeypatch.setenv("MRPCA_API_KEY", "not-a-key")
    assert main(["jobs", "--server", server.url]) == 8
    err = capsys.readouterr().err.strip()
    assert "does not accept the API key of MRPCA_API_KEY" in err, err


def test_unknown_inputs_are_refused_and_the_schema_says_so(server, alice):
    schema = alice.get("/openapi.json").json()["components"]["schemas"]["ExecuteInputs"]
    assert schema["additionalProperties"] is False
    problem(execute(alice, "sub/simple.laz", colour="red"), 422, "unknown input(s) colour")


def test_choices_and_auto_are_case_insensitive(alice):
    r = execute(alice, "sub/simple.laz", k="AUTO", iterations="Auto", solver="IRLS",
                init="PCA", format="LAZ", orient="UP", preset="Paper")
    assert r.status_code == 201, r.text
    assert alice.delete(f"/jobs/{r.json()['jobID']}").status_code == 200
    problem(execute(alice, "sub/simple.laz", solver="IRLZ"), 422, "solver", "'IRLZ'")


@pytest.mark.parametrize("value, words", [(1e30, ["1e+30", "not an exact integer"]),
                                          (10.5, ["10.5", "not a whole number"]),
                                          (-1e300, ["not an exact integer"])])
def test_an_integer_parameter_takes_whole_numbers_only(alice, value, words):
    problem(execute(alice, "sub/simple.laz", k=value), 422, "k (K)", *words)


def test_an_integral_float_is_taken_as_an_integer(alice):
    r = execute(alice, "sub/simple.laz", k=10.0, iterations=1.0)
    assert r.status_code == 201, r.text
    alice.delete(f"/jobs/{r.json()['jobID']}")


def test_an_upload_of_another_formats_media_type_is_415(alice, tmp_path):
    body = shared_file("las/simple.laz").read_bytes()
    for ctype in ("text/plain", "application/x-ply", "application/vnd.las"):
        detail = problem(alice.post("/uploads", params={"filename": "s.laz"}, content=body,
                                    headers={"Content-Type": ctype}), 415, ctype)
        assert "application/vnd.laszip" in detail, detail
    r = alice.post("/uploads", params={"filename": "s.laz"}, content=body,
                   headers={"Content-Type": "application/vnd.laszip"})
    assert r.status_code == 201, r.text
    rows = "".join(f"{i} {i % 7} {i % 3}\n" for i in range(50)).encode()
    r = alice.post("/uploads", params={"filename": "p.xyz"}, content=rows,
                   headers={"Content-Type": "text/plain; charset=utf-8"})
    assert r.status_code == 201, r.text
    csv = b"x,y,z\n" + rows.replace(b" ", b",")
    for ctype in ("text/csv", "text/plain"):  # what clients send for a .csv
        r = alice.post("/uploads", params={"filename": "p.csv"}, content=csv,
                       headers={"Content-Type": ctype})
        assert r.status_code == 201, (ctype, r.text)


@pytest.mark.parametrize("name", [".xyz", "sub/.laz"])
def test_an_upload_named_by_its_extension_alone_names_what_was_given(alice, name):
    detail = problem(alice.post("/uploads", params={"filename": name}, content=b"0 0 0\n"),
                     415, "no extension")
    assert detail.startswith(f"{name}: unsupported file format"), detail


def test_a_long_name_keeps_its_extension(server, alice):
    body = "".join(f"{i} {i % 7} {i % 3}\n" for i in range(50)).encode()
    r = alice.post("/uploads", params={"filename": "n" * 300 + ".xyz"}, content=body)
    assert r.status_code == 201, r.text
    assert r.json()["format"] == "xyz" and r.json()["name"].endswith(".xyz")
    assert len(r.json()["name"]) <= 120


@pytest.mark.parametrize("href, status", [("a" * 3000 + ".laz", 422),
                                          ("ftp://" + "h" * 3000, 400),
                                          ("http://127.0.0.1/" + "p" * 3000, 400),
                                          ("../" * 1000 + "x.laz", 403)])
def test_a_long_href_is_cut_in_messages(alice, href, status):
    detail = problem(execute(alice, href, **SMALL), status)
    assert f"... ({len(href)} characters)" in detail and len(detail) < 400, detail


# -- discovery ------------------------------------------------------------------------------

def test_discovery_documents_follow_ogc_api_processes(server, alice):
    import httpx

    h = httpx.Client(base_url=server.url)  # discovery needs no key
    landing = h.get("/").json()
    rels = {link["rel"] for link in landing["links"]}
    assert {"self", "service-desc", "service-doc",
            "http://www.opengis.net/def/rel/ogc/1.0/conformance",
            "http://www.opengis.net/def/rel/ogc/1.0/processes"} <= rels
    conf = h.get("/conformance").json()["conformsTo"]
    assert "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/core" in conf
    assert "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/job-list" in conf
    assert [p["id"] for p in h.get("/processes").json()["processes"]] == ["mrpca"]
    desc = h.get("/processes/mrpca").json()
    assert "async-execute" in desc["jobControlOptions"]
    assert desc["inputs"]["cloud"]["minOccurs"] == 1
    for spec in PARAMETERS:
        doc = desc["inputs"][spec.name]
        assert doc["schema"]["default"] == spec.default
        assert doc["description"] == spec.help
        assert doc["symbol"] == (spec.symbol or None)
        schema = doc["schema"]["anyOf"][0] if spec.auto else doc["schema"]
        if spec.choices:
            assert schema["enum"] == list(spec.choices)
        else:
            assert schema["type"] == ("integer" if spec.type is int else "number")
            key = "exclusiveMinimum" if spec.exclusive_minimum else "minimum"
            assert schema.get(key) == spec.minimum
    assert set(desc["outputs"]) == {"cloud", "report"}
    # a link without a title leaves it out, as the job routes' links do
    for path in ("/", "/processes", "/processes/mrpca"):
        doc = h.get(path).json()
        links = doc["links"] + [link for p in doc.get("processes", ())
                                for link in p["links"]]
        assert links and all(None not in link.values() for link in links), (path, links)
    assert h.get("/docs").status_code == 200
    assert h.get("/openapi.json").json()["paths"]["/jobs/{jobID}"]
    assert h.get("/healthz").json() == {"status": "ok", "workers": 1}


# -- the schema, fuzzed ---------------------------------------------------------------------

schemathesis = pytest.importorskip("schemathesis", reason="needs schemathesis (the dev extra)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

FUZZ_CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
               response_headers_conformance, response_schema_conformance,
               negative_data_rejection]


FUZZ_EXAMPLES = 40  # per operation (about 17 of them): a few hundred requests


def test_fuzzed_requests_find_no_500_and_no_schema_violation(server, alice):
    # a job and an upload of its own, so that the IDs in paths also reach real ones
    up = upload(alice, shared_file("las/simple.laz")).json()
    job = execute(alice, up["href"], **SMALL).json()["jobID"]
    wait_job(alice, job)
    real = {"processID": "mrpca", "jobID": job, "uploadID": up["id"]}
    schema = schemathesis.openapi.from_url(server.url + "/openapi.json")
    ran = 0
    for result in schema.get_all_operations():
        op = result.ok()

        @given(case=op.as_strategy())
        @settings(max_examples=FUZZ_EXAMPLES, derandomize=True, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        def one(case):
            params = case.path_parameters or {}
            for name in params:  # every other example names a real resource
                if name in real and zlib.crc32(repr((case.body, case.query)).encode()) % 2:
                    params[name] = real[name]
            case.call_and_validate(headers=server.headers(KEY_A), checks=FUZZ_CHECKS,
                                   timeout=60)

        one()
        ran += 1
    assert ran >= 15, f"only {ran} operations in the schema"


def test_an_upload_keeps_the_letters_of_its_name_in_any_script():
    """Found by a user test: 'été.XYZ' was stored, named and downloaded as '_t_.XYZ'.
    Letters and digits of any script stay; the rest, and what a file system cannot
    hold (a path, 255 bytes), does not."""
    from mrpca.service.inputs import safe_name

    assert safe_name("été.XYZ") == "été.XYZ"
    assert safe_name("e\u0301te\u0301.xyz") == "été.xyz"  # one spelling (NFC)
    assert safe_name('../x/雪 "a".laz') == "雪__a_.laz"
    long = safe_name("é" * 300 + ".laz")
    assert long.endswith(".laz") and len(long.encode()) <= 240
    assert safe_name("..laz") == "cloud.laz"


@pytest.mark.parametrize("name, plain, star", [
    ("été.xyz", "_t_-denoised.xyz", "%C3%A9t%C3%A9-denoised.xyz"),
    ("雪.xyz", "_-denoised.xyz", "%E9%9B%AA-denoised.xyz")])
def test_an_upload_named_in_any_script_is_downloaded_under_its_name(alice, tmp_path, name,
                                                                     plain, star):
    # found by review: the name went into the Latin-1 header as it was (a 500 for 雪)
    rng = np.random.default_rng(0)
    np.savetxt(tmp_path / "c.xyz", np.c_[rng.random((60, 2)), 0.01 * rng.random(60)])
    href = upload(alice, tmp_path / "c.xyz", name=name).json()["href"]
    job_id = execute(alice, href, **SMALL).json()["jobID"]
    assert wait_job(alice, job_id)["status"] == "successful"
    got = alice.get(f"/jobs/{job_id}/results/cloud")
    assert got.status_code == 200, got.text
    assert got.headers["content-disposition"] == (
        f"attachment; filename=\"{plain}\"; filename*=UTF-8''{star}")
