"""Zenoh session configuration shared by ``crp serve``, ``crp execute`` and the client: mode,
endpoints, multicast scouting and TLS / mutual TLS, from command-line flags, environment
variables or a zenoh JSON5 configuration file.

Environment (used when the flag is absent): ``CRP_ZENOH_CONFIG`` (a zenoh JSON5 file taken as
the base), ``CRP_TLS_CA``, ``CRP_TLS_CERT``, ``CRP_TLS_KEY``, ``CRP_TLS_MTLS=1``. TLS applies to
``tls/host:port`` endpoints; see docs/service.md for a how-to.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from planner.errors import RequestError

MODES = ("peer", "router", "client")
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"   # loopback: a router without --listen is not on the network
AUTO = "auto"  # client when only connecting (peers behind a router are not routed to each other), else peer


@dataclass
class ZenohOptions:
    mode: str = AUTO
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    multicast: bool = False
    tls_ca: str | None = None       # root CA that signed the peers' certificates
    tls_cert: str | None = None     # this process's certificate (listener; also client side in mTLS)
    tls_key: str | None = None      # its private key
    mtls: bool = False              # require and present client certificates
    config_file: str | None = None  # base zenoh JSON5 configuration

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None, **overrides) -> "ZenohOptions":
        env = os.environ if env is None else env
        opts = cls(tls_ca=env.get("CRP_TLS_CA") or None, tls_cert=env.get("CRP_TLS_CERT") or None,
                   tls_key=env.get("CRP_TLS_KEY") or None, mtls=env.get("CRP_TLS_MTLS", "") in ("1", "true", "yes"),
                   config_file=env.get("CRP_ZENOH_CONFIG") or None)
        for key, value in overrides.items():
            if value is not None:
                setattr(opts, key, value)
        return opts

    def check(self) -> "ZenohOptions":
        if self.mode == AUTO:
            self.mode = "client" if self.connect and not self.listen else "peer"
        if self.mode not in MODES:
            raise RequestError(f"--mode: got {self.mode!r}, allowed: {', '.join(MODES)}")
        for endpoint in self.listen + self.connect:
            proto, sep, rest = endpoint.partition("/")
            if not sep or proto not in ("tcp", "tls", "udp", "quic", "ws", "unixsock-stream") or not rest:
                raise RequestError(f"endpoint {endpoint!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
        uses_tls = any(e.startswith("tls/") for e in self.listen + self.connect)
        for name in ("tls_ca", "tls_cert", "tls_key"):
            path = getattr(self, name)
            if path and not Path(path).is_file():
                raise RequestError(f"--{name.replace('_', '-')}: {path}: no such file")
        if uses_tls and not self.tls_ca and not self.config_file:
            raise RequestError("tls/ endpoint: give --tls-ca (the CA that signed the peer's certificate)")
        if (any(e.startswith("tls/") for e in self.listen) and not (self.tls_cert and self.tls_key)
                and not self.config_file):
            raise RequestError("listening on tls/: give --tls-cert and --tls-key")
        if self.mtls and not (self.tls_cert and self.tls_key):
            raise RequestError("--mtls: give --tls-cert and --tls-key (this side's certificate)")
        return self

    def to_config(self):
        """A zenoh.Config."""
        import zenoh

        self.check()
        if self.config_file:
            try:
                conf = zenoh.Config.from_file(self.config_file)
            except Exception as exc:  # zenoh raises its own error type
                raise RequestError(f"zenoh config {self.config_file}: {exc}") from None
        else:
            conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        elif self.mode == "router" and not self.config_file:
            # zenoh's own default is tcp/[::]:7447, in plaintext on every interface: a router
            # listens on the network only when told to
            conf.insert_json5("listen/endpoints", json.dumps([DEFAULT_ROUTER_LISTEN]))
        elif self.mode != "router":
            conf.insert_json5("listen/endpoints", json.dumps([]))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast)))
        tls = {}
        if self.tls_ca:
            tls["root_ca_certificate"] = str(Path(self.tls_ca).resolve())
        if self.tls_cert and self.tls_key:
            cert, key = str(Path(self.tls_cert).resolve()), str(Path(self.tls_key).resolve())
            tls["listen_certificate"] = cert
            tls["listen_private_key"] = key
            if self.mtls:
                tls["connect_certificate"] = cert
                tls["connect_private_key"] = key
        if self.mtls:
            tls["enable_mtls"] = True
        for key, value in tls.items():
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
        return conf

    def describe(self) -> dict:
        return {"mode": self.mode, "listen": self.listen, "connect": self.connect, "multicast": self.multicast,
                "tls": bool(self.tls_ca or self.tls_cert), "mtls": self.mtls}


def add_arguments(parser, *, default_mode: str = AUTO) -> None:
    """The zenoh flags of `crp serve` / `crp execute`."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="listen on ENDPOINT (tcp/127.0.0.1:7447, tls/localhost:7447); repeatable")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="connect to ENDPOINT (a router or peer); repeatable")
    g.add_argument("--mode", choices=MODES + (AUTO,), default=default_mode,
                   help="zenoh mode (default auto: client when only --connect is given, else peer)")
    g.add_argument("--no-multicast", action="store_true", help="disable multicast scouting (the default)")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting")
    g.add_argument("--tls-ca", help="CA certificate (PEM) that signed the peers' certificates [$CRP_TLS_CA]")
    g.add_argument("--tls-cert", help="this side's certificate (PEM) [$CRP_TLS_CERT]")
    g.add_argument("--tls-key", help="this side's private key (PEM) [$CRP_TLS_KEY]")
    g.add_argument("--mtls", action="store_true", default=None,
                   help="mutual TLS: require client certificates [$CRP_TLS_MTLS]")
    g.add_argument("--zenoh-config", help="base zenoh JSON5 configuration file [$CRP_ZENOH_CONFIG]")


def from_args(args) -> ZenohOptions:
    return ZenohOptions.from_env(mode=args.mode, listen=list(args.listen), connect=list(args.connect),
                                 multicast=bool(args.multicast and not args.no_multicast), tls_ca=args.tls_ca,
                                 tls_cert=args.tls_cert, tls_key=args.tls_key, mtls=args.mtls,
                                 config_file=args.zenoh_config).check()


def open_session(options: ZenohOptions, settings: Mapping[str, object] | None = None):
    """A zenoh session; ``settings``: extra configuration keys (path -> value), e.g. the
    executor's ``transport/link/rx/max_message_size``."""
    import zenoh

    try:
        conf = options.to_config()
        for path, value in (settings or {}).items():
            conf.insert_json5(path, json.dumps(value))
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise RequestError(f"zenoh: cannot open a session ({options.describe()}): {exc}") from None


def close_quietly(session, entities) -> None:
    """Undeclare zenoh entities (queryables, subscribers, publishers, liveliness tokens) in the
    given order, then close the session. Undeclaring on a session already torn down raises; at shutdown
    that is not an error worth stopping for (a callback entity left declared would keep the
    process alive, which is)."""
    for entity in entities:
        try:
            entity.undeclare()
        except Exception:
            pass
    if session is not None:
        session.close()
