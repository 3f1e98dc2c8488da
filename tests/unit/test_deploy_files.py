"""docker-compose.yml and the k8s manifests run commands the CLI really has, with flags it parses."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ovsg.cli import build_parser

REPO = Path(__file__).resolve().parents[2]


def _compose_commands() -> dict[str, list[str]]:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    return {name: svc["command"] for name, svc in compose["services"].items() if name != "redis"}


def _k8s_commands() -> dict[str, list[str]]:
    out = {}
    for doc in yaml.safe_load_all((REPO / "deploy" / "k8s" / "ovsg.yaml").read_text()):
        if doc and doc.get("kind") == "Deployment":
            for c in doc["spec"]["template"]["spec"]["containers"]:
                if c.get("image", "").startswith("ovsg"):
                    out[doc["metadata"]["name"]] = c["args"]
    return out


def test_compose_runs_every_service() -> None:
    assert set(_compose_commands()) == {"encoder", "selection", "ingestion", "query"}


@pytest.mark.parametrize("source", [_compose_commands, _k8s_commands])
def test_commands_parse_with_the_real_cli(source) -> None:
    parser = build_parser()
    for name, command in source().items():
        args = parser.parse_args(command)  # SystemExit on an unknown subcommand or flag
        assert args.command == name


# --- schemas -----------------------------------------------------------------------------------------
K8S_VERSION = "1.33.0"  # the Kubernetes API the manifests are written for


def _manifests() -> list[tuple[str, dict]]:
    docs = []
    for path in sorted((REPO / "deploy" / "k8s").glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            if doc:
                docs.append((f"{path.name}:{doc['kind']}/{doc['metadata']['name']}", doc))
    return docs


@pytest.mark.parametrize(("name", "doc"), _manifests(), ids=[name for name, _ in _manifests()])
def test_every_manifest_validates_against_its_schema(name: str, doc: dict) -> None:
    """Kubernetes kinds against the API's JSON schemas (strict: no unknown field), KEDA kinds
    against the models generated from KEDA's CRDs (a field they do not know is dropped, so the
    round trip must give the document back)."""
    if doc["apiVersion"].startswith("keda.sh/"):
        from cloudcoil.models.keda import v1alpha1

        parsed = getattr(v1alpha1, doc["kind"]).model_validate(doc)
        assert parsed.model_dump(by_alias=True, exclude_unset=True, mode="json") == doc, name
    else:
        import kubernetes_validate

        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)


def test_autoscalers_target_real_deployments_and_scale_in_can_hand_back() -> None:
    deployments = {d["metadata"]["name"]: d for _, d in _manifests() if d["kind"] == "Deployment"}
    scaled = {d["spec"]["scaleTargetRef"]["name"]: d for _, d in _manifests() if d["kind"] == "ScaledObject"}
    assert set(scaled) == {"ingestion", "encoder"} and set(scaled) <= set(deployments)
    # A worker that is scaled in hands its scene back within its stop timeout (30 s): the pod's grace
    # period must cover it, or Kubernetes kills it mid-hand-back and the job waits for a reclaim.
    grace = deployments["ingestion"]["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
    assert grace >= 45


# --- what the deploy files must hold (issue 10) ---------------------------------------------------------
def _deployments() -> dict[str, dict]:
    return {d["metadata"]["name"]: d for _, d in _manifests() if d["kind"] == "Deployment"}


def _ovsg_containers() -> dict[str, tuple[dict, dict]]:
    """Deployment name -> (pod spec, its ovsg container)."""
    out = {}
    for name, d in _deployments().items():
        spec = d["spec"]["template"]["spec"]
        for c in spec["containers"]:
            if c["image"].startswith("ovsg"):
                out[name] = (spec, c)
    return out


def test_redis_is_durable_everywhere() -> None:
    """AOF with fsync every second on a persistent volume, as tests/e2e/test_self_healing.py runs it."""
    from tests.redis_server import PERSISTENCE_ARGS

    def has_persistence(args: list[str]) -> bool:
        return any(args[i : i + len(PERSISTENCE_ARGS)] == PERSISTENCE_ARGS for i in range(len(args)))

    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    redis = compose["services"]["redis"]
    assert has_persistence(redis["command"]) and "no" not in redis["command"]
    assert any(v.split(":")[0] in compose["volumes"] and v.endswith(":/data") for v in redis["volumes"])
    k8s = _deployments()["redis"]
    assert k8s["spec"]["strategy"]["type"] == "Recreate"  # one pod on the ReadWriteOnce volume
    pod = k8s["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    assert has_persistence(container["args"])
    (mount,) = container["volumeMounts"]
    volume = next(v for v in pod["volumes"] if v["name"] == mount["name"])
    claims = {d["metadata"]["name"] for _, d in _manifests() if d["kind"] == "PersistentVolumeClaim"}
    assert mount["mountPath"] == "/data" and volume["persistentVolumeClaim"]["claimName"] in claims


def test_every_ovsg_pod_starts_probes_limits_and_runs_as_the_images_user() -> None:
    dockerfile = (REPO / "deploy" / "Dockerfile").read_text()
    uid = int(dockerfile.split("useradd --create-home --uid ")[1].split()[0])
    containers = _ovsg_containers()
    assert set(containers) == {"encoder", "selection", "ingestion", "query"}
    for name, (pod, c) in containers.items():
        assert "startupProbe" in c and "readinessProbe" in c and "livenessProbe" in c, name
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            assert "initialDelaySeconds" not in c[probe], (name, probe)  # the startup probe waits
        resources = c["resources"]
        assert {"cpu", "memory"} <= set(resources["requests"]) and "memory" in resources["limits"], name
        assert pod["securityContext"]["runAsNonRoot"] is True and pod["securityContext"]["runAsUser"] == uid
        assert c["securityContext"]["allowPrivilegeEscalation"] is False
        token = next(e for e in c["env"] if e["name"] == "OVSG_INTERNAL_TOKEN")
        assert token["valueFrom"]["secretKeyRef"]["name"] == "ovsg-secrets", name
    secret = next(d for _, d in _manifests() if d["kind"] == "Secret")
    assert {"internal-token", "api-keys"} <= set(secret["stringData"])


def test_only_query_is_reachable_from_outside() -> None:
    policies = [d for _, d in _manifests() if d["kind"] == "NetworkPolicy"]
    deny = [p for p in policies if p["spec"]["podSelector"] == {} and "ingress" not in p["spec"]]
    assert deny and deny[0]["spec"]["policyTypes"] == ["Ingress"]  # the namespace's default: nothing
    open_to_all = {
        p["spec"]["podSelector"]["matchLabels"]["app"]
        for p in policies
        for rule in p["spec"].get("ingress", [])
        if "from" not in rule or any("ipBlock" in f for f in rule["from"])
    }
    assert open_to_all == {"query"}
    # Ingestion takes no connections at all (its probes come from the kubelet): only the deny.
    assert "ingestion" not in {p["spec"]["podSelector"].get("matchLabels", {}).get("app") for p in policies}
    # compose: only query publishes ports, and every service gets the service token.
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    published = {name for name, svc in compose["services"].items() if svc.get("ports")}
    assert published == {"query"}
    for name in _compose_commands():
        assert "OVSG_INTERNAL_TOKEN" in compose["services"][name]["environment"], name
