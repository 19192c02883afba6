"""Zenoh access control (ACL) for a router that enforces the crp role matrix: one identity per
role (TLS certificate common name, or zenoh user-password username), each role allowed exactly
the messages it needs on exactly its key expressions, everything else denied.

Roles (``R`` = robot, ``ID`` = executor id; ``->`` = the role sends it, ``<-`` = it receives it):

* ``operator`` (the lab's client): -> query ``R/plan``, ``R/executor/ID/cmd``; <- their replies;
  -> subscribes to ``R/executor/ID/state`` and <- its puts; liveliness queries/subscriptions on
  ``R/executor/*`` and ``R/planner/*`` and <- those tokens.
* ``planner`` (``crp serve``): -> queryable ``R/plan`` and its replies, <- plan queries; -> put on
  ``R/trajectory``; -> liveliness token ``R/planner/<service id>``; -> query
  ``R/executor/ID/load`` and <- its replies; liveliness queries/subscriptions on ``R/executor/*``.
* ``executor`` (``crp execute``): -> subscribes to ``R/trajectory`` and <- its puts; -> queryables
  ``R/executor/ID/cmd`` and ``R/executor/ID/load`` and their replies, <- their queries; -> put on
  ``R/executor/ID/state``; -> liveliness token ``R/executor/ID``.

The block goes into the configuration of the router every role connects to (as a client): the
ACL is applied on the router's faces, ``ingress`` = what a face sends into the router, ``egress``
= what the router forwards to it. Subscriber and queryable declarations are forwarded to the
counterpart role (``egress``): a declared publisher (``crp serve``, ``crp execute``) sends only
while it knows a matching subscriber (writer-side filtering); without ``declare_subscriber``
egress its puts stop reaching subscribers declared after it (seen with zenoh 1.10.2).

    python -m planner.service.acl --robot seed001-tdcr --by cert > router-acl.json5
    python -m planner.service.acl --robot seed001-tdcr --by cert --full --listen tls/0.0.0.0:7447 \\
        --tls-ca ca.pem --tls-cert router.pem --tls-key router.key > router.json5

See docs/service.md, "Access control (zenoh ACL) and one certificate per role", and
examples/zenoh-acl/.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Iterable, Mapping, Sequence

from planner.service import keys

ROLES = ("operator", "planner", "executor")
BY = ("cert", "usrpwd", "both")
MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
            "liveliness_query", "declare_liveliness_subscriber")


def _keys(robot: str, executor_ids: Sequence[str] | None) -> dict[str, list[str]]:
    keys.check_chunk(robot)
    base = f"{keys.PREFIX}/{robot}"
    ids = [keys.check_chunk(i, "executor id") for i in executor_ids] if executor_ids else ["*"]
    return {
        "plan": [f"{base}/plan", f"{base}/plan/*"],   # shared key and each service's own
        "trajectory": [f"{base}/trajectory"],
        "cmd": [f"{base}/executor/{i}/cmd" for i in ids],
        "load": [f"{base}/executor/{i}/load" for i in ids],
        "state": [f"{base}/executor/{i}/state" for i in ids],
        "executor_token": [f"{base}/executor/{i}" for i in ids],
        # a liveliness query or subscription names the wildcard; a rule key matches only a message
        # key it includes, so these stay wildcards even when executor ids are pinned (the tokens
        # the router forwards in answer are still limited by ``executor_token``)
        "executor_tokens_query": [f"{base}/executor/*"],
        "planner_token": [f"{base}/planner/*"],
    }


# role -> flow -> message -> names of key groups (see _keys). ingress: the role sends it to the
# router; egress: the router forwards it to the role.
MATRIX: dict[str, dict[str, dict[str, tuple[str, ...]]]] = {
    "operator": {
        "ingress": {"query": ("plan", "cmd"), "declare_subscriber": ("state",),
                    "liveliness_query": ("executor_tokens_query", "planner_token"),
                    "declare_liveliness_subscriber": ("executor_tokens_query", "planner_token")},
        "egress": {"reply": ("plan", "cmd"), "declare_queryable": ("plan", "cmd"), "put": ("state",),
                   "liveliness_token": ("executor_token", "planner_token")},
    },
    "planner": {
        "ingress": {"declare_queryable": ("plan",), "reply": ("plan",), "put": ("trajectory",),
                    "liveliness_token": ("planner_token",), "query": ("load",),
                    "liveliness_query": ("executor_tokens_query",),
                    "declare_liveliness_subscriber": ("executor_tokens_query",)},
        "egress": {"query": ("plan",), "reply": ("load",), "declare_subscriber": ("trajectory",),
                   "declare_queryable": ("load",), "liveliness_token": ("executor_token",)},
    },
    "executor": {
        "ingress": {"declare_subscriber": ("trajectory",), "declare_queryable": ("cmd", "load"),
                    "reply": ("cmd", "load"), "put": ("state",), "liveliness_token": ("executor_token",)},
        "egress": {"put": ("trajectory",), "query": ("cmd", "load"), "declare_subscriber": ("state",)},
    },
}


def _subject(role: str, names: Sequence[str], by: str) -> list[dict]:
    if by == "cert":
        return [{"id": f"{role}-subject", "cert_common_names": list(names)}]
    if by == "usrpwd":
        return [{"id": f"{role}-subject", "usernames": list(names)}]
    # both: certificate common name AND username (zenoh ANDs the lists of one subject)
    return [{"id": f"{role}-subject", "cert_common_names": list(names), "usernames": list(names)}]


def access_control(robots: str | Iterable[str], *, by: str = "cert", executor_ids: Sequence[str] | None = None,
                   identities: Mapping[str, Sequence[str]] | None = None) -> dict:
    """The zenoh 1.x ``access_control`` block (``enabled``, ``default_permission: "deny"``, ``rules``,
    ``subjects``, ``policies``) enforcing the role matrix for ``robots``.

    ``by``: ``cert`` (subjects matched by TLS certificate common name; needs mutual TLS),
    ``usrpwd`` (by zenoh user-password username), ``both`` (a face must match both).
    ``executor_ids``: pin the executor ids (default: any id). ``identities``: role -> names
    (common names / usernames), default each role's own name (``operator``, ``planner``, ``executor``).
    """
    if by not in BY:
        raise ValueError(f"by: got {by!r}, allowed: {', '.join(BY)}")
    robots = [robots] if isinstance(robots, str) else list(robots)
    if not robots:
        raise ValueError("robots: give at least one robot name")
    ident = {role: [role] for role in ROLES}
    for role, names in (identities or {}).items():
        if role not in ROLES:
            raise ValueError(f"identities: unknown role {role!r}, allowed: {', '.join(ROLES)}")
        names = [names] if isinstance(names, str) else list(names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"identities[{role!r}]: give one or more non-empty names")
        ident[role] = names
    groups = [_keys(r, executor_ids) for r in robots]
    rules, subjects, policies = [], [], []
    for role in ROLES:
        rule_ids = []
        for flow in ("ingress", "egress"):
            for message, names in MATRIX[role][flow].items():
                key_exprs = []
                for g in groups:
                    for name in names:
                        key_exprs += [k for k in g[name] if k not in key_exprs]
                rule_id = f"{role}-{flow}-{message}"
                rules.append({"id": rule_id, "messages": [message], "flows": [flow], "permission": "allow",
                              "key_exprs": key_exprs})
                rule_ids.append(rule_id)
        role_subjects = _subject(role, ident[role], by)
        subjects += role_subjects
        policies.append({"id": f"{role}-policy", "rules": rule_ids, "subjects": [s["id"] for s in role_subjects]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(robots: str | Iterable[str], *, by: str = "cert", executor_ids: Sequence[str] | None = None,
                  identities: Mapping[str, Sequence[str]] | None = None, listen: Sequence[str] = (),
                  tls_ca: str | None = None, tls_cert: str | None = None, tls_key: str | None = None,
                  usrpwd_dictionary: str | None = None, full: bool = False) -> dict:
    """A zenoh configuration document holding the ACL block (valid JSON5, usable as
    ``--zenoh-config`` / ``$CRP_ZENOH_CONFIG`` base). ``full``: a complete router configuration
    (mode router, ``listen``, multicast scouting off, mutual TLS from ``tls_*``, user-password
    dictionary) that runs as is."""
    doc: dict = {}
    if full:
        doc["mode"] = "router"
        if listen:
            doc["listen"] = {"endpoints": list(listen)}
        doc["scouting"] = {"multicast": {"enabled": False}}
    transport: dict = {}
    if tls_ca or tls_cert or tls_key:
        if by in ("cert", "both") and not (tls_cert and tls_key):
            raise ValueError("certificate subjects need mutual TLS: give the router's tls_cert and tls_key")
        tls = {}
        if tls_ca:
            tls["root_ca_certificate"] = tls_ca
        if tls_cert and tls_key:
            tls.update(listen_certificate=tls_cert, listen_private_key=tls_key)
        tls["enable_mtls"] = True  # clients must present a certificate: its common name is the role
        transport["link"] = {"tls": tls}
    if usrpwd_dictionary:
        transport["auth"] = {"usrpwd": {"dictionary_file": usrpwd_dictionary}}
    if transport:
        doc["transport"] = transport
    doc["access_control"] = access_control(robots, by=by, executor_ids=executor_ids, identities=identities)
    return doc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner.service.acl",
                                description="Print a zenoh router configuration (JSON5) with the crp role ACL.")
    p.add_argument("--robot", action="append", required=True, help="robot name; repeatable")
    p.add_argument("--by", choices=BY, default="cert",
                   help="match roles by TLS certificate common name (cert, needs mTLS), zenoh usrpwd username, or both")
    p.add_argument("--executor", action="append", default=[], metavar="ID",
                   help="allow only these executor ids (repeatable; default any id)")
    p.add_argument("--identity", action="append", default=[], metavar="ROLE=NAME",
                   help="common name / username of a role (repeatable; default the role's name)")
    p.add_argument("--full", action="store_true", help="a complete router configuration, not only the ACL block")
    p.add_argument("--listen", action="append", default=[], help="with --full: router endpoint; repeatable")
    p.add_argument("--tls-ca", help="with --full: CA that signed the role certificates")
    p.add_argument("--tls-cert", help="with --full: the router's certificate")
    p.add_argument("--tls-key", help="with --full: the router's private key")
    p.add_argument("--usrpwd-dictionary", help="with --full: user:password file of the roles")
    args = p.parse_args(argv)
    identities: dict[str, list[str]] = {}
    try:
        for item in args.identity:
            role, sep, name = item.partition("=")
            if not sep or not name:
                raise ValueError(f"--identity {item!r}: expected ROLE=NAME, e.g. operator=operator.lab")
            identities.setdefault(role, []).append(name)
        doc = router_config(args.robot, by=args.by, executor_ids=args.executor or None, identities=identities,
                            listen=args.listen, tls_ca=args.tls_ca, tls_cert=args.tls_cert, tls_key=args.tls_key,
                            usrpwd_dictionary=args.usrpwd_dictionary, full=args.full)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
