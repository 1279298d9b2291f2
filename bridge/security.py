"""An authenticated bus: TLS with mutual authentication on every link, and an
access-control list at the bus host so that only the ground station may
publish ``command``, only the planner ``guidance``, and only the ground
station's own CLI identity ("pilot") reaches the takeover queryables.

`make_certificates` (``panelnav certs DIR``) writes a CA and one certificate
per role, the role in the certificate's common name: that name is what the
access-control rules match. Every process of a secured chain is started with
``--secure DIR``; the embedded default stays zero-configuration.

Why the rules sit at the bus host (the vehicle or the bridge, the one
process that listens): on a secured bus it runs as a Zenoh router and every
other process as its client, so every message crosses the host, and a
session without a certificate from this CA cannot connect at all.
"""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from bridge.keys import IDENTITIES, PILOT_VERBS, PUBLISHERS, key_pattern

ROLES = IDENTITIES
HOST_NAMES = ("localhost", "vehicle", "bridge")  # names the bus host answers to (compose services)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "panelnav"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(key: ec.EllipticCurvePrivateKey, path: Path) -> None:
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))
    path.chmod(0o600)


def make_certificates(directory: str | Path, days: int = 365, roles: tuple[str, ...] = ROLES) -> list[Path]:
    """A CA (``ca.pem``, ``ca-key.pem``) and ``<role>.pem`` / ``<role>-key.pem``
    for each role, valid for ``days``; every certificate names 127.0.0.1 and
    `HOST_NAMES`, so any role can also be the listening bus host."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (x509.CertificateBuilder().subject_name(_name("panelnav CA")).issuer_name(_name("panelnav CA"))
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5))
               .not_valid_after(now + datetime.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                            content_commitment=False, key_encipherment=False, data_encipherment=False,
                                            key_agreement=False, encipher_only=False, decipher_only=False),
                              critical=True)
               .sign(ca_key, hashes.SHA256()))
    (out / "ca.pem").write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    _write_key(ca_key, out / "ca-key.pem")
    written = [out / "ca.pem"]
    san = x509.SubjectAlternativeName([*(x509.DNSName(n) for n in HOST_NAMES),
                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    for role in roles:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca_cert.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=days))
                .add_extension(san, critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([x509.ExtendedKeyUsageOID.SERVER_AUTH,
                                                      x509.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        (out / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_key(key, out / f"{role}-key.pem")
        written.append(out / f"{role}.pem")
    return written


def tls_settings(directory: str | Path, role: str) -> dict[str, Any]:
    """The ``transport/link/tls`` block for ``role`` (mutual TLS, our CA only)."""
    d = Path(directory)
    missing = [p for p in (d / "ca.pem", d / f"{role}.pem", d / f"{role}-key.pem") if not p.exists()]
    if missing:
        raise FileNotFoundError(f"missing {', '.join(str(m) for m in missing)} (make them with `panelnav certs {d}`)")
    cert, key = str(d / f"{role}.pem"), str(d / f"{role}-key.pem")
    return {"root_ca_certificate": str(d / "ca.pem"), "enable_mtls": True,
            "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key, "verify_name_on_connect": False}


def access_control(vehicle_pattern: str = "*") -> dict[str, Any]:
    """The bus host's rules: allow by default, deny ``command`` puts to every
    identity but the ground station's, ``guidance`` to every one but the
    planner's, and the pilot queryables to every one but the CLI's ("pilot")."""
    rules, policies, subjects = [], [], [{"id": role, "cert_common_names": [role]} for role in ROLES]
    for topic, allowed in PUBLISHERS.items():
        rule = f"no {topic}"
        rules.append({"id": rule, "permission": "deny", "flows": ["ingress"], "messages": ["put", "delete"],
                      "key_exprs": [key_pattern(vehicle_pattern, topic)]})
        policies.append({"rules": [rule], "subjects": [r for r in ROLES if r not in allowed]})
    rules.append({"id": "no takeover", "permission": "deny", "flows": ["ingress"], "messages": ["query"],
                  "key_exprs": [key_pattern(vehicle_pattern, "gs", verb) for verb in PILOT_VERBS]})
    policies.append({"rules": ["no takeover"], "subjects": [r for r in ROLES if r not in ("pilot",)]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}
