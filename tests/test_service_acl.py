"""Zenoh access control (planner.service.acl) on real sessions over loopback: a router in this
process with the crp role ACL, role sessions as its clients, identified by zenoh user-password
usernames or by mutual-TLS certificate common names (a throwaway CA made here). Each test checks
the allowed direction (the message arrives) and the denied one (a foreign role's or an unknown
identity's message never does)."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from planner.service import acl  # noqa: E402
from planner.service.certs import throwaway_certificates  # noqa: E402
from planner.service.config import ZenohOptions  # noqa: E402
from planner.service.procs import free_port  # noqa: E402

ROBOT = "seed001-tdcr"
BASE = f"crp/@v1/{ROBOT}"
TRAJECTORY, PLAN = f"{BASE}/trajectory", f"{BASE}/plan"
CMD, LOAD, STATE, TOKEN = (f"{BASE}/executor/lab1/cmd", f"{BASE}/executor/lab1/load", f"{BASE}/executor/lab1/state",
                           f"{BASE}/executor/lab1")
PASSWORDS = {"operator": "op-secret", "planner": "pl-secret", "executor": "ex-secret", "guest": "guest-secret"}
EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "zenoh-acl"
EXAMPLE_ARGV = ["--robot", ROBOT, "--by", "cert", "--full", "--listen", "tls/0.0.0.0:7447", "--tls-ca", "certs/ca.pem",
                "--tls-cert", "certs/router.pem", "--tls-key", "certs/router.key"]  # examples/zenoh-acl/README.md
EXAMPLE_USRPWD_ARGV = ["--robot", ROBOT, "--by", "usrpwd", "--full", "--listen", "tcp/0.0.0.0:7447",
                       "--usrpwd-dictionary", "users.txt"]
ARRIVE_S = 8.0   # an allowed message gets this long to arrive (declarations propagate first)
DENIED_S = 0.6   # a denied query waits this long for a reply


# -- certificates ---------------------------------------------------------------------------------
def _certificates(directory: Path) -> dict:
    pytest.importorskip("cryptography.x509", reason="the cryptography package makes the test certificates")
    return throwaway_certificates(directory, ("router", "operator", "planner", "executor", "intruder"),
                                  "crp throwaway ACL test CA")


# -- the network ----------------------------------------------------------------------------------
class AclNet:
    """An ACL router in this process and role sessions connected to it as clients."""

    def __init__(self, kind: str, directory: Path) -> None:
        self.kind, self.dir, self.sessions = kind, directory, []
        if kind == "cert":
            self.certs = _certificates(directory)
            self.endpoint = f"tls/localhost:{free_port()}"
            router_cert, router_key = self.certs["router"]
            base = acl.router_config([ROBOT], by="cert")
            options = ZenohOptions(mode="router", listen=[self.endpoint], tls_ca=self.certs["ca"], tls_cert=router_cert,
                                   tls_key=router_key, mtls=True, config_file=self._write("router.json5", base))
        else:
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            dictionary = directory / "users.txt"
            dictionary.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
            base = acl.router_config([ROBOT], by="usrpwd", usrpwd_dictionary=str(dictionary))
            options = ZenohOptions(mode="router", listen=[self.endpoint], config_file=self._write("router.json5", base))
        self.router = zenoh.open(options.to_config())

    def _write(self, name: str, doc: dict) -> str:
        path = self.dir / name
        path.write_text(json.dumps(doc, indent=2))
        return str(path)

    def options(self, identity: str | None, password: str | None = None) -> ZenohOptions:
        """Client options for an identity (a role, 'guest'/'intruder': known to the router's
        authentication but no role, None: no credentials at all)."""
        if self.kind == "cert":
            if identity is None:
                return ZenohOptions(connect=[self.endpoint], tls_ca=self.certs["ca"])
            cert, key = self.certs[identity]
            return ZenohOptions(connect=[self.endpoint], tls_ca=self.certs["ca"], tls_cert=cert, tls_key=key, mtls=True)
        if identity is None:
            return ZenohOptions(connect=[self.endpoint])
        doc = {"transport": {"auth": {"usrpwd": {"user": identity, "password": password or PASSWORDS[identity]}}}}
        return ZenohOptions(connect=[self.endpoint], config_file=self._write(f"{identity}-client.json5", doc))

    def stranger(self) -> str:
        """An identity the router authenticates but that has no role."""
        return "intruder" if self.kind == "cert" else "guest"

    def open(self, identity: str | None):
        session = zenoh.open(self.options(identity).to_config())
        self.sessions.append(session)
        return session

    def close(self) -> None:
        for session in reversed(self.sessions):
            session.close()
        self.router.close()


@pytest.fixture(params=["usrpwd", "cert"])
def net(request, tmp_path):
    n = AclNet(request.param, tmp_path)
    yield n
    n.close()


class Inbox:
    """Payloads a subscriber received."""

    def __init__(self) -> None:
        self.items: list[bytes] = []
        self._lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self._lock:
            self.items.append(sample.payload.to_bytes())

    def __contains__(self, payload: bytes) -> bool:
        with self._lock:
            return payload in self.items


class Answerer:
    """A queryable callback that counts the queries reaching it and answers each."""

    def __init__(self, name: str) -> None:
        self.name, self.seen = name, []

    def __call__(self, query) -> None:
        self.seen.append(query.payload.to_bytes() if query.payload is not None else b"")
        query.reply(query.key_expr, self.name.encode())


def _until(condition, timeout_s: float = ARRIVE_S, every=None) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if every is not None:
            every()
        if condition():
            return True
        time.sleep(0.1)
    return condition()


def _answers(session, selector: str, payload: bytes, timeout_s: float) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(selector, payload=payload, timeout=timeout_s)
            if r.ok is not None]


def _query_until_answered(session, selector: str, payload: bytes) -> list[bytes]:
    deadline = time.monotonic() + ARRIVE_S
    while time.monotonic() < deadline:
        got = _answers(session, selector, payload, 1.0)
        if got:
            return got
    return []


# -- the generated configuration ------------------------------------------------------------------
def test_block_denies_by_default_and_names_one_subject_per_role():
    block = acl.access_control(ROBOT, by="cert")
    assert block["enabled"] is True and block["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in block["subjects"]} == {
        "operator-subject": ["operator"], "planner-subject": ["planner"], "executor-subject": ["executor"]}
    assert all(r["permission"] == "allow" and set(r["messages"]) <= set(acl.MESSAGES) for r in block["rules"])
    rule_ids = {r["id"] for r in block["rules"]}
    assert {rid for p in block["policies"] for rid in p["rules"]} == rule_ids
    by_id = {r["id"]: r for r in block["rules"]}
    assert by_id["planner-ingress-put"]["key_exprs"] == [TRAJECTORY]
    assert by_id["executor-egress-put"]["key_exprs"] == [TRAJECTORY]
    assert by_id["operator-ingress-query"]["key_exprs"] == [PLAN, f"{PLAN}/*", f"{BASE}/executor/*/cmd"]
    assert "operator-ingress-put" not in rule_ids and "executor-ingress-query" not in rule_ids
    users = acl.access_control([ROBOT, "other"], by="usrpwd", executor_ids=["lab1"])
    assert {s["id"]: s["usernames"] for s in users["subjects"]}["executor-subject"] == ["executor"]
    assert {r["id"]: r for r in users["rules"]}["executor-ingress-put"]["key_exprs"] == [
        STATE, "crp/@v1/other/executor/lab1/state"]
    both = acl.access_control(ROBOT, by="both", identities={"operator": ["op.lab"]})
    assert both["subjects"][0] == {"id": "operator-subject", "cert_common_names": ["op.lab"], "usernames": ["op.lab"]}
    with pytest.raises(ValueError, match="robot"):
        acl.access_control("bad/name")
    with pytest.raises(ValueError, match="unknown role"):
        acl.access_control(ROBOT, identities={"admin": ["x"]})
    # zenoh accepts the block in a configuration
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(block))


def test_cli_prints_the_block_and_the_example_is_current(capsys):
    assert acl.main(["--robot", ROBOT, "--by", "usrpwd"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == {"access_control": acl.access_control(ROBOT, by="usrpwd")}
    assert acl.main(["--robot", ROBOT, "--identity", "nope"]) == 2
    assert "ROLE=NAME" in capsys.readouterr().err
    # examples/zenoh-acl/router.json5 is what the documented command prints, and zenoh loads it
    for argv, name in ((EXAMPLE_ARGV, "router.json5"), (EXAMPLE_USRPWD_ARGV, "router-usrpwd.json5")):
        assert acl.main(argv) == 0
        assert json.loads(capsys.readouterr().out) == json.loads((EXAMPLES / name).read_text()), name
        zenoh.Config.from_file(str(EXAMPLES / name))


def test_the_example_router_runs_and_enforces(tmp_path, monkeypatch):
    """examples/zenoh-acl/router.json5 as documented: run from a folder holding certs/, via
    $CRP_ZENOH_CONFIG-style base configuration with the listen endpoint given on top."""
    certs_dir = tmp_path / "certs"
    certs_dir.mkdir()
    certs = _certificates(certs_dir)
    monkeypatch.chdir(tmp_path)
    endpoint = f"tls/localhost:{free_port()}"
    router = zenoh.open(ZenohOptions(mode="router", listen=[endpoint], config_file=str(EXAMPLES / "router.json5"))
                        .to_config())
    sessions = []
    try:
        def role(name):
            cert, key = certs[name]
            sessions.append(zenoh.open(ZenohOptions(connect=[endpoint], tls_ca=certs["ca"], tls_cert=cert, tls_key=key,
                                                    mtls=True).to_config()))
            return sessions[-1]

        executor, operator, intruder = role("executor"), role("operator"), role("intruder")
        cmd = Answerer("executor")
        executor.declare_queryable(CMD, cmd)
        assert _query_until_answered(operator, CMD, b"operator") == [b"executor"]
        assert _answers(intruder, CMD, b"intruder", DENIED_S) == []
        assert cmd.seen == [b"operator"]
        with pytest.raises(zenoh.ZError):  # no client certificate
            sessions.append(zenoh.open(ZenohOptions(connect=[endpoint], tls_ca=certs["ca"]).to_config()))
    finally:
        for session in reversed(sessions):
            session.close()
        router.close()


# -- enforcement on real sessions -----------------------------------------------------------------
def test_only_the_planner_puts_trajectories_and_only_executors_receive_them(net):
    executor, planner, operator = net.open("executor"), net.open("planner"), net.open("operator")
    rogue_executor, stranger = net.open("executor"), net.open(net.stranger())
    # a declared publisher, as `crp serve` has, declared before the subscriber: it sends only once
    # the router has told it of a matching subscriber (writer-side filtering)
    publisher = planner.declare_publisher(TRAJECTORY)
    time.sleep(0.3)
    inbox, operator_inbox, stranger_inbox = Inbox(), Inbox(), Inbox()
    executor.declare_subscriber(TRAJECTORY, inbox)
    # listeners in sessions of their own (a session delivers its own puts to itself, router or not)
    net.open("operator").declare_subscriber(TRAJECTORY, operator_inbox)
    net.open(net.stranger()).declare_subscriber(TRAJECTORY, stranger_inbox)

    def send():
        publisher.put(b"planner")
        operator.put(TRAJECTORY, b"operator")
        rogue_executor.put(TRAJECTORY, b"executor")
        stranger.put(TRAJECTORY, b"stranger")

    assert _until(lambda: b"planner" in inbox, every=send), "the planner's trajectory never reached the executor"
    send()
    time.sleep(0.5)
    assert inbox.items and set(inbox.items) == {b"planner"}, inbox.items
    assert not operator_inbox.items and not stranger_inbox.items, (operator_inbox.items, stranger_inbox.items)


def test_only_the_operator_commands_an_executor(net):
    executor, operator, planner, stranger = (net.open("executor"), net.open("operator"), net.open("planner"),
                                             net.open(net.stranger()))
    # a declared querier, declared before the queryable: it sends only once the router has told it
    # of a matching queryable (the same writer-side filtering as publishers)
    querier = operator.declare_querier(CMD, timeout=1.0)
    time.sleep(0.3)
    cmd = Answerer("executor")
    executor.declare_queryable(CMD, cmd)
    assert _until(lambda: any(r.ok is not None for r in querier.get(payload=b"operator"))), "no answer to the querier"
    assert _query_until_answered(operator, CMD, b"operator") == [b"executor"]
    assert _answers(planner, CMD, b"planner", DENIED_S) == []
    assert _answers(stranger, CMD, b"stranger", DENIED_S) == []
    assert set(cmd.seen) == {b"operator"}, cmd.seen
    # an impostor's queryable on an executor's command key never sees the operator's commands
    impostor = Answerer("impostor")
    stranger.declare_queryable(f"{BASE}/executor/ghost/cmd", impostor)
    operator.declare_subscriber(STATE, Inbox())  # unrelated traffic, keeps the router busy
    assert _answers(operator, f"{BASE}/executor/ghost/cmd", b"operator", 1.5) == []
    assert impostor.seen == []


def test_only_the_executor_publishes_state(net):
    executor, operator, stranger, planner = (net.open("executor"), net.open("operator"), net.open(net.stranger()),
                                             net.open("planner"))
    publisher = executor.declare_publisher(STATE)  # as `crp execute` has, declared first
    time.sleep(0.3)
    inbox, stranger_inbox = Inbox(), Inbox()
    operator.declare_subscriber(STATE, inbox)
    net.open(net.stranger()).declare_subscriber(STATE, stranger_inbox)

    def send():
        publisher.put(b"executor")
        stranger.put(STATE, b"stranger")
        planner.put(STATE, b"planner")

    assert _until(lambda: b"executor" in inbox, every=send), "the executor's state never reached the operator"
    send()
    time.sleep(0.5)
    assert set(inbox.items) == {b"executor"}, inbox.items
    assert stranger_inbox.items == []


def test_plan_queries_reach_the_planner_and_load_queries_come_only_from_it(net):
    planner, executor, operator, stranger = (net.open("planner"), net.open("executor"), net.open("operator"),
                                             net.open(net.stranger()))
    load_querier = planner.declare_querier(LOAD, timeout=1.0)  # declared before the queryable
    time.sleep(0.3)
    plan, load = Answerer("planner"), Answerer("executor")
    planner.declare_queryable(PLAN, plan)
    executor.declare_queryable(LOAD, load)
    assert _query_until_answered(operator, PLAN + "?ping", b"operator") == [b"planner"]
    assert _until(lambda: any(r.ok is not None for r in load_querier.get(payload=b"planner"))), "no load answer"
    assert _query_until_answered(planner, LOAD, b"planner") == [b"executor"]
    assert _answers(operator, LOAD, b"operator", DENIED_S) == []
    assert _answers(stranger, LOAD, b"stranger", DENIED_S) == []
    assert _answers(stranger, PLAN, b"stranger", DENIED_S) == []
    assert _answers(executor, PLAN, b"executor", DENIED_S) == []
    assert set(plan.seen) == {b"operator"} and set(load.seen) == {b"planner"}, (plan.seen, load.seen)


def test_liveliness_tokens_are_seen_and_cannot_be_forged(net):
    executor, operator, stranger, planner = (net.open("executor"), net.open("operator"), net.open(net.stranger()),
                                             net.open("planner"))
    seen, stranger_seen, planner_seen = Inbox(), Inbox(), Inbox()
    operator.liveliness().declare_subscriber(f"{BASE}/executor/*", lambda s: seen.items.append(str(s.key_expr)))
    planner.liveliness().declare_subscriber(f"{BASE}/executor/*", lambda s: planner_seen.items.append(str(s.key_expr)))
    net.open(net.stranger()).liveliness().declare_subscriber(
        f"{BASE}/executor/*", lambda s: stranger_seen.items.append(str(s.key_expr)))
    tokens = [executor.liveliness().declare_token(TOKEN),  # kept: a dropped token is undeclared
              stranger.liveliness().declare_token(f"{BASE}/executor/ghost"),
              planner.liveliness().declare_token(f"{BASE}/planner/svc1"),
              stranger.liveliness().declare_token(f"{BASE}/planner/ghost"),
              executor.liveliness().declare_token(f"{BASE}/planner/ghost2")]  # the executor is no planner

    def alive(session, what="executor"):
        return sorted(str(r.ok.key_expr) for r in session.liveliness().get(f"{BASE}/{what}/*", timeout=1.0)
                      if r.ok is not None)

    assert _until(lambda: alive(operator) == [TOKEN]), alive(operator)
    assert _until(lambda: alive(operator, "planner") == [f"{BASE}/planner/svc1"]), alive(operator, "planner")
    planner_query = net.open("planner")  # no liveliness subscriber in this session
    assert _until(lambda: alive(planner_query) == [TOKEN]), alive(planner_query)
    time.sleep(0.3)
    # the ghost tokens never show (a liveliness get on a loaded machine may come back empty: retry)
    assert _until(lambda: alive(operator) == [TOKEN]), alive(operator)
    assert _until(lambda: alive(operator, "planner") == [f"{BASE}/planner/svc1"]), alive(operator, "planner")
    assert alive(net.open(net.stranger())) == []  # another session: its own tokens a session sees locally
    assert _until(lambda: TOKEN in seen.items) and set(seen.items) == {TOKEN}, seen.items
    assert _until(lambda: TOKEN in planner_seen.items) and set(planner_seen.items) == {TOKEN}, planner_seen.items
    assert stranger_seen.items == []
    for token in tokens:
        token.undeclare()
    assert _until(lambda: alive(operator) == [] and alive(operator, "planner") == []), \
        "a token outlived its undeclaration"


def test_identities_without_a_role_cannot_connect_or_do_nothing(net):
    # no credentials at all: the router refuses the session (mTLS: no client certificate;
    # usrpwd: no user); a wrong password is refused as well
    with pytest.raises(zenoh.ZError):
        net.open(None)
    if net.kind == "usrpwd":
        with pytest.raises(zenoh.ZError):
            zenoh.open(net.options("operator", password="wrong").to_config())
    # the same client configuration with the right identity connects and is served
    executor, operator = net.open("executor"), net.open("operator")
    executor.declare_queryable(CMD, Answerer("executor"))
    assert _query_until_answered(operator, CMD, b"status") == [b"executor"]
