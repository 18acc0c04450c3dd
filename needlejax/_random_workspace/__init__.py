"""Seeded random workspaces whose target is reachable by construction, planar (`planar.py`)
and 3D (`spatial.py`): the planner's benchmarks and success-rate tests draw them."""
