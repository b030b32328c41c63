"""The grasp-planner service process."""

from __future__ import annotations

from shared.service import Service


class GraspPlannerService(Service):
    """Grasp planner: candidates, Eq. 1 selection, reachability, handover pose, trajectories."""

    name = "grasp-planner"
