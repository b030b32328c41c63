"""Grasp planner: candidates, Eq. 1 selection, reachability, handover pose, trajectories."""
