"""Jobs through a real `mrpca serve` process on a real Dask cluster (scheduler and worker
processes): the result equals `mrpca denoise` run locally, through raw HTTP, the Python
client and `mrpca submit --wait`; progress reaches the job record while it runs; a
dismissed job stops its Dask tasks and loses its files; 20 concurrent clients all
finish."""

from __future__ import annotations

import json
import threading
import time

import laspy
import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import InvalidInput, InvalidParameters
from mrpca.service.cli import main
from mrpca.service.client import Client
from mrpca.service.errors import AuthError, JobDismissed, JobFailed, JobNotFound
from test_service_serve import DaskCluster, Server, execute, upload, wait_job

KEY = "jobs-test-key"
TILE_POINTS = 5000
SMALL = dict(k=10, iterations=2)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = DaskCluster(tmp_path_factory.mktemp("dask"), n=2)
    yield c
    c.close()


@pytest.fixture(scope="module")
def server(cluster, tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("jobs") / "data", "--scheduler", cluster.address,
                 "--jobs", "4", "--tile-points", str(TILE_POINTS),
                 env={"MRPCA_API_KEYS": KEY}, key=KEY)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def http(server):
    with server.http() as h:
        yield h


@pytest.fixture(scope="module")
def local_reference(tmp_path_factory):
    """`mrpca denoise` run locally on simple.laz with SMALL."""
    out = tmp_path_factory.mktemp("local") / "local.laz"
    assert main(["denoise", str(shared_file("las/simple.laz")), str(out), "--k", "10",
                 "--iterations", "2", "-q"]) == 0
    return out


def same_points(a, b) -> bool:
    """Both LAS/LAZ files hold the same point records, byte for byte."""
    la, lb = laspy.read(a), laspy.read(b)
    return (la.header.point_count == lb.header.point_count
            and la.points.array.tobytes() == lb.points.array.tobytes())


def test_uploaded_laz_denoised_by_the_server_equals_mrpca_denoise(server, http,
                                                                  local_reference, tmp_path):
    up = upload(http, shared_file("las/simple.laz"))
    assert up.status_code == 201, up.text
    assert up.json()["points"] == 1065 and up.json()["format"] == "laz"
    r = execute(http, up.json()["href"], **SMALL)
    assert r.status_code == 201, r.text
    job_id = r.json()["jobID"]
    assert r.headers["location"].endswith(f"/jobs/{job_id}")
    assert r.json()["status"] in ("accepted", "running")
    info = wait_job(http, job_id)
    assert info["status"] == "successful", info
    assert info["processID"] == "mrpca" and info["type"] == "process"
    assert info["progress"] == 100
    assert info["created"] <= info["started"] <= info["finished"] <= info["updated"]
    rels = {link["rel"]: link["href"] for link in info["links"]}
    assert rels["self"].endswith(f"/jobs/{job_id}")
    assert rels["http://www.opengis.net/def/rel/ogc/1.0/results"].endswith(
        f"/jobs/{job_id}/results")

    res = http.get(f"/jobs/{job_id}/results")
    assert res.status_code == 200
    assert res.headers["content-type"] == "application/vnd.laszip"
    assert 'filename="simple-denoised.laz"' in res.headers["content-disposition"]
    got = tmp_path / "server.laz"
    got.write_bytes(res.content)
    assert same_points(got, local_reference), "the server's result differs from mrpca denoise"

    report = http.get(f"/jobs/{job_id}/results/report").json()
    assert report["count"] == 1065 and len(report["stats"]) == 2
    assert report["params"]["k"] == 10
    listed = http.get("/jobs").json()
    assert job_id in [j["jobID"] for j in listed["jobs"]]


def test_output_format_and_document_response(http, tmp_path):
    up = upload(http, shared_file("las/simple.laz")).json()
    r = http.post("/processes/mrpca/execution", json={
        "inputs": {"cloud": {"href": up["href"]}, "k": 10, "iterations": 1, "normals": True,
                   "outlier_score": True},
        "outputs": {"cloud": {"format": {"mediaType": "application/x-ply"}}},
        "response": "document"})
    assert r.status_code == 201, r.text
    job_id = r.json()["jobID"]
    assert wait_job(http, job_id)["status"] == "successful"
    doc = http.get(f"/jobs/{job_id}/results").json()
    assert doc["cloud"]["type"] == "application/x-ply"
    assert doc["report"]["value"]["count"] == 1065
    cloud = http.get(doc["cloud"]["href"])
    assert cloud.status_code == 200 and cloud.content.startswith(b"ply\n")
    header = cloud.content[:cloud.content.index(b"end_header")].decode()
    assert "property double nx" in header or "property float nx" in header
    assert "mrpca_outlier" in header


def test_client_submit_wait_download_equals_mrpca_denoise(server, local_reference, tmp_path):
    with Client(server.url, api_key=KEY) as c:
        job = c.submit(shared_file("las/simple.laz"), **SMALL)
        st = job.wait(poll=0.1)
        assert st.status == "successful" and st.progress == 100 and st.done
        out = job.download(tmp_path / "client.laz")
        assert same_points(out, local_reference)
        assert job.report()["count"] == 1065
        assert job.id in [j.id for j in c.jobs()]
        assert c.job(job.id).last.status == "successful"
        assert c.process()["id"] == "mrpca"

        (tmp_path / "flat.xyz").write_text("1 2 3\n" * 100)
        bad = c.submit(tmp_path / "flat.xyz", k=10, iterations=1)
        with pytest.raises(JobFailed, match="failed: flat.xyz: all points are identical"):
            bad.wait(poll=0.1)              # the caller's name, not the job's input.xyz
        with pytest.raises(JobFailed):
            bad.download(tmp_path / "never.xyz")
        assert not (tmp_path / "never.xyz").exists()
        with pytest.raises(InvalidParameters, match="k \\(K\\) must be"):
            c.submit(shared_file("las/simple.laz"), k=1)
        with pytest.raises(JobNotFound):
            c.job("0" * 32)
        done = c.submit(shared_file("las/simple.laz"), k=10, iterations=1)
        done.wait(poll=0.1)
        assert done.dismiss().status == "dismissed"
        with pytest.raises(JobDismissed):
            done.download(tmp_path / "gone.laz")
        with pytest.raises(JobDismissed):
            done.wait()
    with Client(server.url, api_key="wrong") as c, pytest.raises(AuthError):
        c.jobs()


def test_mrpca_submit_wait_equals_mrpca_denoise_and_the_job_commands_work(
        server, local_reference, tmp_path, capsys):
    remote = ["--server", server.url, "--api-key", KEY]
    out = tmp_path / "cli.laz"
    src = str(shared_file("las/simple.laz"))
    assert main(["submit", src, *remote, "--wait", "-o", str(out), "--k", "10",
                 "--iterations", "2"]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("job ") and line.endswith(f"successful -> {out}"), line
    assert same_points(out, local_reference)
    job_id = line.split()[1]

    assert main(["submit", src, *remote, "--k", "10", "--iterations", "1"]) == 0
    queued = capsys.readouterr().out.strip()
    assert len(queued) == 32, queued  # without --wait: the job ID alone

    assert main(["jobs", *remote]) == 0
    listed = capsys.readouterr().out
    assert job_id in listed and queued in listed
    assert main(["jobs", *remote, "--json"]) == 0  # JSON Lines: one statusInfo a line
    docs = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert {job_id, queued} <= {d["jobID"] for d in docs}
    assert main(["status", job_id, *remote]) == 0
    assert "successful" in capsys.readouterr().out
    again = tmp_path / "again.laz"
    assert main(["result", job_id, str(again), *remote]) == 0
    capsys.readouterr()
    assert same_points(again, local_reference)
    assert main(["dismiss", job_id, *remote]) == 0
    assert "dismissed" in capsys.readouterr().out
    assert not (server.data_dir / "jobs" / job_id).exists(), "a dismissed job keeps files"
    assert main(["result", job_id, str(tmp_path / "x.laz"), *remote]) == JobDismissed.exit_code
    assert "was dismissed" in capsys.readouterr().err
    assert main(["status", "nope", "--server", server.url]) == AuthError.exit_code
    assert "API key is required" in capsys.readouterr().err
    assert main(["submit", src, *remote, "--k", "2"]) == InvalidParameters.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mrpca: error: k (K) must be 'auto' or an integer >= 3, got 2"]


def test_what_a_job_s_output_format_changes_reaches_the_user(server, http, tmp_path, capsys):
    """A conversion that changes something warns through the server as `mrpca denoise`
    warns locally: in `mrpca submit`'s stderr, the report and the status message, every
    job (not once per server), and `--json` prints the report's per-iteration figures."""
    rng = np.random.default_rng(3)
    xy = rng.random((400, 2))
    rows = np.c_[xy, 0.01 * rng.standard_normal(400), rng.random(400)]  # intensity 0..1
    src = tmp_path / "scan.txt"
    src.write_text("x y z intensity\n" + "\n".join(" ".join(f"{v:.6f}" for v in r)
                                                  for r in rows) + "\n")
    remote = ["--server", server.url, "--api-key", KEY]
    for name in ("first.las", "second.las"):
        assert main(["submit", str(src), *remote, "-o", str(tmp_path / name), "--k", "10",
                     "--iterations", "2", "--json"]) == 0
        out, err = capsys.readouterr()
        assert "mrpca: warning: " in err and "intensity" in err and "rounded" in err, err
        doc = json.loads(out)
        assert doc["status"] == "successful" and len(doc["report"]["stats"]) == 2
        assert len(doc["report"]["warnings"]) == 1 and "rounded" in doc["report"]["warnings"][0]
        assert doc["message"].startswith("finished with 1 warning: ")
        # in the caller's words: not the job folder's input.txt / result.las
        said = doc["report"]["warnings"][0] + doc["message"]
        assert "result.las" not in said and "input.txt" not in said, said
        assert "the result" in said or "scan.txt" in said, said
        assert set(laspy.read(tmp_path / name).intensity) <= {0, 1}
    # a job whose format changes nothing: no warning, and the message as before
    assert main(["submit", str(src), *remote, "--k", "10", "--iterations", "1", "--wait",
                 "--json"]) == 0
    out, err = capsys.readouterr()
    assert "warning" not in err and json.loads(out)["report"]["warnings"] == []
    assert json.loads(out)["message"] == "finished"
    # what the run warns of reaches the job as a format's warning does: a noise width
    # far above the measured one (found by a user test: accepted without a word)
    assert main(["submit", str(src), *remote, "--k", "10", "--iterations", "1", "--wait",
                 "--json", "--curvature-sigma", "0.2", "-o", str(tmp_path / "w.xyz")]) == 0
    out, err = capsys.readouterr()
    said = json.loads(out)["report"]["warnings"]
    assert len(said) == 1 and said[0].startswith("curvature_sigma 0.2 is ") and \
        "times the noise this cloud measures" in said[0], said
    assert f"mrpca: warning: {said[0]}" in err, err
    # --wait -q without -o: the job's ID alone, the one way to its result
    assert main(["submit", str(src), *remote, "--k", "10", "--iterations", "1", "--wait",
                 "-q"]) == 0
    job_id = capsys.readouterr().out.strip()
    assert job_id and " " not in job_id
    assert main(["status", job_id, *remote]) == 0 and "successful" in capsys.readouterr().out
    # without --wait, --json prints the submitted job's status
    assert main(["submit", str(src), *remote, "--k", "10", "--iterations", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] in ("accepted", "running")


def big_job(http, iterations: int) -> str:
    up = upload(http, shared_file("las/autzen_trim.laz"))
    assert up.status_code == 201, up.text
    r = execute(http, up.json()["href"], k=10, iterations=iterations)
    assert r.status_code == 201, r.text
    return r.json()["jobID"]


def test_progress_reaches_the_job_record_while_it_runs(http):
    job_id = big_job(http, iterations=3)  # 22 tiles x (3 iterations + the spreading moves)
    seen = []
    not_ready = None
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        info = http.get(f"/jobs/{job_id}").json()
        if info["status"] == "running":
            seen.append((info["progress"], info["message"]))
            if not_ready is None and 0 < info["progress"]:
                not_ready = http.get(f"/jobs/{job_id}/results")
        if info["status"] in ("successful", "failed"):
            break
        time.sleep(0.05)
    assert info["status"] == "successful", info
    middle = sorted({p for p, _ in seen if 0 < p < 100})
    assert len(middle) >= 3, f"progress seen while running: {seen}"
    assert [p for p, _ in seen] == sorted(p for p, _ in seen), "progress went backwards"
    assert any("tile-stages" in m and "iteration" in m for _, m in seen), seen
    assert not_ready is not None and not_ready.status_code == 404
    assert not_ready.json()["type"].endswith("result-not-ready")
    report = http.get(f"/jobs/{job_id}/results/report").json()
    assert report["tiles"] >= 4
    assert report["tile_stages_by_start"] == {"1": report["tiles"] * 3}


def test_dismissing_a_running_job_stops_its_tasks_and_removes_its_files(server, http,
                                                                        cluster):
    job_id = big_job(http, iterations=6)
    folder = server.data_dir / "jobs" / job_id
    deadline = time.monotonic() + 120
    while (info := http.get(f"/jobs/{job_id}").json())["progress"] < 10:
        assert info["status"] in ("accepted", "running"), info
        assert time.monotonic() < deadline, info
        time.sleep(0.1)
    assert info["status"] == "running" and any((folder / "work").iterdir())
    assert any(k.startswith("mrpca-") for k in cluster.tasks()), "no Dask tasks running"
    r = http.delete(f"/jobs/{job_id}")
    assert r.status_code == 200 and r.json()["status"] == "dismissed", r.text
    deadline = time.monotonic() + 60

    def busy() -> list[str]:
        return [k for k in cluster.tasks() + cluster.executing() if k.startswith("mrpca-")]

    while (folder.exists() or busy()) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not busy(), "the dismissed job's Dask tasks go on"
    time.sleep(3.0)  # a task cancelled while running writes nothing after the job stopped
    assert not folder.exists(), "the dismissed job's files are still there"
    stopped = http.get(f"/jobs/{job_id}").json()
    time.sleep(1.0)
    later = http.get(f"/jobs/{job_id}").json()
    assert later["status"] == "dismissed" and later["progress"] == stopped["progress"] < 100
    assert http.get(f"/jobs/{job_id}/results").status_code == 409


def test_twenty_jobs_submitted_at_once_by_concurrent_clients_all_finish(server,
                                                                       local_reference):
    src = shared_file("las/simple.laz")
    results: dict[int, object] = {}
    barrier = threading.Barrier(20)

    def one(i: int) -> None:
        try:
            with Client(server.url, api_key=KEY, timeout=120) as c:
                barrier.wait(30)
                job = c.submit(src, k=10, iterations=1)
                results[i] = job.wait(poll=0.25, timeout=300)
        except Exception as exc:  # reported below, with the others
            results[i] = exc

    threads = [threading.Thread(target=one, args=(i,)) for i in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(400)
    states = {i: getattr(r, "status", r) for i, r in results.items()}
    assert len(states) == 20 and all(s == "successful" for s in states.values()), states
    assert len({r.id for r in results.values()}) == 20


def test_a_job_with_the_default_parameters_reports_the_k_and_iterations_it_chose(server):
    # the job record holds the parameters as submitted ('auto'); the run resolves them
    # (a job whose progress message read the iteration count from the record never ended)
    with Client(server.url, api_key=KEY) as c:
        job = c.submit(shared_file("las/simple.laz"))
        assert job.wait(poll=0.1, timeout=300).status == "successful"
        params = job.report()["params"]
    assert isinstance(params["k"], int) and params["k"] >= 3, params
    assert params["iterations"] in (6, 8), params


def test_submitting_a_missing_local_file_says_so(server, tmp_path, capsys):
    assert main(["submit", str(tmp_path / "nowhere.laz"), "--server", server.url,
                 "--api-key", KEY]) == InvalidInput.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith("nowhere.laz: no such file"), err
