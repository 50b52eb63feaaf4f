//! Simulated 2-D laser (owned by the planner work, issue 3).
