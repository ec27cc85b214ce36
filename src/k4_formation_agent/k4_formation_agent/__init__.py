"""k4_formation_agent: the agent node and the pure numerical core (:mod:`.core`)."""
