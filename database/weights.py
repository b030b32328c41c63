"""The texture-transfer network's trained weights, ``models/transfer_<feature>.pt`` beside their
metadata ``transfer_<feature>.json`` (both written by ``aft-handover train transfer``): where they
are, found by input feature; loading them is the transfer service's (it owns torch)."""

from __future__ import annotations

from pathlib import Path

#: The folder of the committed weights and their metadata.
MODELS_DIR = Path(__file__).resolve().parent / "models"
#: The input feature of the network the transfer service loads unless told otherwise.
DEFAULT_FEATURE = "xyz"


def trained_weights(feature: str = DEFAULT_FEATURE, models_dir: Path = MODELS_DIR) -> Path:
    """The weights file of the network trained on ``feature`` (it need not exist: a fresh checkout
    without them runs the no-network baseline)."""
    return models_dir / f"transfer_{feature}.pt"


def available_models(models_dir: Path = MODELS_DIR) -> dict[str, Path]:
    """Trained weights by input feature (``transfer_<feature>.pt``)."""
    return {p.stem.split("_", 1)[1]: p for p in sorted(models_dir.glob("transfer_*.pt"))}
