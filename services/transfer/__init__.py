"""Transfer: canonical alignment and the texture-transfer network (human-grasp affordance)."""
