"""``certs``: a development certificate authority and X.509 v3 leaf certificates for the TLS bus, and
the Ed25519 signing keys of motion authority (:mod:`shared.signing`).

Made with the ``openssl`` command-line tool (no Python crypto dependency). One leaf per *role*
of the access-control policy (``deploy/zenoh/access-control.json5``): its common name is what the
router's ACL matches. Leaves are X.509 v3 with ``subjectAltName`` and ``extendedKeyUsage``
(zenoh's TLS refuses v1 certificates at connect). Keys are RSA 2048, PKCS#8 PEM.

The same recipe by hand, for one leaf (``ext.cnf`` holds the lines of :func:`leaf_extensions`)::

    openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.pem -days 3650 \\
        -subj "/CN=aft-handover development CA" \\
        -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign"
    openssl genpkey -algorithm RSA -pkeyopt rsa_keygen_bits:2048 -out onboard.key
    openssl req -new -key onboard.key -subj "/CN=aft-onboard" -out onboard.csr
    openssl x509 -req -in onboard.csr -CA ca.pem -CAkey ca.key -set_serial 0x$(openssl rand -hex 16) \\
        -days 825 -sha256 -extfile ext.cnf -out onboard.pem

Signing keys (:data:`SIGNING_KEYS`, written with ``cryptography``; by hand:
``openssl genpkey -algorithm ed25519 -out planner-ed25519.key && openssl pkey -in
planner-ed25519.key -pubout -out planner-ed25519.pub``): the planner signs trajectories and
heartbeats with ``planner-ed25519.key`` and the bridge verifies them with ``planner-ed25519.pub``;
the bridge signs its events with ``bridge-ed25519.key`` and clients verify them with
``bridge-ed25519.pub``. :func:`signing_env` says which process gets which file.
"""

from __future__ import annotations

import argparse
import ipaddress
import secrets
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

#: Common name of the development CA.
CA_COMMON_NAME = "aft-handover development CA"


@dataclass(frozen=True)
class Leaf:
    """One certificate to issue: file stem, common name (the ACL subject), whether it serves TLS."""

    name: str
    common_name: str
    server: bool = False


#: The roles of the deployment. ``router`` serves TLS; the others are its clients.
LEAVES: tuple[Leaf, ...] = (
    Leaf("router", "aft-router", server=True),
    Leaf("onboard", "aft-onboard"),
    Leaf("offboard", "aft-offboard"),
    Leaf("planner", "aft-planner"),
)

#: The signing key pairs of a deployment: ``<stem>.key`` (private, 0600) and ``<stem>.pub``.
SIGNING_KEYS: tuple[str, ...] = ("planner-ed25519", "bridge-ed25519")


def make_signing_keys(out: Path) -> dict[str, Path]:
    """New Ed25519 pairs for the planner and the bridge in ``out``: ``{stem: private key path}``."""
    from shared.signing import write_keypair

    return {stem: write_keypair(out, stem)[0] for stem in SIGNING_KEYS}


def signing_env(keys: Path) -> dict[str, str]:
    """The variables that hand the key files in ``keys`` to the processes: the planner's private key
    (``AFT_GRASP_SIGNING_KEY``), the planner's public key to the bridge (``AFT_BRIDGE_PLANNER_KEY``),
    the bridge's private key (``AFT_BRIDGE_SIGNING_KEY``) and its public key to clients such as
    ``handover`` (``AFT_HANDOVER_BRIDGE_KEY``)."""
    return {"AFT_GRASP_SIGNING_KEY": str(keys / "planner-ed25519.key"),
            "AFT_BRIDGE_PLANNER_KEY": str(keys / "planner-ed25519.pub"),
            "AFT_BRIDGE_SIGNING_KEY": str(keys / "bridge-ed25519.key"),
            "AFT_HANDOVER_BRIDGE_KEY": str(keys / "bridge-ed25519.pub")}


#: Names the router answers to by default: loopback and the compose service name.
DEFAULT_ROUTER_SANS: tuple[str, ...] = ("localhost", "127.0.0.1", "router")


class CertError(RuntimeError):
    """openssl is missing or failed."""


def openssl_path() -> str:
    """The ``openssl`` executable; raises :class:`CertError` when it is not installed."""
    path = shutil.which("openssl")
    if path is None:
        raise CertError("the openssl command is not installed (Debian: apt-get install openssl); "
                        "see the recipe in cli/certs.py")
    return path


def san_entry(name: str) -> str:
    """``IP:`` for addresses, ``DNS:`` for host names."""
    try:
        ipaddress.ip_address(name)
        return f"IP:{name}"
    except ValueError:
        return f"DNS:{name}"


def leaf_extensions(leaf: Leaf, sans: tuple[str, ...]) -> str:
    """The v3 extensions of ``leaf`` as an openssl ``-extfile``; the CN is always a SAN too."""
    names = dict.fromkeys((leaf.common_name, *sans))  # ordered, de-duplicated
    usage = "serverAuth,clientAuth" if leaf.server else "clientAuth"
    return "\n".join([
        "basicConstraints=critical,CA:FALSE",
        "keyUsage=critical,digitalSignature,keyEncipherment",
        f"extendedKeyUsage={usage}",
        "subjectAltName=" + ",".join(san_entry(n) for n in names),
        "subjectKeyIdentifier=hash",
        "authorityKeyIdentifier=keyid,issuer",
        "",
    ])


def _openssl(*args: str) -> None:
    proc = subprocess.run([openssl_path(), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise CertError(f"openssl {args[0]} failed: {proc.stderr.strip()}")


def make_ca(out: Path, days: int = 3650) -> tuple[Path, Path]:
    """A self-signed CA in ``out``: ``(ca.pem, ca.key)``."""
    cert, key = out / "ca.pem", out / "ca.key"
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
             "-days", str(days), "-sha256", "-subj", f"/CN={CA_COMMON_NAME}",
             "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    key.chmod(0o600)
    return cert, key


def issue_leaf(out: Path, leaf: Leaf, ca: tuple[Path, Path], sans: tuple[str, ...] = (), days: int = 825) -> Path:
    """``<name>.pem`` and ``<name>.key`` in ``out``, signed by ``ca``; returns the certificate."""
    cert, key, csr, ext = (out / f"{leaf.name}{s}" for s in (".pem", ".key", ".csr", ".ext"))
    _openssl("genpkey", "-algorithm", "RSA", "-pkeyopt", "rsa_keygen_bits:2048", "-out", str(key))
    key.chmod(0o600)
    _openssl("req", "-new", "-key", str(key), "-subj", f"/CN={leaf.common_name}", "-out", str(csr))
    ext.write_text(leaf_extensions(leaf, sans))
    try:
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]),
                 "-set_serial", f"0x{secrets.token_hex(16)}", "-days", str(days), "-sha256",
                 "-extfile", str(ext), "-out", str(cert))
    finally:
        csr.unlink(missing_ok=True)
        ext.unlink(missing_ok=True)
    return cert


def make_dev_pki(out: Path, router_sans: tuple[str, ...] = DEFAULT_ROUTER_SANS,
                 leaves: tuple[Leaf, ...] = LEAVES) -> dict[str, Path]:
    """The CA and every leaf in ``out`` (created); ``{name: certificate}`` with ``ca`` first.

    Clients get their CN and ``localhost`` as names; the router gets ``router_sans`` (the host names
    and addresses the onboard computer dials)."""
    out.mkdir(parents=True, exist_ok=True)
    ca = make_ca(out)
    issued = {"ca": ca[0]}
    for leaf in leaves:
        issued[leaf.name] = issue_leaf(out, leaf, ca, router_sans if leaf.server else ("localhost",))
    return issued


def describe(cert: Path) -> str:
    """``openssl x509 -text`` of ``cert`` (version, subject, extensions)."""
    proc = subprocess.run([openssl_path(), "x509", "-in", str(cert), "-noout", "-text"],
                          capture_output=True, text=True, check=True)
    return proc.stdout


# ---- command ----------------------------------------------------------------------------------------


def cmd_certs(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if (out / "ca.key").exists() and not args.force:
        print(f"error: {out} already holds a CA (ca.key); pass --force to replace it", file=sys.stderr)
        return 1
    sans = tuple(dict.fromkeys((*DEFAULT_ROUTER_SANS, *(args.router_name or []))))
    try:
        issued = make_dev_pki(out, router_sans=sans)
    except CertError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    common_names = {leaf.name: leaf.common_name for leaf in LEAVES}
    for name, cert in issued.items():
        print(f"{name:<9} {cert}  CN={common_names.get(name, CA_COMMON_NAME)}")
    print(f"router names: {', '.join(sans)}. Development only: keep ca.key off the robot.")
    for key in make_signing_keys(out).values():
        print(f"signing   {key} + {key.with_suffix('.pub').name}  Ed25519")
    print("signing keys: " + ", ".join(f"{var}={path}" for var, path in signing_env(out).items()))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("certs", help="development CA + X.509 v3 leaves (router, onboard, offboard, planner) "
                                     "and the Ed25519 signing keys of the planner and the bridge")
    p.add_argument("--out", required=True, help="directory to write ca.pem and <role>.pem/.key into")
    p.add_argument("--router-name", action="append",
                   help="extra host name or IP the router is dialled at (repeatable; subjectAltName)")
    p.add_argument("--force", action="store_true", help="replace an existing CA in --out")
    p.set_defaults(func=cmd_certs)
