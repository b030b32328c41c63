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
from shared.channels import CHANNELS, SERVICES, RpcChannel, shm_warm_key
from tests.deploy.split import DEPLOY, ROLE_OF_SERVICE
from tests.helpers import REPO

MODES = {"local": "peer", "router": "router", "router-tls": "router", "onboard": "client", "offboard": "client",
         "onboard-tls": "client", "offboard-tls": "client", "planner-tls": "client"}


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


class Policy:
    """The router's ingress policy (``router-tls.json5``) evaluated as zenoh does: an explicit deny
    beats an explicit allow beats the default; a rule applies when one of its key expressions
    includes the message's key."""

    def __init__(self, path: Path = DEPLOY / "router-tls.json5") -> None:
        self.acl = get(zenoh.Config.from_file(str(path)), "access_control")
        rules = {r["id"]: r for r in self.acl["rules"]}
        self.rules: dict[str, list[dict]] = {s["id"]: [] for s in self.acl["subjects"]}
        for policy in self.acl["policies"]:
            for subject in policy["subjects"]:
                self.rules[subject] += [rules[r] for r in policy["rules"]]

    def allows(self, subject: str, message: str, key: str) -> bool:
        verdicts = {r["permission"] for r in self.rules[subject] if message in r["messages"]
                    and "ingress" in r.get("flows", ["ingress", "egress"])
                    and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])}
        if "deny" in verdicts:
            return False
        return "allow" in verdicts or self.acl["default_permission"] == "allow"

    def who(self, message: str, key: str) -> set[str]:
        return {s for s in self.rules if self.allows(s, message, key)}


#: Who serves each service under the policy (perception runs on either side).
SERVING_ROLES = {"robot-bridge": {"onboard"}, "perception": {"onboard", "offboard"},
                 "llm-reasoner": {"offboard"}, "transfer": {"offboard"}, "grasp-planner": {"planner"}}


def test_policy_subjects_are_the_certificate_roles_and_default_deny():
    acl = Policy().acl
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    names = {cn for s in acl["subjects"] for cn in s["cert_common_names"]}
    assert names == {leaf.common_name for leaf in LEAVES if not leaf.server}


def test_policy_gives_the_motion_keys_to_the_planner_alone():
    policy = Policy()
    assert policy.who("query", "aft/r1/robot-bridge/rpc/execute") == {"planner"}
    assert policy.who("put", "aft/r1/robot-bridge/stream/heartbeat") == {"planner"}
    assert policy.who("delete", "aft/r1/robot-bridge/stream/heartbeat") == set()
    assert policy.who("declare_subscriber", "aft/r1/robot-bridge/stream/heartbeat") == {"onboard"}
    for method in ("plan_grasp", "plan_handover", "plan_trajectory", "health"):
        key = f"aft/r1/grasp-planner/rpc/{method}"
        assert policy.who("reply", key) == policy.who("declare_queryable", key) == {"planner"}
    assert policy.who("query", "aft/r1/robot-bridge/rpc/handover") == {"onboard"}
    assert policy.who("liveliness_token", "@aft/r1/alive/grasp-planner/x") == {"planner"}


def test_policy_lets_every_registered_channel_work_and_nothing_else():
    """Each rpc of the registry is served by its role and callable; each stream has a publisher and a
    subscriber; keys outside the scheme are nobody's (a new channel needs a line in the policy)."""
    policy = Policy()
    for channel in CHANNELS:
        if channel.service not in SERVICES:
            continue  # the bus benchmark runs without the policy
        key = channel.key("r1")
        if isinstance(channel, RpcChannel):
            for message in ("declare_queryable", "reply"):
                assert policy.who(message, key) == SERVING_ROLES[channel.service], (message, key)
            assert policy.who("query", key), key
        else:
            assert policy.who("put", key) and policy.who("declare_subscriber", key), key
    for service, roles in SERVING_ROLES.items():
        assert policy.who("liveliness_token", f"@aft/r1/alive/{service}/i1") == roles
    for key in ("aft/r1/robot-bridge/stream/anything", "other/key", "aft/r1/unknown/rpc/x"):
        assert not any(policy.who(m, key) for m in ("put", "query", "declare_queryable", "reply")), key
    assert policy.who("declare_subscriber", "aft/**") == set()  # whole-tree subscribers are refused
    warm = shm_warm_key("r1", "i1")  # every process warms its own shared memory, and that is all there
    assert policy.who("put", warm) == policy.who("declare_subscriber", warm) == {"onboard", "offboard", "planner"}
    assert not any(policy.who(m, warm) for m in ("query", "declare_queryable", "reply", "liveliness_token"))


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
