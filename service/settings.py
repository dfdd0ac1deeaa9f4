"""The job server's configuration: one table of settings, each a ``mrpca serve`` flag
and an environment variable (the flag wins), with its default.

The auth rule is checked here, before anything starts: with API keys every job route
needs one; without keys the server is open only on a loopback address, and binding any
other address without keys needs an explicit ``--no-auth``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import ipaddress
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mrpca.core.errors import InvalidParameters
from mrpca.worker import DEFAULT_TILE_POINTS

__all__ = ["SETTINGS", "Setting", "Settings", "hash_key", "is_loopback"]


def _positive_int(text: str) -> int:
    try:
        value = int(str(text).replace("_", ""))
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"expected an integer >= 1, got {text!r}")
    return value


_positive_int.__name__ = "positive integer"  # argparse's "invalid positive integer value"


def _port(text: str) -> int:
    try:
        value = int(str(text).strip())
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise ValueError(f"must be a port number 0-65535 (0: any free port), got {text!r}")
    return value


_port.__name__ = "port number"  # argparse's "invalid port number value"


def _seconds(text: str) -> float:
    try:
        value = float(str(text).strip())
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"expected a number of seconds >= 0, got {text!r}")
    return value


_seconds.__name__ = "number of seconds"  # argparse's "invalid number of seconds value"


def _flag(text: str) -> bool:
    low = str(text).strip().lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("", "0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


@dataclass(frozen=True)
class Setting:
    """One setting: its field name, environment variable, parser, default and help."""

    name: str
    env: str
    parse: Callable[[str], Any]
    default: Any
    help: str

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")


SETTINGS: tuple[Setting, ...] = (
    Setting("host", "MRPCA_HOST", str, "127.0.0.1", "address to bind"),
    Setting("port", "MRPCA_PORT", _port, 8080, "port to bind (0: any free port)"),
    Setting("data_dir", "MRPCA_DATA_DIR", Path, Path("mrpca-data"),
            "where the job store, uploads, work files and results live"),
    Setting("scheduler", "MRPCA_SCHEDULER", str, None,
            "Dask scheduler address (tcp://host:port); default: an embedded LocalCluster"),
    Setting("scheduler_wait", "MRPCA_SCHEDULER_WAIT", _seconds, 300,
            "seconds a job waits for a lost --scheduler (restarted, unreachable) to "
            "answer again before it fails; it then resumes at its finished tile-stages "
            "(0: fail at once)"),
    Setting("workers", "MRPCA_WORKERS", _positive_int, None,
            "worker processes of the embedded LocalCluster (default: one per core)"),
    Setting("jobs", "MRPCA_JOBS", _positive_int, 2, "jobs run at the same time"),
    Setting("data_root", "MRPCA_DATA_ROOT", Path, None,
            "folder whose files jobs may name by path (default: none, uploads only)"),
    Setting("max_upload_bytes", "MRPCA_MAX_UPLOAD_BYTES", _positive_int, 16 << 30,
            "largest upload accepted, in bytes (413 above)"),
    Setting("scan_points", "MRPCA_SCAN_POINTS", _positive_int, 20_000_000,
            "a data-root file of at most this many points is read whole at submission "
            "(NaN check); a larger one is checked by its job"),
    Setting("tile_points", "MRPCA_TILE_POINTS", _positive_int, DEFAULT_TILE_POINTS,
            "target points per tile of every job"),
    Setting("api_keys", "MRPCA_API_KEYS", str, None, "API keys, comma-separated"),
    Setting("api_keys_file", "MRPCA_API_KEYS_FILE", Path, None,
            "file of API keys, one a line ('#' starts a comment)"),
    Setting("no_auth", "MRPCA_NO_AUTH", _flag, False,
            "serve without API keys on a non-loopback address (never with keys)"),
)

_DEFAULT = {s.name: s.default for s in SETTINGS}


def hash_key(key: str) -> str:
    """What the store keeps of an API key: its SHA-256 (never the key itself)."""
    return hashlib.sha256(key.encode()).hexdigest()


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``localhost``, 127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _read_keys(text: str, sep: str | None) -> list[str]:
    keys = []
    for line in text.splitlines() if sep is None else text.split(sep):
        key = line.split("#", 1)[0].strip()
        if key:
            keys.append(key)
    return keys


@dataclass(frozen=True)
class Settings:
    """The server's settings (see :data:`SETTINGS` for each one's meaning)."""

    host: str = _DEFAULT["host"]
    port: int = _DEFAULT["port"]
    data_dir: Path = _DEFAULT["data_dir"]
    scheduler: str | None = _DEFAULT["scheduler"]
    scheduler_wait: float = _DEFAULT["scheduler_wait"]
    workers: int | None = _DEFAULT["workers"]
    jobs: int = _DEFAULT["jobs"]
    data_root: Path | None = _DEFAULT["data_root"]
    max_upload_bytes: int = _DEFAULT["max_upload_bytes"]
    scan_points: int = _DEFAULT["scan_points"]
    tile_points: int = _DEFAULT["tile_points"]
    api_keys: str | None = _DEFAULT["api_keys"]
    api_keys_file: Path | None = _DEFAULT["api_keys_file"]
    no_auth: bool = _DEFAULT["no_auth"]

    def __post_init__(self) -> None:
        # the jobs' work folders under it are handed to Dask workers, which run in a
        # folder of their own: a relative data dir (the default's) would name another
        # place on them
        object.__setattr__(self, "data_dir", Path(self.data_dir).absolute())

    @classmethod
    def load(cls, env: Mapping[str, str] | None = None, **given: Any) -> Settings:
        """Settings from ``given`` (flags; None means not given), else ``env``
        (default ``os.environ``), else the defaults; raise InvalidParameters naming a
        bad value."""
        env = os.environ if env is None else env
        values: dict[str, Any] = {}
        for s in SETTINGS:
            if given.get(s.name) is not None:
                values[s.name] = given[s.name]
            elif env.get(s.env, "") != "":
                try:
                    values[s.name] = s.parse(env[s.env])
                except ValueError as exc:
                    sep = " " if str(exc).startswith("must ") else ": "
                    raise InvalidParameters(f"{s.env}{sep}{exc}") from None
        return cls(**values)

    def key_hashes(self) -> frozenset[str]:
        """Hashes of every configured API key (from the variable and the file)."""
        keys = _read_keys(self.api_keys or "", ",")
        if self.api_keys_file is not None:
            try:
                keys += _read_keys(Path(self.api_keys_file).read_text(), None)
            except OSError as exc:
                raise InvalidParameters(f"cannot read the API keys file "
                                        f"{self.api_keys_file}: {exc.strerror or exc}") from None
        return frozenset(hash_key(k) for k in keys)

    def check(self) -> frozenset[str]:
        """Validate the combination; return the key hashes (empty: no auth)."""
        hashes = self.key_hashes()
        if (self.api_keys or self.api_keys_file) and not hashes:
            raise InvalidParameters("the API keys given are empty: give at least one key, "
                                    "or none and --no-auth")
        if hashes and self.no_auth:
            raise InvalidParameters("--no-auth and API keys exclude each other: give one")
        if not hashes and not self.no_auth and not is_loopback(self.host):
            raise InvalidParameters(
                f"refusing to serve {self.host} without API keys: anyone who can reach it "
                f"could read every job; set MRPCA_API_KEYS or --api-keys-file, or pass "
                f"--no-auth to serve it open on purpose")
        if not 0 <= self.port <= 65535:
            raise InvalidParameters(f"port must be a port number 0-65535 (0: any free port), "
                                    f"got {self.port}")
        if self.data_root is not None and not Path(self.data_root).is_dir():
            raise InvalidParameters(f"the data root {self.data_root} is not a folder")
        return hashes

    def replace(self, **changes: Any) -> Settings:
        return dataclasses.replace(self, **changes)
