"""Certificates for a secure run: one CA, one certificate and key per process.

``corral run --secure`` generates (or, with ``--pki DIR``, takes) a small PKI in
``DIR/pki/``::

    ca.crt                  the run's certificate authority (its key ca.key stays with whoever issues)
    <proc>.crt, <proc>.key  one per process: agent-<id>, world, leaders, recorder, launcher, router

Every certificate's subject common name is its process name: the router's access
control (:mod:`runtime.acl`) identifies a client by it.  The router's
certificate also names the addresses clients reach it by (``localhost``,
``127.0.0.1`` and any ``hosts`` given), so a client verifies that it connects to
*the* router (``verify_name_on_connect``).  Keys are ECDSA P-256 (PKCS#8 PEM),
written with mode 0600; certificates are valid for ``days`` days.

Several hosts share one CA: ``corral pki DIR --name router-a --host 10.0.0.1 ...`` issues
what each host needs, and only ``ca.crt`` and that host's own files travel there.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["Pki", "ensure_pki", "issue", "init_ca", "common_name", "run_names", "main"]

CA = "ca"
DAYS = 30  # a run's PKI is short-lived; a deployment passes --days
ROUTER_HOSTS = ("localhost", "127.0.0.1")


@dataclass(frozen=True)
class Pki:
    """Where the files of a PKI directory are."""

    dir: Path

    @property
    def ca(self) -> Path:
        return self.dir / f"{CA}.crt"

    def cert(self, name: str) -> Path:
        return self.dir / f"{name}.crt"

    def key(self, name: str) -> Path:
        return self.dir / f"{name}.key"

    def missing(self, names: list[str] | tuple[str, ...]) -> list[str]:
        """Files a run with processes ``names`` needs that are not there."""
        want = [self.ca] + [p for n in names for p in (self.cert(n), self.key(n))]
        return [str(p) for p in want if not p.is_file()]


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable by the owner only (created 0600, never wider)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # an existing file keeps its mode through O_TRUNC


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn), x509.NameAttribute(NameOID.ORGANIZATION_NAME,
                                                                                      "corral")])


def init_ca(pki: Pki, days: int = DAYS) -> None:
    """Create ``ca.key`` and the self-signed ``ca.crt`` (replacing any there)."""
    pki.dir.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name("corral run CA")).issuer_name(_name("corral run CA"))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    _write_private(pki.key(CA), _key_pem(key))
    pki.ca.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _san(name: str, hosts: tuple[str, ...]) -> x509.SubjectAlternativeName:
    entries: list[x509.GeneralName] = [x509.DNSName(name)]
    for h in hosts:
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            entries.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(entries)


def issue(pki: Pki, name: str, hosts: tuple[str, ...] = (), days: int = DAYS) -> None:
    """Issue ``<name>.crt``/``<name>.key`` signed by the CA of ``pki`` (common name ``name``;
    ``hosts``: the addresses and DNS names it may be reached by, for a server such as the router)."""
    ca_key = serialization.load_pem_private_key(pki.key(CA).read_bytes(), None)
    ca_cert = x509.load_pem_x509_certificate(pki.ca.read_bytes())
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            # every process is a TLS client of a router; routers are servers (and clients of other routers)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH, ExtendedKeyUsageOID.SERVER_AUTH]),
                           critical=False)
            .add_extension(_san(name, hosts), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))  # type: ignore[arg-type]
    _write_private(pki.key(name), _key_pem(key))
    pki.cert(name).write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def common_name(cert_path: Path | str) -> str:
    """The subject common name of a PEM certificate (what the router's ACL matches)."""
    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


def run_names(follower_ids: list[int]) -> list[str]:
    """The process names of a run on one host (each gets a certificate)."""
    return [f"agent-{i}" for i in follower_ids] + ["world", "leaders", "recorder", "launcher", "router"]


def ensure_pki(folder: Path, names: list[str], router_hosts: tuple[str, ...] = ROUTER_HOSTS,
               days: int = DAYS) -> Pki:
    """A fresh CA and a certificate for every name in ``folder`` (the router's names ``router_hosts``)."""
    pki = Pki(Path(folder))
    init_ca(pki, days)
    for n in names:
        issue(pki, n, router_hosts if n.startswith("router") else (), days)
    return pki


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="corral pki", description="Issue the CA and process certificates of a "
                                "secure corral deployment (see docs/security.md).")
    p.add_argument("dir", help="PKI directory (ca.crt, ca.key, <name>.crt, <name>.key)")
    p.add_argument("--init", action="store_true", help="create a new CA (replaces ca.crt/ca.key)")
    p.add_argument("--name", action="append", default=[], help="process name to issue a certificate for "
                   "(repeatable; e.g. agent-3, world, leaders, recorder, launcher, router-a)")
    p.add_argument("--followers", default="", help="comma-separated follower ids: issue agent-<id> for each")
    p.add_argument("--host", action="append", default=[], help="address or DNS name of the routers issued here "
                   "(repeatable; localhost and 127.0.0.1 are always included)")
    p.add_argument("--days", type=int, default=DAYS)
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    pki = Pki(Path(args.dir))
    if args.init or not pki.ca.is_file():
        init_ca(pki, args.days)
        print(f"CA: {pki.ca}")
    if not pki.key(CA).is_file():
        print(f"corral pki: {pki.key(CA)}: the CA key is needed to issue certificates", file=sys.stderr)
        return 2
    try:
        names = list(args.name) + [f"agent-{int(i)}" for i in args.followers.split(",") if i.strip()]
    except ValueError:
        print(f"corral pki: --followers: {args.followers!r}: not a list of integers", file=sys.stderr)
        return 2
    hosts = tuple(dict.fromkeys(ROUTER_HOSTS + tuple(args.host)))
    for n in names:
        issue(pki, n, hosts if n.startswith("router") else (), args.days)
        print(f"{n}: {pki.cert(n)} {pki.key(n)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
