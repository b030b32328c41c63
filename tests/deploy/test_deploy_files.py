"""The shipped configs, policy and compose file agree with each other and with the certificates."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from cli.certs import LEAVES
from shared.channels import SERVICES
from tests.deploy.split import DEPLOY, ROLE_OF_SERVICE
from tests.helpers import REPO

MODES = {"local": "peer", "router": "router", "router-tls": "router", "onboard": "client", "offboard": "client",
         "onboard-tls": "client", "offboard-tls": "client", "planner-tls": "client"}
MOTION_KEYS = ("aft/*/robot-bridge/rpc/execute", "aft/*/robot-bridge/stream/heartbeat")


def get(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


def test_every_config_loads_in_zenoh_with_its_mode_and_no_multicast(configs):
    assert {p.stem for p in DEPLOY.glob("*.json5")} == set(MODES)
    for name, mode in MODES.items():
        config = zenoh.Config.from_file(str(configs / f"{name}.json5"))
        assert get(config, "mode") == mode, name
        assert get(config, "scouting/multicast/enabled") is False, name


def test_tls_configs_use_mutual_tls_with_their_roles_certificate(configs, pki):
    router = zenoh.Config.from_file(str(configs / "router-tls.json5"))
    assert all(ep.startswith("tls/") for ep in get(router, "listen/endpoints"))
    assert get(router, "transport/link/tls/enable_mtls") is True
    assert get(router, "transport/link/tls/listen_certificate") == str(pki / "router.pem")
    for role in ("onboard", "offboard", "planner"):
        config = zenoh.Config.from_file(str(configs / f"{role}-tls.json5"))
        tls = get(config, "transport/link/tls")
        assert tls["enable_mtls"] is True
        assert tls["root_ca_certificate"] == str(pki / "ca.pem")
        assert tls["connect_certificate"] == str(pki / f"{role}.pem")
        assert tls["connect_private_key"] == str(pki / f"{role}.key")
        assert all(ep.startswith("tls/") for ep in get(config, "connect/endpoints"))


def _policy() -> tuple[dict, dict[str, dict], dict[str, set[str]]]:
    """The router's ACL block, its rules by id, and the rule ids each subject gets."""
    acl = get(zenoh.Config.from_file(str(DEPLOY / "router-tls.json5")), "access_control")
    rules = {r["id"]: r for r in acl["rules"]}
    granted: dict[str, set[str]] = {s["id"]: set() for s in acl["subjects"]}
    for policy in acl["policies"]:
        for subject in policy["subjects"]:
            granted[subject] |= set(policy["rules"])
    return acl, rules, granted


def test_policy_subjects_are_the_certificate_roles_and_default_deny():
    acl, _, _ = _policy()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    names = {cn for s in acl["subjects"] for cn in s["cert_common_names"]}
    assert names == {leaf.common_name for leaf in LEAVES if not leaf.server}


def test_policy_gives_the_motion_keys_to_the_planner_alone():
    _, rules, granted = _policy()
    for subject, rule_ids in granted.items():
        allows = [rules[r] for r in rule_ids if rules[r]["permission"] == "allow" and "ingress" in rules[r]["flows"]]
        denies = [rules[r] for r in rule_ids if rules[r]["permission"] == "deny"]
        sends_motion = any(set(r["messages"]) & {"put", "query"} and set(r["key_exprs"]) & set(MOTION_KEYS)
                           for r in allows)
        serves_planner = any("reply" in r["messages"] and "aft/*/grasp-planner/rpc/**" in r["key_exprs"]
                             for r in allows)
        if subject == "planner":
            assert sends_motion and serves_planner and not denies
        else:
            assert not serves_planner, subject
            assert any(set(MOTION_KEYS) <= set(r["key_exprs"]) and {"put", "query"} <= set(r["messages"])
                       for r in denies), f"{subject} lacks the explicit motion deny"


def test_no_config_carries_the_reasoner_provider_key():
    for path in [*DEPLOY.glob("*.json5"), DEPLOY / "Dockerfile"]:
        text = path.read_text().lower()
        assert "api_key" not in text and "sk-" not in text, path.name


def test_the_cli_the_onboard_image_runs_imports_nothing_heavy():
    """The onboard image's router and health check run ``aft-handover`` without torch or open3d."""
    probe = ("import sys, cli.main; cli.main.build_parser(); "
             "print(','.join(m for m in ('torch', 'open3d', 'scipy', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"aft-handover imports {out.stdout.strip()} at start"


# ---- compose --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> dict:
    """``docker-compose config`` of the repository's compose file, as a dict (validated by v1.29)."""
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose is not installed (Debian: apt-get install docker-compose)")
    out = subprocess.run([exe, "-f", str(REPO / "docker-compose.yml"), "config"], cwd=REPO, capture_output=True,
                         text=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    # docker-compose is a Python program with PyYAML: its own interpreter turns the YAML into JSON
    interpreter = Path(exe).read_text(errors="replace").splitlines()[0].removeprefix("#!").strip()
    to_json = "import json, sys, yaml; print(json.dumps(yaml.safe_load(sys.stdin)))"
    as_json = subprocess.run([interpreter, "-c", to_json], input=out.stdout, capture_output=True, text=True, timeout=60)
    assert as_json.returncode == 0, as_json.stderr
    return json.loads(as_json.stdout)


def test_compose_runs_the_router_and_the_five_services_with_restarts_and_health_rpcs(compose):
    services = compose["services"]
    assert set(services) == {"router", *SERVICES}
    assert "router-tls.json5" in " ".join(services["router"]["command"])
    for name in SERVICES:
        svc = services[name]
        assert svc["restart"] == "unless-stopped", name
        assert svc["healthcheck"]["test"] == ["CMD", "aft-handover", "health", name]
        assert svc["depends_on"]["router"]["condition"] == "service_healthy"
        role = "offboard" if name == "perception" else ROLE_OF_SERVICE[name]  # perception needs open3d
        assert svc["environment"]["AFT_ZENOH_CONFIG"] == f"/app/deploy/{role}-tls.json5", name
        assert svc["image"] == ("aft-handover:onboard" if role == "onboard" else "aft-handover:offboard")
        assert any(v.endswith(":/etc/aft-handover/certs:ro") for v in svc["volumes"])


def test_compose_gives_the_provider_key_to_the_reasoner_only(compose):
    for name, svc in compose["services"].items():
        env = svc.get("environment", {})
        carries = "secrets" in svc or any(k.startswith("AFT_LLM_API_KEY") for k in env)
        assert carries == (name == "llm-reasoner"), name
    assert "AFT_LLM_API_KEY" not in compose["services"]["llm-reasoner"]["environment"]  # a file, not a variable
