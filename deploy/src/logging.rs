//! tracing to stderr, `RUST_LOG` honoured (default `info`); stdout stays for results.
//! Colour only where stderr is a terminal and `NO_COLOR` is unset or empty
//! (<https://no-color.org>): files and pipes get plain text.

use std::io::IsTerminal;
use tracing_indicatif::IndicatifLayer;
use tracing_indicatif::filter::{IndicatifFilter, hide_indicatif_span_fields};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::Layer;
use tracing_subscriber::fmt::format::DefaultFields;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

pub fn init() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    // The bars are info spans of crate::progress: a quieter RUST_LOG (`warn`) keeps them.
    let filter = match "vtolflock::progress=info".parse() {
        Ok(d) => filter.add_directive(d),
        Err(_) => filter,
    };
    let ansi = colour(
        std::io::stderr().is_terminal(),
        std::env::var_os("NO_COLOR").as_deref(),
    );
    // Log lines go through the progress layer's writer, which prints them above any bar
    // (crate::progress); bars are only the spans that ask for one.
    let bars = IndicatifLayer::new();
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(bars.get_stderr_writer())
        .with_ansi(ansi)
        .with_target(false)
        .fmt_fields(hide_indicatif_span_fields(DefaultFields::new()));
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(fmt)
        .with(bars.with_filter(IndicatifFilter::new(false)))
        .try_init();
    // iceoryx2 logs through its own logger; keep it to warnings unless asked.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// Whether log lines get ANSI colour: on a terminal, unless `NO_COLOR` is set to anything
/// but the empty string.
#[must_use]
fn colour(stderr_is_terminal: bool, no_color: Option<&std::ffi::OsStr>) -> bool {
    stderr_is_terminal && no_color.is_none_or(|v| v.is_empty())
}

#[cfg(test)]
mod tests {
    use super::colour;
    use std::ffi::OsStr;

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(colour(true, None));
        assert!(
            colour(true, Some(OsStr::new(""))),
            "an empty NO_COLOR is unset"
        );
        assert!(!colour(true, Some(OsStr::new("1"))));
        assert!(!colour(false, None), "a pipe or a file");
        assert!(!colour(false, Some(OsStr::new("1"))));
    }
}
