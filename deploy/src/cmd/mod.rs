//! One module per subcommand; each has its `Args` and an `execute`.

pub mod bench;
pub mod bench_exchange;
pub mod bench_floor;
pub mod bench_latency;
pub mod bridge;
pub mod chaos;
pub mod fce_log;
pub mod flock;
pub mod introspect;
pub mod plan;
pub mod plan_bench;
pub mod plan_plot;
pub mod plot;
pub mod replay;
pub mod roles;
pub mod scenario;
pub mod skeleton_table;
pub mod sweep;

/// For `#[command(mut_args = ...)]`: a value that looks like a negative number (`-1`, `-0.5`)
/// is read as that option's value, not as an unknown flag, so that the option's own check
/// refuses it by name (`--duration-s -1`). No option of ours is spelt like a number.
pub fn negative_numbers(a: clap::Arg) -> clap::Arg {
    if a.get_long().is_some() && a.get_action().takes_values() {
        a.allow_negative_numbers(true)
    } else {
        a
    }
}

/// A duration flag's value: a finite number of seconds > 0.
///
/// # Errors
/// Not a number, or not inside (0, 86400] s.
pub fn positive_seconds(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if v > 0.0 && v <= 86_400.0 {
        Ok(v)
    } else {
        Err(format!("must be inside (0, 86400] s, got {v}"))
    }
}
