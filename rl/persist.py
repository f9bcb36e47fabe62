"""Save and load a Q-policy as weights plus a JSON manifest that describes its inputs.

A network's weights are meaningless against a featurizer with a different
attribute universe or block layout, and loading them would plan silently
wrong. So the manifest records the featurizer's own description, and loading
compares it with the caller's and refuses, naming every field that differs.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from rlqopt.rl.network import QNetworkSpec
from rlqopt.rl.policy import QPolicy

FORMAT = "rlqopt-qpolicy/1"
MANIFEST_NAME = "manifest.json"
WEIGHTS_NAME = "weights.pt"


class ModelLoadError(ValueError):
    """The saved model is missing, corrupt, or of an unknown format."""


class SchemaMismatchError(ModelLoadError):
    """The saved model was trained against a different featurizer than the one offered."""


@dataclass(frozen=True)
class LoadedModel:
    policy: QPolicy
    manifest: dict[str, Any]


def save_policy(
    directory: Path,
    policy: QPolicy,
    featurizer: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``weights.pt`` and ``manifest.json`` into ``directory``; returns the manifest path."""
    directory.mkdir(parents=True, exist_ok=True)
    manifest = {
        "format": FORMAT,
        "network": policy.spec.to_dict(),
        "sense": policy.sense,
        "featurizer": featurizer,
        **(extra or {}),
    }
    torch.save(policy.q_net.state_dict(), directory / WEIGHTS_NAME)
    path = directory / MANIFEST_NAME
    path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return path


def read_manifest(directory: Path) -> dict[str, Any]:
    path = directory / MANIFEST_NAME
    if not path.is_file():
        raise ModelLoadError(f"no model at {directory}: {MANIFEST_NAME} is missing")
    try:
        manifest: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelLoadError(f"{path} is not valid JSON: {exc}") from None
    if manifest.get("format") != FORMAT:
        raise ModelLoadError(f"{path} has format {manifest.get('format')!r}, expected {FORMAT!r}")
    return manifest


def featurizer_differences(saved: dict[str, Any], offered: dict[str, Any]) -> list[str]:
    """Human-readable lines naming every top-level featurizer field that differs."""
    lines = []
    for key in sorted(set(saved) | set(offered)):
        if saved.get(key) != offered.get(key):
            lines.append(f"{key}: model has {_short(saved.get(key))}, offered {_short(offered.get(key))}")
    return lines


def load_policy(directory: Path, featurizer: dict[str, Any]) -> LoadedModel:
    """Rebuild the saved policy, refusing if it was trained against a different featurizer."""
    manifest = read_manifest(directory)
    differences = featurizer_differences(manifest.get("featurizer", {}), featurizer)
    if differences:
        raise SchemaMismatchError(
            f"model at {directory} was trained for a different schema/featurizer; refusing to load:\n  "
            + "\n  ".join(differences)
        )
    spec = QNetworkSpec.from_dict(manifest["network"])
    policy = QPolicy(spec, sense=manifest["sense"])
    weights = directory / WEIGHTS_NAME
    if not weights.is_file():
        raise ModelLoadError(f"no weights at {weights}")
    policy.q_net.load_state_dict(torch.load(weights, weights_only=True))
    policy.sync_target(1.0)
    return LoadedModel(policy, manifest)


def _short(value: Any, limit: int = 80) -> str:
    text = json.dumps(value, sort_keys=True)
    return text if len(text) <= limit else text[: limit - 3] + "..."
