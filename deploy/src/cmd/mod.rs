//! One module per subcommand; each has an `Args` and an `execute`.

pub mod fce_log;
pub mod plan;
pub mod plan_bench;
