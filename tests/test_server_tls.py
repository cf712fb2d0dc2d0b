"""HTTPS and WSS with a certificate made in the test; CORS for the origins given."""

from __future__ import annotations

import asyncio
import datetime
import ipaddress
import ssl

import httpx
import msgpack
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from websockets.asyncio.client import connect

from evac.cli import main
from evac.server.config import ServerConfig
from evac.server.launch import BackgroundServer, build_service
from server_oracle import keys_path, register

POSE = {"type": "pose", "seq": 1, "timestamp": 0, "position": [3.0, 7.0, 1.6], "orientation": [0.5, -0.5, 0.5, -0.5]}


def self_signed(folder) -> tuple:
    """A certificate for 127.0.0.1 (its own CA) and its key, as PEM files."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "evac test")])
    now = datetime.datetime.now(datetime.timezone.utc)
    certificate = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
                   .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=1))
                   .not_valid_after(now + datetime.timedelta(days=1))
                   .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                                  critical=False)
                   .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
                   .sign(key, hashes.SHA256()))
    certfile, keyfile = folder / "cert.pem", folder / "key.pem"
    certfile.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    keyfile.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                          serialization.NoEncryption()))
    return certfile, keyfile


def test_https_and_wss_with_a_certificate_and_cors_for_the_given_origins(small_yaml, tmp_path):
    certfile, keyfile = self_signed(tmp_path)
    config = ServerConfig(floorplan=small_yaml, keys_file=keys_path(), certfile=certfile, keyfile=keyfile,
                          cors_origins=("https://app.example.org", "https://ops.example.org"))
    with BackgroundServer(build_service(config)) as url:
        assert url.startswith("https://")
        with httpx.Client(base_url=url, verify=ssl.create_default_context(cafile=str(certfile))) as https:
            headers = register(https)
            assert https.post("/v1/poses", headers=headers, json=POSE).status_code == 200
            preflight = https.options("/v1/poses", headers={"Origin": "https://ops.example.org",
                                                            "Access-Control-Request-Method": "POST",
                                                            "Access-Control-Request-Headers": "authorization"})
            assert preflight.headers["access-control-allow-origin"] == "https://ops.example.org"
            other = https.get("/healthz", headers={"Origin": "https://evil.example.org"})
            assert "access-control-allow-origin" not in other.headers
        with pytest.raises(httpx.HTTPError):  # the certificate is checked: unknown to the default trust store
            httpx.get(url + "/healthz")
        with pytest.raises(httpx.HTTPError):  # no plain HTTP on the TLS port
            httpx.get(url.replace("https", "http") + "/healthz")

        async def over_wss() -> dict:
            context = ssl.create_default_context(cafile=str(certfile))
            async with connect(url.replace("https", "wss") + "/v1/stream", ssl=context, additional_headers=headers) as ws:
                await ws.send(msgpack.packb(POSE))
                return msgpack.unpackb(await asyncio.wait_for(ws.recv(), 10))

        assert asyncio.run(over_wss())["type"] == "reply"


def test_serve_refuses_a_certificate_without_its_key(small_yaml, tmp_path, capsys):
    certfile, _ = self_signed(tmp_path)
    base = ["serve", "--floorplan", str(small_yaml), "--state", str(tmp_path / "state")]
    assert main(base + ["--certfile", str(certfile)]) == 2
    assert "--certfile and --keyfile go together" in capsys.readouterr().err
    assert main(base + ["--certfile", str(certfile), "--keyfile", str(certfile)]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "cannot load the certificate" in error
