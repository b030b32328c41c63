"""Robot bridge (onboard): behaviour tree of the handover, drivers, safety gate, watchdog."""
