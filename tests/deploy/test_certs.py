"""``aft-handover certs``: a CA and X.509 v3 role certificates that openssl itself verifies."""

from __future__ import annotations

import subprocess
import sys

from cli.certs import LEAVES, SIGNING_KEYS, describe, leaf_extensions, openssl_path, san_entry
from tests.helpers import REPO


def test_san_entries_tell_addresses_from_host_names():
    assert san_entry("127.0.0.1") == "IP:127.0.0.1"
    assert san_entry("::1") == "IP:::1"
    assert san_entry("router") == "DNS:router"
    assert san_entry("robot-7.lab.example") == "DNS:robot-7.lab.example"


def test_only_the_router_may_serve_tls():
    router, *clients = LEAVES
    assert "extendedKeyUsage=serverAuth,clientAuth" in leaf_extensions(router, ())
    for leaf in clients:
        assert "extendedKeyUsage=clientAuth\n" in leaf_extensions(leaf, ())


def test_every_role_gets_a_v3_leaf_signed_by_the_ca(pki):
    for leaf in LEAVES:
        cert = pki / f"{leaf.name}.pem"
        text = describe(cert)
        assert "Version: 3 (0x2)" in text
        assert f"Subject: CN = {leaf.common_name}" in text
        assert "X509v3 Subject Alternative Name" in text and f"DNS:{leaf.common_name}" in text
        usage = "TLS Web Server Authentication, TLS Web Client Authentication" if leaf.server \
            else "TLS Web Client Authentication"
        assert f"X509v3 Extended Key Usage: \n                {usage}\n" in text
        assert "CA:FALSE" in text
        verify = subprocess.run([openssl_path(), "verify", "-CAfile", str(pki / "ca.pem"), str(cert)],
                                capture_output=True, text=True)
        assert verify.returncode == 0, verify.stderr
        assert (pki / f"{leaf.name}.key").stat().st_mode & 0o077 == 0
    router = describe(pki / "router.pem")
    assert "IP Address:127.0.0.1" in router and "DNS:router" in router


def test_the_command_writes_the_pki_and_refuses_to_replace_a_ca(tmp_path):
    cmd = [sys.executable, "-m", "cli.main", "certs", "--out", str(tmp_path), "--router-name", "10.0.0.5",
           "--router-name", "offboard.lab"]
    first = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["ca.pem", "ca.key", *(f"{leaf.name}{ext}" for leaf in LEAVES for ext in (".pem", ".key")),
         *(f"{stem}{ext}" for stem in SIGNING_KEYS for ext in (".key", ".pub"))])
    assert all((tmp_path / f"{stem}.key").stat().st_mode & 0o077 == 0 for stem in SIGNING_KEYS)
    router = describe(tmp_path / "router.pem")
    assert "IP Address:10.0.0.5" in router and "DNS:offboard.lab" in router
    ca_before = (tmp_path / "ca.pem").read_bytes()
    again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 1 and "--force" in again.stderr
    assert (tmp_path / "ca.pem").read_bytes() == ca_before


def test_the_signing_keys_go_each_to_its_process(tmp_path):
    from cli.certs import make_signing_keys, signing_env
    from shared.signing import Signer, Verifier
    from shared.wire.bridge import MotionHeartbeat

    make_signing_keys(tmp_path)
    env = signing_env(tmp_path)
    planner = Signer.from_file(env["AFT_GRASP_SIGNING_KEY"])
    bridge = Signer.from_file(env["AFT_BRIDGE_SIGNING_KEY"])
    beat = MotionHeartbeat(plan_id="p")
    assert Verifier.from_files([env["AFT_BRIDGE_PLANNER_KEY"]]).verify(planner.signed(beat, valid_for_s=1))
    assert Verifier.from_files([env["AFT_HANDOVER_BRIDGE_KEY"]]).verify(bridge.signed(beat, valid_for_s=1))
    assert planner.key_id != bridge.key_id
