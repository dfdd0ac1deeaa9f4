"""docs/deploy.md shows commands and manifests that work: every ``mrpca`` and ``dask``
command line in it parses with the real command's parser, its YAML parses, and the
Kubernetes manifests give mrpca what it needs (the mrpca image for the scheduler and the
workers, one thread a worker, one ReadWriteMany volume at the api's data directory, the
scheduler's Service address, the image's user)."""

from __future__ import annotations

import re
import shlex
from importlib.metadata import entry_points
from pathlib import Path

import pytest
from mrpca.service.cli import build_parser
from mrpca.service.settings import SETTINGS

yaml = pytest.importorskip("yaml")

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "deploy.md"
_FENCE = re.compile(r"```(\w+)\n(.*?)```", re.S)


def fenced(lang: str) -> list[str]:
    return [body for kind, body in _FENCE.findall(DOC.read_text()) if kind == lang]


def shell_commands() -> list[list[str]]:
    """Each command of the doc's ``sh`` blocks as argv (continuations joined, comments
    and leading VAR=value assignments dropped, ``$VAR`` left as a word)."""
    out = []
    for block in fenced("sh"):
        for line in block.replace("\\\n", " ").splitlines():
            argv = shlex.split(line, comments=True)
            while argv and re.fullmatch(r"[A-Z_]+=.*", argv[0]):
                argv.pop(0)
            if argv:
                out.append(argv)
    return out


def dask_parse(argv: list[str]):
    """The click context of ``dask scheduler|worker ...`` (raises on an unknown flag)."""
    assert argv[0] == "dask", argv
    mains = {ep.name: ep.load() for ep in entry_points(group="dask_cli")}
    return mains[argv[1]].make_context(f"dask {argv[1]}", list(argv[2:]))


def test_every_mrpca_command_line_in_the_doc_parses():
    parser = build_parser()
    lines = [a for a in shell_commands() if a[0] == "mrpca"]
    assert {a[1] for a in lines} >= {"serve", "submit"}
    for argv in lines:
        parser.parse_args(argv[1:])  # SystemExit(2) names a flag the CLI lacks


def test_every_dask_command_in_the_doc_is_accepted_by_dask():
    runs = []
    for block in [*fenced("sh"), DOC.read_text()]:
        runs += re.findall(r"`((?:srun )?dask (?:scheduler|worker)[^`]*)`", block)
    assert runs
    for cmd in runs:
        dask_parse(shlex.split(cmd.replace("\n", " ").removeprefix("srun ")))


def test_the_doc_python_and_yaml_parse():
    for block in fenced("python"):
        compile(block, "docs/deploy.md", "exec")
    for block in fenced("yaml"):
        list(yaml.safe_load_all(block))


def _k8s() -> dict[str, dict]:
    docs = [d for block in fenced("yaml") for d in yaml.safe_load_all(block)
            if isinstance(d, dict) and "kind" in d]
    return {d["kind"]: d for d in docs}


def test_kubernetes_manifests_give_mrpca_what_it_needs():
    k = _k8s()
    assert set(k) >= {"PersistentVolumeClaim", "DaskCluster", "Deployment"}
    claim = k["PersistentVolumeClaim"]
    assert claim["spec"]["accessModes"] == ["ReadWriteMany"]
    dc, api = k["DaskCluster"], k["Deployment"]["spec"]["template"]["spec"]

    sched = dc["spec"]["scheduler"]["spec"]["containers"][0]
    worker_pod = dc["spec"]["worker"]["spec"]
    worker = worker_pod["containers"][0]
    app = api["containers"][0]
    images = {sched["image"], worker["image"], app["image"]}
    assert len(images) == 1 and "mrpca" in images.pop()

    sched_ctx = dask_parse(sched["args"])
    w_ctx = dask_parse([a.replace("$(", "").replace(")", "") for a in worker["args"]])
    assert w_ctx.params["nthreads"] == 1

    env = {e["name"]: e.get("value") for e in app["env"]}
    assert set(env) <= {s.env for s in SETTINGS}
    assert env["MRPCA_SCHEDULER"] == \
        f"tcp://{dc['metadata']['name']}-scheduler:{sched_ctx.params['port']}"
    assert "valueFrom" in next(e for e in app["env"] if e["name"] == "MRPCA_API_KEYS")

    def mount(pod, container) -> str:
        vol = next(v["name"] for v in pod["volumes"]
                   if v["persistentVolumeClaim"]["claimName"] == claim["metadata"]["name"])
        return next(m["mountPath"] for m in container["volumeMounts"] if m["name"] == vol)

    assert mount(worker_pod, worker) == mount(api, app) == env["MRPCA_DATA_DIR"]
    uid = int(re.search(r"ARG UID=(\d+)", (REPO / "docker" / "Dockerfile").read_text())[1])
    for pod in (worker_pod, api):
        sc = pod["securityContext"]
        assert sc["runAsUser"] == sc["fsGroup"] == uid
    assert k["Deployment"]["spec"]["replicas"] == 1
    for probe in (app["readinessProbe"], app["livenessProbe"]):
        assert probe["httpGet"]["path"] == "/healthz"


def test_compose_table_shows_the_commands_compose_runs():
    from test_deploy_compose import compose

    services = compose()["services"]
    rows = dict(re.findall(r"^\| `([a-z]+)` \| `([^`]+)`", DOC.read_text(), re.M))
    assert set(rows) == set(services)
    for name, svc in services.items():
        assert rows[name] == " ".join(svc["command"]), f"docs/deploy.md shows another {name}"
