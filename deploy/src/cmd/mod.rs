//! One module per subcommand; each has its `Args` and an `execute`.

pub mod bench;
pub mod bench_floor;
pub mod bench_latency;
pub mod chaos;
pub mod fce_log;
pub mod flock;
pub mod plan;
pub mod plan_bench;
pub mod plan_plot;
pub mod plot;
pub mod roles;
pub mod scenario;
