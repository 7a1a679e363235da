"""Zenoh over TLS with mutual authentication: the configuration documented in docs/SECURITY.md.

Certificates are made at test time: a lab CA, a server certificate for the controller (SAN
127.0.0.1 and localhost), a client certificate for the console; and an intruder's CA and
certificate. With Python's ``cryptography`` when installed, else the ``openssl`` command.

A real ``phri controller --zenoh-config controller.json5`` listens on tls/127.0.0.1:PORT only.
The console (this test, with the CA and its client certificate) connects, is seen by the
controller, starts a trial and receives the state frames. A client without the lab's CA, with
another CA, without a client certificate, with an intruder's certificate, or over plain TCP
cannot connect at all.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from data.wire.keys import Keys
from tests.helpers_zenoh import (
    STARTUP_TIMEOUT,
    Collector,
    Proc,
    call,
    free_ports,
    unique_rig,
    wait_alive,
)

# --------------------------------------------------------------------------------------------
# Certificates
# --------------------------------------------------------------------------------------------


def _make_with_cryptography(d: Path, server_ip: str) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def save(name: str, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> None:
        (d / f"{name}.key").write_bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )
        (d / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))

    def builder(subject: str, issuer: x509.Name, key: ec.EllipticCurvePrivateKey):
        return (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
            .issuer_name(issuer)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
        )

    def ca(name: str, cn: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
        key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])
        cert = (
            builder(cn, subject, key)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .sign(key, hashes.SHA256())
        )
        save(name, key, cert)
        return key, cert

    def leaf(name: str, ca_key, ca_cert, server: bool) -> None:
        key = ec.generate_private_key(ec.SECP256R1())
        names: list[x509.GeneralName] = [x509.DNSName("localhost" if server else name)]
        if server:
            names.append(x509.IPAddress(ipaddress.ip_address(server_ip)))
        usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
        cert = (
            builder(name, ca_cert.subject, key)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        save(name, key, cert)

    ca_key, ca_cert = ca("ca", "phri lab CA")
    leaf("controller", ca_key, ca_cert, server=True)
    leaf("console", ca_key, ca_cert, server=False)
    rogue_key, rogue_cert = ca("rogue-ca", "someone else's CA")
    leaf("intruder", rogue_key, rogue_cert, server=False)


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _make_with_openssl(d: Path, server_ip: str) -> None:
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    for name, cn in (("ca", "phri lab CA"), ("rogue-ca", "someone else's CA")):
        _openssl("req", "-x509", *ec, "-keyout", f"{name}.key", "-out", f"{name}.pem",
                 "-days", "1", "-subj", f"/CN={cn}", cwd=d)  # fmt: skip
    leaves = (
        ("controller", "ca", "serverAuth", f"DNS:localhost,IP:{server_ip}"),
        ("console", "ca", "clientAuth", "DNS:console"),
        ("intruder", "rogue-ca", "clientAuth", "DNS:intruder"),
    )
    for name, ca, usage, san in leaves:
        (d / f"{name}.ext").write_text(
            f"basicConstraints=critical,CA:FALSE\nextendedKeyUsage={usage}\nsubjectAltName={san}\n"
        )
        _openssl("req", "-new", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr",
                 "-subj", f"/CN={name}", cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
                 "-CAcreateserial", "-days", "1", "-extfile", f"{name}.ext", "-out", f"{name}.pem",
                 cwd=d)  # fmt: skip


def make_certificates(d: Path, how: str = "auto", server_ip: str = "127.0.0.1") -> str:
    """Write the lab's and an intruder's certificates into `d` (the server's, controller.pem,
    for localhost and `server_ip`); returns the tool used."""
    d.mkdir(parents=True, exist_ok=True)
    if how in ("auto", "cryptography"):
        try:
            import cryptography  # noqa: F401
        except ImportError:
            if how == "cryptography":
                pytest.skip("Python's cryptography package is not installed")
        else:
            _make_with_cryptography(d, server_ip)
            return "cryptography"
    if shutil.which("openssl") is None:
        pytest.skip("neither Python's cryptography package nor the openssl command is available")
    _make_with_openssl(d, server_ip)
    return "openssl"


# --------------------------------------------------------------------------------------------
# The configurations of docs/SECURITY.md
# --------------------------------------------------------------------------------------------


def controller_config(certs: Path, listen: str) -> dict:
    """The controller: TLS only, on one address, clients must show a lab certificate."""
    return {
        "mode": "peer",
        "listen": {"endpoints": [listen]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": str(certs / "ca.pem"),
                    "listen_private_key": str(certs / "controller.key"),
                    "listen_certificate": str(certs / "controller.pem"),
                    "enable_mtls": True,
                    "close_link_on_expiration": True,
                },
            }
        },
    }


def client_config(
    certs: Path,
    connect: str,
    ca: str | None = "ca",
    cert: str | None = "console",
    mode: str = "client",
) -> dict:
    """A console (or driver) connecting to the controller; ca/cert name the files to use."""
    tls: dict = {"enable_mtls": True, "verify_name_on_connect": True}
    if ca:
        tls["root_ca_certificate"] = str(certs / f"{ca}.pem")
    if cert:
        tls["connect_private_key"] = str(certs / f"{cert}.key")
        tls["connect_certificate"] = str(certs / f"{cert}.pem")
    return {
        "mode": mode,
        "connect": {"endpoints": [connect]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"protocols": ["tls"], "tls": tls}},
    }


def open_json(cfg: dict) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def refused(cfg: dict) -> str:
    """The error of a client that must not get in (AssertionError if it does)."""
    try:
        s = open_json(cfg)
    except zenoh.ZError as exc:
        return str(exc)
    s.close()
    raise AssertionError(f"a client got in with {json.dumps(cfg['transport'])}")


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    d = tmp_path_factory.mktemp("certs")
    return d, make_certificates(d)


@pytest.fixture(scope="module")
def tls_controller(
    certs: tuple[Path, str], tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Keys, str, Path]]:
    d, _ = certs
    tmp = tmp_path_factory.mktemp("tls")
    (port,) = free_ports(1)
    endpoint = f"tls/127.0.0.1:{port}"
    cfg = tmp / "controller.json5"
    cfg.write_text(json.dumps(controller_config(d, endpoint), indent=2))
    keys = Keys(unique_rig("tls"))
    proc = Proc(
        [
            sys.executable,
            "-m",
            "phri",
            "controller",
            "--rig",
            keys.rig,
            "--strategy",
            "fla",
            "--zenoh-config",
            str(cfg),
        ],  # fmt: skip
        tmp / "controller.log",
    )
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT
        while True:  # a client's open fails until the controller listens
            assert proc.popen.poll() is None, proc.output()
            try:
                session = open_json(client_config(d, endpoint))
                break
            except zenoh.ZError:
                assert time.monotonic() < deadline, proc.output()
                time.sleep(0.2)
        try:
            wait_alive(session, keys.controller_alive, proc)  # its node is up, over TLS
        finally:
            session.close()
        yield keys, endpoint, d
        assert proc.popen.poll() is None, proc.output()
    finally:
        proc.stop()


def test_console_with_the_lab_certificate_runs_a_trial(
    tls_controller: tuple[Keys, str, Path],
) -> None:
    keys, endpoint, d = tls_controller
    session = open_json(client_config(d, endpoint))
    collector = Collector(session, keys)
    token = session.liveliness().declare_token(keys.console_alive)
    try:
        deadline = time.monotonic() + 30
        while not call(session, keys, "status").status.console_present:  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the controller never saw the console over TLS"
            time.sleep(0.1)
        assert call(session, keys, "force_source", json.dumps({"kind": "none"})).ok
        rep = call(session, keys, "start")
        assert rep.ok, rep.error
        time.sleep(1.0)
        assert call(session, keys, "stop").ok
        frames, _ = collector.snapshot()
        running = [f for f in frames if f.trial_state == "running"]
        assert len(running) > 80 and not collector.errors
    finally:
        token.undeclare()
        collector.close()
        session.close()


@pytest.mark.parametrize(
    "who, overrides",
    [
        ("no CA (the system's web roots)", {"ca": None}),
        ("another CA", {"ca": "rogue-ca"}),
        ("no client certificate", {"cert": None}),
        ("an intruder's certificate", {"cert": "intruder"}),
        ("an intruder with its own CA", {"ca": "rogue-ca", "cert": "intruder"}),
    ],
)
def test_clients_without_the_lab_credentials_cannot_connect(
    tls_controller: tuple[Keys, str, Path], who: str, overrides: dict
) -> None:
    _, endpoint, d = tls_controller
    assert "Unable to connect" in refused(client_config(d, endpoint, **overrides)), who


def test_plain_tcp_is_not_served(tls_controller: tuple[Keys, str, Path]) -> None:
    keys, endpoint, d = tls_controller
    tcp = endpoint.replace("tls/", "tcp/")
    plain = {
        "mode": "client",
        "connect": {"endpoints": [tcp]},
        "scouting": {"multicast": {"enabled": False}},
    }
    assert "Unable to connect" in refused(plain)
    # A peer (which does not fail on open) gets nothing either.
    peer = open_json({**plain, "mode": "peer"})
    try:
        got: list[int] = []
        sub = peer.declare_subscriber(keys.state, lambda s: got.append(1))
        time.sleep(1.0)
        sub.undeclare()
        assert got == []
    finally:
        peer.close()


def test_openssl_certificates_work_too(tmp_path: Path) -> None:
    """The openssl path of make_certificates gives certificates Zenoh accepts (in-process)."""
    if shutil.which("openssl") is None:
        pytest.skip("no openssl command")
    make_certificates(tmp_path, "openssl")
    (port,) = free_ports(1)
    endpoint = f"tls/127.0.0.1:{port}"
    server = open_json(controller_config(tmp_path, endpoint))
    try:
        pub = server.declare_publisher("phri/test/tls")
        client = open_json(client_config(tmp_path, endpoint))
        got: list[bytes] = []
        sub = client.declare_subscriber("phri/test/tls", lambda s: got.append(s.payload.to_bytes()))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            pub.put(b"frame")
            time.sleep(0.05)
        sub.undeclare()
        client.close()
        assert got and got[0] == b"frame"
        assert "Unable to connect" in refused(client_config(tmp_path, endpoint, cert="intruder"))
    finally:
        server.close()
