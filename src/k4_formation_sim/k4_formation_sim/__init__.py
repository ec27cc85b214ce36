"""k4_formation_sim: the simulator node, the centralised runner and analysis tools."""
