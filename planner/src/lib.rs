//! Path planners for the FCE comparison (SPEC §3), as a pure library: no transport.
//!
//! - [`fce`]: free-configuration eigenspaces (Zaheer & Gulrez 2015, Algorithms 1–2): the top
//!   eigenvector of a window of laser scans, computed fast through the n × n Gram matrix, and a
//!   naive 361 × 361 reference.
//! - [`fce_goal`]: the one FCE goal-seeking planner (FCE + an explicit goal bias + an escape that
//!   remembers), one scan at a time; [`fce_planner`] drives it with the simulated laser for
//!   `plan` and `plan-bench`, [`mission`] with the world's scans for the planner process.
//! - Baselines [`astar`], [`apf`], [`rrt`] (RRT and RRT*), [`prm`]: all on one
//!   [`CollisionChecker`], one [`Problem`] type and one [`Planner`] trait, seeded.
//! - [`smooth`]: shortcut smoothing (PRM's paths).
//! - [`metrics`], [`harness`] (time + peak heap via [`alloc::CountingAlloc`]).
//! - [`carmen`] and [`fig6`]: FCE offline on real CARMEN laser logs (the paper's Fig 6).

pub mod alloc;
pub mod apf;
pub mod astar;
pub mod carmen;
pub mod checker;
pub mod fce;
pub mod fce_goal;
pub mod fce_planner;
pub mod fig6;
pub mod harness;
pub mod metrics;
pub mod mission;
pub mod prm;
pub mod problem;
pub mod rrt;
pub mod smooth;

pub use checker::{CheckerParams, CollisionChecker};
pub use problem::{Plan, PlanError, Planner, PlannerKind, Problem};
pub mod process;
pub mod protocol;
