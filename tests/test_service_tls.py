"""Service, executor and client over zenoh mutual TLS on loopback, with a throwaway CA and
certificate generated here; a client without a certificate gets nothing."""

import datetime
import ipaddress

import pytest

from planner.auth import throwaway_keys
from planner.client import PlanClient, StateWatcher
from planner.service.config import ZenohOptions
from planner.service.procs import free_port, start_executor, start_service

x509 = pytest.importorskip("cryptography.x509", reason="the cryptography package makes the test certificates")
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402

KEYS = throwaway_keys()


def _write_key(key, path):
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))


def make_certificates(directory):
    """CA + one leaf certificate for localhost/127.0.0.1 usable as server and client."""
    now = datetime.datetime.now(datetime.timezone.utc)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "crp throwaway test CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(hours=1))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    leaf_key = ec.generate_private_key(ec.SECP256R1())
    leaf = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
            .issuer_name(ca_name).public_key(leaf_key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(hours=1))
            .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                        x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(ca_key, hashes.SHA256()))
    (directory / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    (directory / "cert.pem").write_bytes(leaf.public_bytes(serialization.Encoding.PEM))
    _write_key(leaf_key, directory / "key.pem")
    return {k: str(directory / f"{k}.pem") for k in ("ca", "cert", "key")}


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
            request = {"robot": "seed001-tdcr", "model": "cc", "path": {"type": "line", "start": [0, 0], "end": [0.02, 0]},
                       "waypoints": 11}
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
