"""The one settings class of the server, read from ``TELEOP_*`` environment variables.

Every value can also be passed to :class:`Settings` directly (the CLI does so for ``--db`` and friends),
which is how tests build an app against their own database. Nothing here is read at import time:
call :func:`get_settings` or construct :class:`Settings`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationInfo, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The repository (or installed source tree) root; the demo protocol and data dir default under it.
PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: The trained action maps that ship with the package (relative ``checkpoint:`` paths of the shipped
#: protocols name files here; see models/checkpoints/README.md).
SHIPPED_CHECKPOINT_DIR = PROJECT_ROOT / "models" / "checkpoints"
DEFAULT_DATA_DIR = Path("data")
DEFAULT_DB_FILE = "teleop-study.db"


class Settings(BaseSettings):
    """Server settings. Environment variables are the field names upper-cased with prefix ``TELEOP_``
    (``TELEOP_DATABASE_URL``, ``TELEOP_ENVIRONMENT``, ...).

    Attributes:
        environment: ``development`` creates an ``admin`` account on an empty database (its password
            printed once), enrols one demo participant and serves ``/docs``; ``production`` never
            creates accounts on its own. None (the default) lets ``serve`` decide: development only
            for an empty database (no study, no account) on a loopback host, else production
            (see :func:`decide_environment`). An app built directly from None settings serves no
            ``/docs`` and creates nothing.
        database_url: SQLAlchemy URL. ``sqlite:///path`` (the embedded default) or
            ``postgresql://user@host/db`` (mapped to the psycopg 3 driver). None means
            ``sqlite:///<data_dir>/teleop-study.db``.
        data_dir: Where the embedded database and other run-time files live.
        host: Interface the HTTP server binds to.
        port: TCP port of the HTTP server.
        public_base_url: Origin that participant links start with (``https://study.example.org``);
            None means ``http://<host>:<port>``.
        viewer_base_url: Origin the participant's scene viewer is served from (the same server
            reached under another name, e.g. ``https://viewer.study-example.net``). A viewer from
            another *site* than the page runs in a browser process of its own, so drawing the scene
            cannot starve the page's controller input. None derives it from the page's address:
            ``127.0.0.1`` and ``localhost`` swap (the loopback demo), any other host keeps the
            page's own origin.
        checkpoint_dir: Directory that relative ``checkpoint:`` paths of protocols resolve against;
            default the checkpoints that ship with the package, wherever it is installed.
        demo_protocol: Protocol that ``serve`` creates as a study when no study of its name exists.
        auth_token_ttl_s: Lifetime of an experimenter login token, in [s].
        sqlite_busy_timeout_ms: How long an SQLite writer waits for the lock, in [ms].
        max_live_sessions: Participants who can be on a trial page at once (one simulation process
            each; eight hold 100 Hz on a 2-core machine, see the README's Performance section).
        live_sessions_per_process: How many live sessions one simulation process hosts, ticked
            back to back on one thread (cheaper per tick than a process each; a process that dies
            takes its sessions with it). 1: a process per session.
        live_realtime_priority: The ``SCHED_FIFO`` priority (1-99) of the live sessions'
            simulation threads, so that a tick runs as soon as it is due rather than after the
            web server's and the viewers' threads (16 sessions hold 100 Hz on a 2-core machine far
            more often with it: ``server/live/ticker.py``); 0 runs them at the normal policy. It
            needs ``CAP_SYS_NICE``; without it the sessions run at the normal policy and ``serve``
            says so.
        max_request_bytes: Largest request body any route accepts, in [bytes]; larger ones get 413
            before they are read (a protocol upload is a few kB).
        secure_cookies: Whether login cookies carry the Secure flag (sent over https only); None
            (the default) means on in production and whenever the public base URL is https.
        ray_address: Run each live session in a Ray actor on the cluster at this address (``auto``:
            the cluster this machine joined with ``ray start``; ``HOST:PORT`` of the head; ``local``:
            a private one-machine cluster); None (the default) runs them in processes of this
            machine. See the README's "Running on a cluster".
        ray_namespace: The Ray namespace of this deployment's live sessions: every web server of
            one deployment (one database) uses the same, two deployments on one cluster differ.
        ray_session_resources: Custom Ray resources each live session asks for besides its CPU
            share and session slot, e.g. ``{"site_lab_a": 0.001}`` to keep a deployment's sessions
            on the nodes that declare that resource (the nodes near one site).
        forwarded_allow_ips: Addresses of the reverse proxies whose ``X-Forwarded-For`` header names
            the client (comma-separated, or ``*``); empty (the default) trusts the header from no one.
    """

    model_config = SettingsConfigDict(env_prefix="TELEOP_", extra="forbid")

    environment: Literal["development", "production"] | None = None
    database_url: str | None = None
    data_dir: Path = DEFAULT_DATA_DIR
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    public_base_url: str | None = None
    viewer_base_url: str | None = None
    checkpoint_dir: Path = SHIPPED_CHECKPOINT_DIR
    demo_protocol: Path = PROJECT_ROOT / "study_protocols" / "demo.yaml"
    auth_token_ttl_s: float = Field(default=12 * 3600.0, gt=0, allow_inf_nan=False)
    sqlite_busy_timeout_ms: int = Field(default=10_000, ge=0)
    max_live_sessions: int = Field(default=8, ge=1, le=256)
    live_sessions_per_process: int = Field(default=1, ge=1, le=64)
    live_realtime_priority: int = Field(default=10, ge=0, le=99)
    max_request_bytes: int = Field(default=2 * 1024 * 1024, ge=1024)
    forwarded_allow_ips: str = ""
    secure_cookies: bool | None = None
    ray_address: str | None = None
    ray_namespace: str = Field(default="teleop-study", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    ray_session_resources: dict[str, float] = Field(default_factory=dict)

    @field_validator("public_base_url", "viewer_base_url")
    @classmethod
    def _strip_slash(cls, value: str | None, info: ValidationInfo) -> str | None:
        if value is None:
            return None
        if not value.startswith(("http://", "https://")):
            raise ValueError(f"{info.field_name} must start with http:// or https://, got {value!r}")
        return value.rstrip("/")

    @property
    def resolved_database_url(self) -> str:
        """The database URL, defaulting to the embedded SQLite file under :attr:`data_dir`."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / DEFAULT_DB_FILE).as_posix()}"

    @property
    def cookie_secure(self) -> bool:
        """Whether login cookies get the Secure flag (see :attr:`secure_cookies`)."""
        if self.secure_cookies is not None:
            return self.secure_cookies
        return self.environment == "production" or self.base_url.startswith("https://")

    @property
    def base_url(self) -> str:
        """Origin of participant links, without a trailing slash."""
        if self.public_base_url:
            return self.public_base_url
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"


#: Host names that reach this machine only.
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})


def is_loopback(host: str) -> bool:
    return host in LOOPBACK_HOSTS or host.startswith("127.")


def decide_environment(settings: Settings, *, database_in_use: bool) -> Literal["development", "production"]:
    """The mode ``serve`` runs in: the one set, else development for an empty database on a loopback
    host and production otherwise.

    Raises:
        ConfigError: Development mode is asked for on a host that is not loopback (it prints an
            admin password and serves ``/docs``).
    """
    from server.kernel.errors import ConfigError

    if settings.environment is None:
        return "development" if not database_in_use and is_loopback(settings.host) else "production"
    if settings.environment == "development" and not is_loopback(settings.host):
        raise ConfigError(
            f"development mode runs on a loopback host only (127.0.0.1, localhost or ::1), not {settings.host!r}; "
            "serve other hosts with --environment production (TELEOP_ENVIRONMENT=production)"
        )
    return settings.environment


def get_settings(**overrides: object) -> Settings:
    """Settings from the environment, with explicit ``overrides`` (None values are ignored).

    Raises:
        ConfigError: A setting is invalid; the message names it and says why.
    """
    from pydantic import ValidationError

    from server.kernel.errors import ConfigError, validation_problems

    try:
        return Settings(**{key: value for key, value in overrides.items() if value is not None})
    except ValidationError as exc:
        raise ConfigError(f"invalid setting: {validation_problems(exc)}") from None
