"""A test certificate authority for agents on several hosts: TLS with mutual authentication.

Agents that listen off loopback speak TLS, and each end of a link proves who it
is with a certificate signed by the formation's CA (Zenoh's ``enable_mtls``): a
process without such a certificate cannot open a link, so nothing it sends
reaches any agent. :func:`make_test_ca` writes, into one folder::

    ca.pem                 the CA's certificate (every host needs it)
    ca.key                 the CA's private key (keep it on the machine that signs)
    <name>.pem, <name>.key one certificate and key per host, with the host's
                           addresses and names as subject alternative names

``formation-agents certificates DIR --host NAME=ADDR[,ADDR...]`` calls it from
the command line. The keys are ECDSA P-256, valid for ``days`` days: good for a
laboratory and for tests; a fleet should take its certificates from its own PKI.

>>> import tempfile
>>> folder = make_test_ca(tempfile.mkdtemp(), {"alpha": ["127.0.0.1"]})
>>> sorted(p.name for p in folder.iterdir())
['alpha.key', 'alpha.pem', 'ca.key', 'ca.pem']
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..errors import FormationError

CA_CERTIFICATE = "ca.pem"
CA_KEY = "ca.key"


class CertificateError(FormationError):
    """A TLS folder lacks a file, or a host's certificate cannot be made."""


@dataclass(frozen=True)
class HostCertificate:
    """What one host's agents need for mutual TLS: the CA's certificate, its own certificate and key (PEM files)."""

    ca: Path
    certificate: Path
    key: Path

    @classmethod
    def in_folder(cls, folder: str | Path, host: str) -> "HostCertificate":
        """``ca.pem``, ``<host>.pem`` and ``<host>.key`` of ``folder``.

        Raises:
            CertificateError: a file is missing (the message names it and how to make it).
        """
        folder = Path(folder)
        found = cls(folder / CA_CERTIFICATE, folder / f"{host}.pem", folder / f"{host}.key")
        for path in (found.ca, found.certificate, found.key):
            if not path.is_file():
                raise CertificateError(
                    f"TLS folder {folder}: no {path.name}; make one with "
                    f"`formation-agents certificates {folder} --host {host}=ADDRESS`"
                )
        return found


def make_test_ca(folder: str | Path, hosts: Mapping[str, Sequence[str]], *, days: int = 30) -> Path:
    """Write a CA and one certificate per host into ``folder`` (created if needed); the folder.

    Args:
        folder: where the PEM files go (an existing CA there is reused, so hosts can be added).
        hosts: host name → its addresses (IPs or DNS names), its certificate's subject alternative names.
        days: validity of new certificates.

    Raises:
        CertificateError: a host has no address, or a name is not usable as a file name.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    until = now + datetime.timedelta(days=days)

    def write_key(path: Path, key) -> None:
        pem = key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # a private key is for its owner only
        with os.fdopen(fd, "wb") as handle:
            handle.write(pem)

    ca_cert_path, ca_key_path = folder / CA_CERTIFICATE, folder / CA_KEY
    if ca_cert_path.is_file() and ca_key_path.is_file():
        ca_cert = x509.load_pem_x509_certificate(ca_cert_path.read_bytes())
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), password=None)
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "formation agents test CA")])
        ca_cert = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
            )
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        write_key(ca_key_path, ca_key)
        ca_cert_path.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))

    for host, addresses in hosts.items():
        if not host or os.sep in host or host.startswith(".") or host == "ca":
            raise CertificateError(f"host name {host!r} cannot name its certificate's files")
        if not addresses:
            raise CertificateError(f"host {host!r} needs at least one address for its certificate")
        names = []
        for address in addresses:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(address)))
            except ValueError:
                names.append(x509.DNSName(address))
        key = ec.generate_private_key(ec.SECP256R1())
        certificate = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)]))
            .issuer_name(ca_cert.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            # both ends of a mutually authenticated link: each is a server to one peer and a client to another
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()), critical=False
            )
            .sign(ca_key, hashes.SHA256())
        )
        write_key(folder / f"{host}.key", key)
        (folder / f"{host}.pem").write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    return folder
