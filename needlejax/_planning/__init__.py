"""The planner: the problem and its settings (`problem`), the one RRT loop (`rrt`), replaying
and checking a plan (`replay`), and random workspaces to plan in (`workspaces`)."""
