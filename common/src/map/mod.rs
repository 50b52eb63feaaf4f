//! Occupancy maps (owned by the planner work, issue 3).
