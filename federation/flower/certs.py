"""TLS certificates and SuperNode keys for a Flower deployment.

:func:`make_tls` writes a self-signed CA and a server certificate signed by
it for the addresses the SuperLink listens on (by default 127.0.0.1 and
localhost); the SuperLink gets ``ca.crt``, ``server.pem`` and
``server.key``, the SuperNodes and the ``flwr`` CLI only ``ca.crt``.
:func:`make_node_key` writes one SuperNode's authentication key pair (EC
P-384, both in OpenSSH form: the private key for ``flower-supernode
--auth-supernode-private-key``, the public key for ``flwr supernode
register``; ``ssh-keygen -t ecdsa -b 384 -N ""`` makes the same).

For machines other than this one, pass their addresses as ``hosts`` (IPs
or DNS names) so the server certificate matches the address the nodes dial.
"""

from __future__ import annotations

import datetime
import ipaddress
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from learning.checkpoint import atomic_file

__all__ = ["make_tls", "make_node_key"]


def _write(path: Path, data: bytes, private: bool = False) -> None:
    """No half-written key or certificate is left behind; a private key is never readable by others."""
    with atomic_file(path, private=private) as f:
        f.write(data)


def _pem_key(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def make_tls(out_dir, hosts: Sequence[str] = ("127.0.0.1", "localhost"), days: int = 2) -> dict[str, Path]:
    """A CA and a server certificate for ``hosts``; returns the paths {ca, cert, key}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    valid_from, valid_to = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=int(days))
    ca_key = ec.generate_private_key(ec.SECP384R1())
    ca_name = _name("SkyFed federation CA")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(valid_from).not_valid_after(valid_to)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    names = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP384R1())
    cert = (x509.CertificateBuilder().subject_name(_name(str(hosts[0]))).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(valid_from).not_valid_after(valid_to)
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    paths = {"ca": out / "ca.crt", "cert": out / "server.pem", "key": out / "server.key"}
    _write(paths["ca"], ca.public_bytes(serialization.Encoding.PEM))
    _write(paths["cert"], cert.public_bytes(serialization.Encoding.PEM))
    _write(paths["key"], _pem_key(key), private=True)
    _write(out / "ca.key", _pem_key(ca_key), private=True)
    return paths


def make_node_key(out_dir, name: str) -> dict[str, Path]:
    """One SuperNode's key pair: {private: NAME.key, public: NAME.pub} (OpenSSH formats)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP384R1())
    paths = {"private": out / f"{name}.key", "public": out / f"{name}.pub"}
    _write(paths["private"], key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.OpenSSH,
                                               serialization.NoEncryption()), private=True)
    _write(paths["public"], key.public_key().public_bytes(serialization.Encoding.OpenSSH,
                                                          serialization.PublicFormat.OpenSSH))
    return paths
