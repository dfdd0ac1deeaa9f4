"""docker/compose.yaml agrees with the programs it runs: every ``mrpca`` command parses
with the project's own CLI parser and its settings pass the server's own checks, every
``dask`` command is accepted by Dask's click commands, the addresses, ports, volume and
health checks fit together, and no secret is written in it.

(No Docker engine runs here: what compose itself would do is not tested, what it would
hand each program is.)
"""

from __future__ import annotations

import re
from importlib.metadata import entry_points
from pathlib import Path, PurePosixPath
from urllib.parse import urlsplit

import pytest
from mrpca.service.cli import build_parser
from mrpca.service.settings import SETTINGS, Settings, is_loopback

yaml = pytest.importorskip("yaml")

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker" / "compose.yaml"
_VAR = re.compile(r"\$\{(\w+)(?:(:?[-?])([^}]*))?\}")
KEY = "compose-test-key"


class MissingVariable(Exception):
    pass


def interpolate(value, env: dict[str, str]):
    """``value`` with compose's ``${VAR}``, ``${VAR:-default}`` and ``${VAR:?error}``
    replaced as compose would, given the shell's ``env``."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def one(m: re.Match) -> str:
        name, op, arg = m.group(1), m.group(2) or "", m.group(3) or ""
        have = env.get(name, "")
        if op in (":-", "-"):
            return have if (have or (op == "-" and name in env)) else arg
        if op in (":?", "?") and not have:
            raise MissingVariable(f"{name}: {arg}")
        return have

    return _VAR.sub(one, value)


def compose(env: dict[str, str] | None = None) -> dict:
    """The compose file as compose would run it with ``env`` (default: only the one
    required variable set)."""
    return interpolate(yaml.safe_load(COMPOSE.read_text()),
                       {"MRPCA_API_KEYS": KEY} if env is None else env)


def option(cmd: list[str], flag: str) -> str:
    return cmd[cmd.index(flag) + 1]


def port_of(address: str) -> int:
    return int(address.rsplit(":", 1)[1])


def test_compose_runs_scheduler_workers_and_api_from_one_image_on_one_volume():
    c = compose()
    assert set(c["services"]) == {"scheduler", "worker", "api"}
    assert set(c["volumes"]) == {"data"}
    images = {s["image"] for s in c["services"].values()}
    assert len(images) == 1, f"the services run different images: {images}"
    for svc in c["services"].values():
        build = svc["build"]
        assert (COMPOSE.parent / build["context"] / build["dockerfile"]).resolve() == \
            REPO / "docker" / "Dockerfile"
        assert "healthcheck" in svc
    # --scale worker=N needs no fixed container name and no published port
    assert not {"container_name", "ports"} & set(c["services"]["worker"])


def test_api_and_workers_share_the_volume_at_the_path_of_the_data_dir():
    svc = compose()["services"]
    mounts = {name: dict(v.split(":", 1) for v in svc[name]["volumes"])
              for name in ("api", "worker")}
    assert mounts["api"] == mounts["worker"] == {"data": mounts["api"]["data"]}
    data_dir = PurePosixPath(option(svc["api"]["command"], "--data-dir"))
    # the worker receives <data_dir>/jobs/<id>/work from the api: the same path must hold
    assert data_dir.is_relative_to(mounts["worker"]["data"])


def test_every_mrpca_command_parses_and_its_settings_pass_the_servers_checks():
    svc = compose()["services"]
    commands = [s["command"] for s in svc.values() if s["command"][0] == "mrpca"]
    assert [c[1] for c in commands] == ["serve"]
    args = build_parser().parse_args(svc["api"]["command"][1:])  # exits 2 on a bad flag
    env = {k: str(v) for k, v in svc["api"]["environment"].items()}
    settings = Settings.load(env=env, **{s.name: getattr(args, s.name) for s in SETTINGS})
    assert settings.check(), "the api would run without API keys"
    assert not is_loopback(settings.host), "the api would be unreachable from other containers"
    sched = svc["scheduler"]["command"]
    assert settings.scheduler == f"tcp://scheduler:{option(sched, '--port')}"
    healthz = urlsplit(svc["api"]["healthcheck"]["test"][-1])
    assert healthz.port == settings.port
    assert svc["api"]["ports"] == [f"127.0.0.1:8080:{settings.port}"]


def test_the_api_container_sets_only_variables_the_server_reads():
    env = compose()["services"]["api"]["environment"]
    known = {s.env for s in SETTINGS}
    assert set(env) <= known, f"not settings of mrpca serve: {sorted(set(env) - known)}"


def test_every_dask_command_is_accepted_by_dask_with_its_flags():
    mains = {ep.name: ep.load() for ep in entry_points(group="dask_cli")}
    svc = compose()["services"]
    for name in ("scheduler", "worker"):
        cmd = svc[name]["command"]
        assert cmd[:2] == ["dask", name]
        ctx = mains[name].make_context(f"dask {name}", list(cmd[2:]))  # raises on a bad flag
        assert not ctx.params.get("preload_argv"), f"dask {name} left arguments unparsed"
    worker = mains["worker"].make_context("dask worker", list(svc["worker"]["command"][2:]))
    sched = mains["scheduler"].make_context("dask scheduler",
                                            list(svc["scheduler"]["command"][2:]))
    assert worker.params["scheduler"] == f"tcp://scheduler:{sched.params['port']}"
    # mrpca's compiled kernel takes the worker's thread count: one thread, one task
    assert worker.params["nthreads"] == 1


@pytest.mark.parametrize("memory", [None, "2g", "16g"])
def test_a_worker_container_holds_its_dask_memory_limit(memory):
    """At the default and at the sizes the docs suggest (found by a docs audit: a fixed
    4g reservation over MRPCA_WORKER_MEMORY=2g, a limit below it, which Docker refuses)."""
    from dask.utils import parse_bytes

    env = {"MRPCA_API_KEYS": KEY, **({"MRPCA_WORKER_MEMORY": memory} if memory else {})}
    w = compose(env)["services"]["worker"]
    res = w["deploy"]["resources"]
    dask_limit = parse_bytes(option(w["command"], "--memory-limit"))

    def docker_bytes(text: str) -> int:  # compose units are powers of 1024
        m = re.fullmatch(r"(\d+(?:\.\d+)?)([bkmg]?)b?", str(text).lower())
        assert m, f"not a compose byte value: {text!r}"
        return int(float(m.group(1)) * 1024 ** "bkmg".index(m.group(2) or "b"))

    limit, reserved = docker_bytes(res["limits"]["memory"]), \
        docker_bytes(res["reservations"]["memory"])
    # Dask restarts a worker at 95% of its limit: that must come before the kernel's kill;
    # Docker refuses a reservation over the limit
    assert dask_limit <= limit and reserved <= limit
    # the tested bound (tests/test_worker_memory.py): 4 KB a tile point over the idle size
    if memory is None:
        assert 0.8 * dask_limit > 4_000 * 1_000_000 + 300e6, "a default tile would pause it"


def test_api_keys_come_only_from_the_environment():
    raw = yaml.safe_load(COMPOSE.read_text())
    api = raw["services"]["api"]
    assert api["environment"]["MRPCA_API_KEYS"].startswith("${MRPCA_API_KEYS:?")
    assert "--api-keys" not in api["command"] and "--no-auth" not in api["command"]
    with pytest.raises(MissingVariable, match="MRPCA_API_KEYS"):
        compose(env={})  # compose refuses to start without keys
    for svc in raw["services"].values():
        for name, value in (svc.get("environment") or {}).items():
            if re.search("KEY|TOKEN|SECRET|PASSWORD", name):
                assert _VAR.fullmatch(str(value)), f"{name} has a value written in the file"


def test_published_address_defaults_to_this_host_and_follows_its_variable():
    api = compose({"MRPCA_API_KEYS": KEY, "MRPCA_PUBLISH": "0.0.0.0:9000"})["services"]["api"]
    assert api["ports"] == ["0.0.0.0:9000:8080"]


def test_health_checks_use_the_image_script_on_routes_that_exist():
    import dask
    from fastapi.routing import APIRoute
    from mrpca.service.app import create_app

    svc = compose()["services"]
    urls = {}
    for name, s in svc.items():
        test = s["healthcheck"]["test"]
        assert test[:2] == ["CMD", "mrpca-healthcheck"] and len(test) == 3
        urls[name] = urlsplit(test[2])
        assert urls[name].hostname in ("127.0.0.1", "localhost")
    app = create_app(Settings())
    gets = {r.path for r in app.routes if isinstance(r, APIRoute) and "GET" in r.methods}
    assert urls["api"].path in gets
    # Dask serves /health on its HTTP (dashboard) port, with or without bokeh
    for name in ("scheduler", "worker"):
        assert urls[name].path == "/health"
        assert "distributed.http.health" in dask.config.get(f"distributed.{name}.http.routes")
        assert urls[name].port == port_of(option(svc[name]["command"], "--dashboard-address"))


def test_every_variable_compose_reads_is_documented():
    names = {m.group(1) for m in _VAR.finditer(COMPOSE.read_text())}
    header = "".join(ln for ln in COMPOSE.read_text().splitlines(True) if ln.startswith("#"))
    config = (REPO / "docs" / "configuration.md").read_text()
    for name in sorted(names):
        assert re.search(rf"#\s+{name}\b", header), f"{name} is not explained in compose.yaml"
        assert f"`{name}`" in config, f"{name} is not in docs/configuration.md"
