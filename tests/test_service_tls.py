"""Service, executor and client over zenoh mutual TLS on loopback, with a throwaway CA and
certificate generated here; a client without a certificate gets nothing."""

import pytest

from planner.auth import throwaway_keys
from planner.client import PlanClient, StateWatcher
from planner.service.certs import throwaway_certificates
from planner.service.config import ZenohOptions
from planner.service.procs import free_port, start_executor, start_service

KEYS = throwaway_keys()


def make_certificates(directory):
    """CA + one leaf certificate for localhost/127.0.0.1 usable as server and client."""
    certs = throwaway_certificates(directory, ("localhost",), "crp throwaway test CA")
    return {"ca": certs["ca"], "cert": certs["localhost"][0], "key": certs["localhost"][1]}


def test_plan_publish_and_execute_over_mutual_tls(tmp_path):
    certs = make_certificates(tmp_path)
    endpoint = f"tls/localhost:{free_port()}"
    tls = ["--tls-ca", certs["ca"], "--tls-cert", certs["cert"], "--tls-key", certs["key"], "--mtls"]
    service = start_service([endpoint], keys_dir=KEYS.directory, extra=tls, mode="router")  # routes executor <-> client
    executor = None
    try:
        assert service.wait_stderr("ready:", 120), service.stderr()
        executor = start_executor([endpoint], log=str(tmp_path / "ex.log"), executor_id="tls1", keys_dir=KEYS.directory,
                                  extra=tls + ["--state-every", "50"])
        assert executor.wait_stderr("ready:", 60), executor.stderr()
        options = ZenohOptions(connect=[endpoint], tls_ca=certs["ca"], tls_cert=certs["cert"], tls_key=certs["key"],
                               mtls=True)
        with PlanClient(options=options, timeout_s=30, credentials=KEYS.operator) as client:
            client.wait_for_service("seed001-tdcr", 30)
            watch = StateWatcher(client, "seed001-tdcr", "tls1")
            assert watch.wait_for(lambda m: True, 20)
            request = {"robot": "seed001-tdcr", "model": "cc",
                       "path": {"type": "line", "start": [0, 0], "end": [0.02, 0]}, "waypoints": 11}
            reply = client.plan(request, publish=True)
            assert reply.data["published"] and reply.data["delivery"]["executor"] == "tls1", reply.data["delivery"]
            accepted = watch.wait_for(lambda m: m.get("event") and m["event"].get("id") == reply.id, 10)
            assert accepted and accepted["event"]["type"] == "accepted", watch.messages[-3:]
            watch.close()
        # a peer without a client certificate is refused by the mTLS listener
        from planner.errors import RequestError

        bare = ZenohOptions(connect=[endpoint], tls_ca=certs["ca"])
        with pytest.raises(RequestError, match="cannot open a session"):
            PlanClient(options=bare, timeout_s=3)
    finally:
        if executor is not None:
            executor.stop()
        service.stop()


def test_tls_options_fail_clearly(tmp_path):
    from planner.errors import RequestError

    with pytest.raises(RequestError, match="--tls-ca"):
        ZenohOptions(connect=["tls/localhost:7447"]).check()
    with pytest.raises(RequestError, match="--tls-cert and --tls-key"):
        ZenohOptions(listen=["tls/localhost:7447"], tls_ca=__file__).check()
    with pytest.raises(RequestError, match="no such file"):
        ZenohOptions(tls_ca=str(tmp_path / "missing.pem")).check()
    with pytest.raises(RequestError, match="PROTO/HOST:PORT"):
        ZenohOptions(listen=["127.0.0.1:7447"]).check()
