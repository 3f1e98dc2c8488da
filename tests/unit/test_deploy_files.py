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
