//! Progress bars for long work (`run`, `chaos`, `bench scale`, `plan-bench`), drawn through
//! `tracing-indicatif` so that log lines print above the bar instead of through it.
//!
//! A bar is drawn only when both stdout and stderr are terminals and the output format is
//! text: piped, redirected or `--format json`, the commands stay quiet. A bar is a tracing
//! span with the field `indicatif.pb_show`; without one (not drawn) every call is a no-op.

use crate::Format;
use std::io::IsTerminal;
use tracing_indicatif::span_ext::IndicatifSpanExt;

/// Whether bars are drawn for a command of this output format.
#[must_use]
pub fn enabled(format: Format) -> bool {
    format == Format::Text && std::io::stderr().is_terminal() && std::io::stdout().is_terminal()
}

/// A progress bar of `len` steps, or nothing.
pub struct Bar {
    span: Option<tracing::Span>,
}

impl Bar {
    /// A bar labelled `what` (`ticks`, `trials`, `runs`), drawn if `show`.
    #[must_use]
    pub fn new(len: u64, what: &str, show: bool) -> Self {
        if !show {
            return Self { span: None };
        }
        let span = tracing::info_span!("progress", indicatif.pb_show = true);
        let template = format!(
            "{{bar:32.cyan/blue}} {{pos}}/{{len}} {what}  {{elapsed}} (eta {{eta}})  {{msg}}"
        );
        if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
            span.pb_set_style(&style.progress_chars("=> "));
        }
        span.pb_set_length(len);
        Self { span: Some(span) }
    }

    /// Shows the bar (it appears when first started).
    pub fn start(&self) {
        if let Some(s) = &self.span {
            s.pb_start();
        }
    }

    pub fn set(&self, pos: u64) {
        if let Some(s) = &self.span {
            s.pb_set_position(pos);
        }
    }

    pub fn inc(&self) {
        if let Some(s) = &self.span {
            s.pb_inc(1);
        }
    }

    pub fn message(&self, msg: &str) {
        if let Some(s) = &self.span {
            s.pb_set_message(msg);
        }
    }
}

/// Prints a line on stdout without breaking a bar.
pub fn println(line: &str) {
    tracing_indicatif::suspend_tracing_indicatif(|| println!("{line}"));
}

/// Runs `f` (which prints to stdout or stderr) with the bars taken off the terminal, and
/// puts them back after.
pub fn suspend<R>(f: impl FnOnce() -> R) -> R {
    tracing_indicatif::suspend_tracing_indicatif(f)
}
