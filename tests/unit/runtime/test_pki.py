"""corral.pki: a CA and one certificate per process, keys readable by the owner only."""

from __future__ import annotations

import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec

from corral.pki import Pki, common_name, ensure_pki, issue, main, run_names


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_every_process_gets_a_certificate_signed_by_the_ca_with_its_name(tmp_path: Path) -> None:
    names = run_names([1, 2, 3])
    pki = ensure_pki(tmp_path, names)
    ca = _cert(pki.ca)
    assert pki.missing(names) == []
    for n in names:
        cert = _cert(pki.cert(n))
        cert.verify_directly_issued_by(ca)  # raises if the signature or issuer is wrong
        assert common_name(pki.cert(n)) == n
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_keys_are_0600_and_match_their_certificates(tmp_path: Path) -> None:
    pki = ensure_pki(tmp_path, ["agent-3", "router"])
    from cryptography.hazmat.primitives import serialization

    for n in ("agent-3", "router", "ca"):
        mode = stat.S_IMODE(pki.key(n).stat().st_mode)
        assert mode == 0o600, oct(mode)
    for n in ("agent-3", "router"):
        key = serialization.load_pem_private_key(pki.key(n).read_bytes(), None)
        assert isinstance(key, ec.EllipticCurvePrivateKey)
        assert key.public_key().public_numbers() == _cert(pki.cert(n)).public_key().public_numbers()


def test_reissuing_over_a_wider_file_narrows_it_to_0600(tmp_path: Path) -> None:
    pki = ensure_pki(tmp_path, ["world"])
    pki.key("world").chmod(0o644)
    issue(pki, "world")
    assert stat.S_IMODE(pki.key("world").stat().st_mode) == 0o600


def test_router_certificate_names_the_addresses_clients_dial(tmp_path: Path) -> None:
    pki = ensure_pki(tmp_path, ["router", "agent-1"], router_hosts=("localhost", "127.0.0.1", "10.231.0.1"))
    san = _cert(pki.cert("router")).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(san.get_values_for_type(x509.IPAddress)) == {ipaddress.ip_address("127.0.0.1"),
                                                             ipaddress.ip_address("10.231.0.1")}
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    agent_san = _cert(pki.cert("agent-1")).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert agent_san.get_values_for_type(x509.IPAddress) == []


def test_missing_names_what_a_run_lacks(tmp_path: Path) -> None:
    pki = ensure_pki(tmp_path, ["world"])
    assert pki.missing(["world", "agent-9"]) == [str(pki.cert("agent-9")), str(pki.key("agent-9"))]
    assert Pki(tmp_path / "nothing").missing(["world"])[0].endswith("ca.crt")


def test_cli_issues_per_host_certificates_with_one_ca(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(tmp_path), "--init", "--name", "router-a", "--host", "10.231.0.1", "--followers", "1,2"]) == 0
    ca1 = tmp_path.joinpath("ca.crt").read_bytes()
    assert main([str(tmp_path), "--name", "router-b", "--host", "10.231.0.2"]) == 0  # same CA, no --init
    assert tmp_path.joinpath("ca.crt").read_bytes() == ca1
    ca = _cert(tmp_path / "ca.crt")
    for n in ("router-a", "router-b", "agent-1", "agent-2"):
        _cert(tmp_path / f"{n}.crt").verify_directly_issued_by(ca)
    san_b = _cert(tmp_path / "router-b.crt").extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert ipaddress.ip_address("10.231.0.2") in san_b.get_values_for_type(x509.IPAddress)
    assert main([str(tmp_path), "--followers", "x"]) == 2
