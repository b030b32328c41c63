"""The transfer service process."""

from __future__ import annotations

from shared.service import Service


class TransferService(Service):
    """Transfer: canonical alignment and the texture-transfer network (human-grasp affordance)."""

    name = "transfer"
