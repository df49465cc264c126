"""Security as OPC UA means it: certificates, a trust list, credentials that are never printed.

* The workbench signs and encrypts (``SignAndEncrypt``, ``Basic256Sha256`` or
  a newer policy) with its own application-instance certificate; its
  application URI is read from the certificate, so the two always agree.
* The server's certificate must be one of the trust list's (files, or
  folders of ``.der`` / ``.pem`` / ``.crt`` files), compared byte for byte:
  machine certificates are self-signed as a rule, so a chain to a CA is not
  followed.  Any other certificate is refused before a session is opened.
* A user name and password come from the environment (``<PREFIX>_USER``,
  ``<PREFIX>_PASSWORD``) or from a YAML file, never from the campaign; the
  password is held in a :class:`Secret`, whose ``repr`` and ``str`` are
  ``***``, so neither a log line nor an error message can show it.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import socket
from dataclasses import dataclass
from pathlib import Path

from ilc.campaign.resolved import Credentials
from ilc.errors import MachineError

#: the application URIs of the certificates ``ilc machine serve`` writes (a real machine has its own)
CLIENT_URI = "urn:ilc:workbench"
SERVER_URI = "urn:ilc:virtual-machine"


class Secret:
    """A string that does not show itself."""

    __slots__ = ("_value",)

    def __init__(self, value: str):
        self._value = value

    def reveal(self) -> str:
        return self._value

    def __repr__(self) -> str:
        return "***"

    __str__ = __repr__


@dataclass(frozen=True)
class Login:
    user: str
    password: Secret


def load_credentials(spec: Credentials | None) -> Login | None:
    """The session's user name and password, from the environment or a file (None: anonymous)."""
    if spec is None:
        return None
    if spec.env is not None:
        names = (f"{spec.env}_USER", f"{spec.env}_PASSWORD")
        missing = [n for n in names if not os.environ.get(n)]
        if missing:
            raise MachineError(f"plant.security.credentials.env: expected the environment variables "
                               f"{' and '.join(names)}, found {', '.join(missing)} unset")
        return Login(os.environ[names[0]], Secret(os.environ[names[1]]))
    import yaml

    path = Path(spec.file)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise MachineError(f"plant.security.credentials.file: expected a readable YAML file {path}, found "
                           f"{type(exc).__name__}") from None
    if not (isinstance(data, dict) and isinstance(data.get("user"), str) and isinstance(data.get("password"), str)):
        raise MachineError(f"{path}: expected a mapping with the strings user and password, found "
                           f"{sorted(data) if isinstance(data, dict) else type(data).__name__}")
    return Login(data["user"], Secret(data["password"]))


def certificate_der(path: Path) -> bytes:
    """A certificate file (DER or PEM) as DER bytes."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding

    data = Path(path).read_bytes()
    if b"-----BEGIN CERTIFICATE-----" in data:
        return x509.load_pem_x509_certificate(data).public_bytes(Encoding.DER)
    return data


def fingerprint(der: bytes) -> str:
    """sha256 of a certificate, as ``ab:cd:...`` (its first 8 bytes: enough to tell certificates apart)."""
    return ":".join(f"{b:02x}" for b in hashlib.sha256(der).digest()[:8])


def trust_list(paths: tuple[str, ...]) -> dict[bytes, Path]:
    """Every trusted certificate (DER) → its file; folders give their ``.der``, ``.pem``, ``.crt`` files."""
    out: dict[bytes, Path] = {}
    for entry in map(Path, paths):
        if entry.is_dir():
            files = sorted(f for f in entry.iterdir() if f.suffix.lower() in (".der", ".pem", ".crt"))
        elif entry.is_file():
            files = [entry]
        else:
            raise MachineError(f"plant.security.trust: expected a certificate file or folder, found nothing at {entry}")
        for f in files:
            try:
                out[certificate_der(f)] = f
            except (OSError, ValueError) as exc:
                raise MachineError(f"plant.security.trust: expected a certificate, found {f} ({exc})") from None
    if not out:
        raise MachineError(f"plant.security.trust: expected at least one certificate, found none in "
                           f"{', '.join(paths)}")
    return out


def check_trusted(der: bytes, trusted: dict[bytes, Path], endpoint: str) -> None:
    """The server's certificate must be on the trust list."""
    if der in trusted:
        return
    from cryptography import x509

    try:
        subject = x509.load_der_x509_certificate(der).subject.rfc4514_string()
    except ValueError:
        subject = "unreadable"
    raise MachineError(f"{endpoint}: the server's certificate ({subject}, sha256 {fingerprint(der)}) is not on "
                       f"the trust list ({', '.join(sorted({str(p) for p in trusted.values()}))}); if this is "
                       "your machine, add its certificate to plant.security.trust")


def application_uri(cert_der: bytes) -> str | None:
    """The application URI a certificate names (its subjectAltName URI)."""
    from cryptography import x509

    cert = x509.load_der_x509_certificate(cert_der)
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    except x509.ExtensionNotFound:
        return None
    uris = san.value.get_values_for_type(x509.UniformResourceIdentifier)
    return uris[0] if uris else None


def policy_class(name: str):
    """The asyncua security policy of a campaign's ``security.policy``."""
    from asyncua.crypto import security_policies as sp

    return {"Basic256Sha256": sp.SecurityPolicyBasic256Sha256,
            "Aes128_Sha256_RsaOaep": sp.SecurityPolicyAes128Sha256RsaOaep,
            "Aes256_Sha256_RsaPss": sp.SecurityPolicyAes256Sha256RsaPss,
            "None": sp.SecurityPolicyNone}[name]


def make_certificate(key_file: Path, cert_file: Path, app_uri: str, server: bool, host: str | None = None) -> None:
    """A self-signed application certificate (DER) and its key (PEM, the name must end in ``.pem``)."""
    from asyncua.crypto.cert_gen import setup_self_signed_certificate
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if Path(key_file).suffix != ".pem":
        raise MachineError(f"{key_file}: expected a key file name ending in .pem (asyncua reads the format from it)")
    Path(key_file).parent.mkdir(parents=True, exist_ok=True)
    Path(cert_file).parent.mkdir(parents=True, exist_ok=True)
    use = [ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]
    asyncio.run(setup_self_signed_certificate(Path(key_file), Path(cert_file), app_uri, host or socket.gethostname(),
                                              use, {"commonName": app_uri, "organizationName": "ilc"}))
    os.chmod(key_file, 0o600)


def make_pki(folder: Path) -> dict[str, Path]:
    """A test rig's certificates in ``folder`` (made once, kept): the virtual machine's and the workbench's."""
    folder = Path(folder)
    files = {"server_cert": folder / "server_cert.der", "server_key": folder / "server_key.pem",
             "client_cert": folder / "client_cert.der", "client_key": folder / "client_key.pem"}
    if not (files["server_cert"].is_file() and files["server_key"].is_file()):
        make_certificate(files["server_key"], files["server_cert"], SERVER_URI, server=True)
    if not (files["client_cert"].is_file() and files["client_key"].is_file()):
        make_certificate(files["client_key"], files["client_cert"], CLIENT_URI, server=False)
    return files
