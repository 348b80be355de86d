"""Enrolled identities: what one process of a deployment holds, and how it is loaded.

``hfgat enroll`` gives every process a directory named by its common name (``uav-17``,
``world``, ``region-0-1``, ``ledger-3``, ``router-0``, ``operator``) holding:

- ``ca.pem``: the deployment's CA certificate (the only trust anchor);
- ``cert.pem``: this process's X.509 certificate, signed by the CA, whose common name is
  its role and id (routers' also name their hosts as subject alternative names);
- ``key.pem``: its Ed25519 private key (mode 600), which both authenticates its Zenoh
  links (mutual TLS) and signs its messages (a UAV's critical events, a ledger peer's
  events), so no signing key is derived from the run seed;
- ``deployment.json``: the deployment's public facts: run id, how many UAVs, regions,
  ledger peers and routers, and every member's public key by common name.

Regional servers also get ``authority.pem``, their region's decision key (both servers
of a region hold the same one). Loading checks every file and raises ConfigError naming
what is wrong.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import Encoding, NoEncryption, PrivateFormat, PublicFormat
from cryptography.x509.oid import NameOID

from .control import ControlKey
from .errors import ConfigError
from .identity import _read_small, load_key
from .keys import Keys

CN_RE = re.compile(r"^(uav-\d{1,7}|world|region-\d{1,4}-[01]|ledger-\d{1,3}|router-\d{1,3}|operator)$")
"""the common names a deployment issues: the role and the id"""
MAX_DEPLOYMENT_BYTES = 4 << 20


def uav_cn(i: int) -> str:
    return f"uav-{int(i)}"


def region_cn(region: int, index: int) -> str:
    return f"region-{int(region)}-{int(index)}"


def ledger_cn(i: int) -> str:
    return f"ledger-{int(i)}"


def router_cn(i: int) -> str:
    return f"router-{int(i)}"


def raw_public(key: Ed25519PrivateKey | Ed25519PublicKey) -> bytes:
    pub = key.public_key() if isinstance(key, Ed25519PrivateKey) else key
    return pub.public_bytes(Encoding.Raw, PublicFormat.Raw)


@dataclass(frozen=True, kw_only=True)
class Deployment:
    """The public facts of an enrolled deployment (``deployment.json``)."""
    run: str
    uavs: int
    regions: int
    ledger_peers: int
    routers: int
    members: dict[str, str]
    """public key (hex) by common name, for every enrolled process"""
    authorities: tuple[str, ...] = ()
    """each region's decision key (hex), region order"""

    def key_of(self, cn: str) -> bytes:
        if cn not in self.members:
            raise ConfigError(f"deployment: no member {cn!r} (enrolled: {self.uavs} UAVs, {self.regions} regions, "
                              f"{self.ledger_peers} ledger peers, {self.routers} routers)")
        return bytes.fromhex(self.members[cn])

    def uav_keys(self) -> list[str]:
        return [self.members[uav_cn(i)] for i in range(self.uavs)]

    def peer_keys(self) -> list[str]:
        return [self.members[ledger_cn(i)] for i in range(self.ledger_peers)]

    def to_json(self) -> str:
        return json.dumps({"run": self.run, "uavs": self.uavs, "regions": self.regions, "ledger_peers": self.ledger_peers,
                           "routers": self.routers, "members": self.members, "authorities": list(self.authorities)},
                          indent=1)

    @classmethod
    def from_json(cls, text: str, where: str = "deployment.json") -> Deployment:
        try:
            d = json.loads(text)
            dep = cls(run=str(d["run"]), uavs=int(d["uavs"]), regions=int(d["regions"]),
                      ledger_peers=int(d["ledger_peers"]), routers=int(d["routers"]),
                      members={str(k): str(v) for k, v in dict(d["members"]).items()},
                      authorities=tuple(str(a) for a in d.get("authorities", ())))
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(f"{where}: not a deployment file ({type(exc).__name__}: {str(exc)[:80]})") from None
        Keys(dep.run)
        for cn, hx in list(dep.members.items()) + [(f"authority {r}", a) for r, a in enumerate(dep.authorities)]:
            if not (cn.startswith("authority") or CN_RE.match(cn)) or not re.fullmatch(r"[0-9a-f]{64}", hx):
                raise ConfigError(f"{where}: member {cn[:40]!r}: expected a role-id name and a 32-byte hex key")
        missing = [cn for cn in ([uav_cn(i) for i in range(dep.uavs)] + [ledger_cn(i) for i in range(dep.ledger_peers)]
                                 + [router_cn(i) for i in range(dep.routers)] + ["world"]) if cn not in dep.members]
        if missing:
            raise ConfigError(f"{where}: members missing: {', '.join(missing[:5])}")
        return dep


@dataclass(frozen=True)
class Identity:
    """One enrolled process: its directory, common name and deployment."""
    dir: Path
    cn: str
    deployment: Deployment

    @property
    def ca(self) -> Path:
        return self.dir / "ca.pem"

    @property
    def cert(self) -> Path:
        return self.dir / "cert.pem"

    @property
    def key_path(self) -> Path:
        return self.dir / "key.pem"

    def signing_key(self) -> Ed25519PrivateKey:
        return load_key(str(self.key_path), f"{self.dir.name}/key.pem")

    def control_key(self) -> ControlKey:
        """This identity's key as a control key of its run: the world signs progress and
        done with it, the operator its stop."""
        raw = self.signing_key().private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption())
        return ControlKey.from_private(Keys(self.deployment.run).base, raw.hex())

    def authority_key(self) -> Ed25519PrivateKey:
        return load_key(str(self.dir / "authority.pem"), f"{self.dir.name}/authority.pem")

    def tls(self, listen: bool = False) -> dict:
        """Zenoh's ``transport/link/tls`` for this identity: mutual TLS against the
        deployment CA; a router also presents its certificate to the clients it accepts."""
        conf = {"root_ca_certificate": str(self.ca), "connect_certificate": str(self.cert),
                "connect_private_key": str(self.key_path), "enable_mtls": True, "verify_name_on_connect": True}
        if listen:
            conf |= {"listen_certificate": str(self.cert), "listen_private_key": str(self.key_path)}
        return conf


def _cert(path: Path, what: str) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(_read_small(str(path), what))
    except ValueError as exc:
        raise ConfigError(f"{what}: not a PEM certificate ({str(exc)[:80]})") from None


def common_name(cert: x509.Certificate) -> str:
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def load_identity(directory: str | Path, role: str | None = None, cn: str | None = None,
                  run: str | None = None) -> Identity:
    """The identity in ``directory``; ConfigError unless its certificate is the CA's, its
    key is the certificate's, and its common name is of ``role`` (or is ``cn``) and its
    deployment of ``run``, where given."""
    d = Path(directory)
    if not d.is_dir():
        raise ConfigError(f"--identity: {str(d)[:200]} is not a directory (expected one process's directory from "
                          f"hfgat enroll)")
    ca, cert = _cert(d / "ca.pem", f"{d.name}/ca.pem"), _cert(d / "cert.pem", f"{d.name}/cert.pem")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature) as exc:
        raise ConfigError(f"{d.name}/cert.pem: not issued by {d.name}/ca.pem ({type(exc).__name__})") from None
    key = load_key(str(d / "key.pem"), f"{d.name}/key.pem")
    pub = cert.public_key()
    if not isinstance(pub, Ed25519PublicKey) or raw_public(pub) != raw_public(key):
        raise ConfigError(f"{d.name}/key.pem: not the key of {d.name}/cert.pem (an Ed25519 key is expected)")
    name = common_name(cert)
    if not CN_RE.match(name):
        raise ConfigError(f"{d.name}/cert.pem: common name {name[:40]!r} is no role of a deployment")
    if role is not None and not (name == role or name.startswith(role + "-")):
        raise ConfigError(f"--identity: {d.name} is {name!r}, not a {role} identity")
    dep = Deployment.from_json(_read_small(str(d / "deployment.json"), f"{d.name}/deployment.json").decode(),
                               f"{d.name}/deployment.json")
    if dep.members.get(name) != raw_public(key).hex():
        raise ConfigError(f"{d.name}: its key is not {name!r}'s in deployment.json")
    if cn is not None and name != cn:
        raise ConfigError(f"--identity: {d.name} is {name!r}, not {cn!r}")
    if run is not None and dep.run != run:
        raise ConfigError(f"--identity: {d.name} is enrolled for run {dep.run!r}, not {run!r}")
    return Identity(d, name, dep)
