"""``hfgat enroll``: a deployment CA and one identity per process (``hfgat.pki``).

Every key is Ed25519 and made fresh here (none comes from a seed). The CA's private key
stays in ``DIR/ca/`` on the operator's machine; each process's directory is what is
copied to the host that runs it. Routers' certificates name their hosts (IP addresses or
DNS names) so that clients can check whom they connected to.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from cryptography.hazmat.primitives.serialization import Encoding, NoEncryption, PrivateFormat
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from .errors import ConfigError
from .keys import Keys
from .pki import Deployment, ledger_cn, raw_public, region_cn, router_cn, uav_cn

VALID_DAYS = 365
MAX_ENROLLED_UAVS = 2000


def _pem_key(key: Ed25519PrivateKey) -> bytes:
    return key.private_bytes(Encoding.PEM, PrivateFormat.PKCS8, NoEncryption())


def _write(path: Path, data: bytes, private: bool = False) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "HF-GAT deployment"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _san(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _issue(ca_key: Ed25519PrivateKey, ca_cert: x509.Certificate | None, cn: str, key: Ed25519PrivateKey,
           hosts: tuple[str, ...] = (), ca: bool = False) -> x509.Certificate:
    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(_name(cn))
         .issuer_name(ca_cert.subject if ca_cert is not None else _name(cn))
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
         .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    if ca:
        b = b.add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                          data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                          crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
    else:
        b = b.add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH] + ([ExtendedKeyUsageOID.SERVER_AUTH] if hosts else [])
        b = b.add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        if hosts:
            b = b.add_extension(x509.SubjectAlternativeName([_san(h) for h in hosts]), critical=False)
    return b.sign(ca_key, None)


def check_request(out: str, run: str, uavs: int, regions: int, ledger_peers: int, routers: int,
                  router_hosts: tuple[str, ...]) -> None:
    """ConfigError naming the first bad value (before anything is written)."""
    Keys(run)
    if not 1 <= uavs <= MAX_ENROLLED_UAVS:
        raise ConfigError(f"--uavs: expected 1 to {MAX_ENROLLED_UAVS} (got {uavs})")
    if not 0 <= regions <= uavs:
        raise ConfigError(f"--regions: expected 0 to the number of UAVs (got {regions})")
    if ledger_peers and not 4 <= ledger_peers <= 10:
        raise ConfigError(f"--ledger-peers: expected 0 or 4 to 10 (got {ledger_peers})")
    if ledger_peers and not regions:
        raise ConfigError("--ledger-peers: the ledger orders the regions' decisions, so it needs --regions 1 or more")
    if not 1 <= routers <= 16:
        raise ConfigError(f"--routers: expected 1 to 16 (got {routers})")
    for h in router_hosts:
        if not (_is_ip(h) or re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?", h)):
            raise ConfigError(f"--router-hosts: expected IP addresses or DNS names (got {h[:60]!r})")
    p = Path(out)
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise ConfigError(f"--out: {out[:200]} exists and is not an empty directory (nothing is overwritten)")


def _is_ip(h: str) -> bool:
    try:
        ipaddress.ip_address(h)
        return True
    except ValueError:
        return False


def enroll(out: str, run: str, uavs: int, regions: int = 0, ledger_peers: int = 0, routers: int = 1,
           router_hosts: tuple[str, ...] = ("127.0.0.1", "localhost")) -> Deployment:
    """Write the CA and every process's identity under ``out``; the deployment."""
    check_request(out, run, uavs, regions, ledger_peers, routers, router_hosts)
    root = Path(out)
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    ca_key = Ed25519PrivateKey.generate()
    ca_cert = _issue(ca_key, None, "HF-GAT deployment CA", ca_key, ca=True)
    (root / "ca").mkdir(mode=0o700)
    _write(root / "ca" / "ca.key", _pem_key(ca_key), private=True)
    ca_pem = ca_cert.public_bytes(Encoding.PEM)
    _write(root / "ca" / "ca.pem", ca_pem)
    cns = ([router_cn(j) for j in range(routers)] + ["world", "operator"] + [uav_cn(i) for i in range(uavs)]
           + [region_cn(r, k) for r in range(regions) for k in (0, 1)] + [ledger_cn(i) for i in range(ledger_peers)])
    keys = {cn: Ed25519PrivateKey.generate() for cn in cns}
    authorities = [Ed25519PrivateKey.generate() for _ in range(regions)]
    dep = Deployment(run=run, uavs=uavs, regions=regions, ledger_peers=ledger_peers, routers=routers,
                     members={cn: raw_public(k).hex() for cn, k in keys.items()},
                     authorities=tuple(raw_public(a).hex() for a in authorities))
    _write(root / "deployment.json", dep.to_json().encode())
    for cn, key in keys.items():
        d = root / cn
        d.mkdir(mode=0o700)
        hosts = tuple(router_hosts) if cn.startswith("router-") else ()
        _write(d / "ca.pem", ca_pem)
        _write(d / "cert.pem", _issue(ca_key, ca_cert, cn, key, hosts).public_bytes(Encoding.PEM))
        _write(d / "key.pem", _pem_key(key), private=True)
        _write(d / "deployment.json", dep.to_json().encode())
        if cn.startswith("region-"):
            _write(d / "authority.pem", _pem_key(authorities[int(cn.split("-")[1])]), private=True)
    return dep
