//! The one font every PNG uses, embedded so plots need no system fontconfig.

use std::sync::Once;

static DEJAVU_SANS: &[u8] = include_bytes!("../../data/fonts/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers DejaVu Sans as plotters' "sans-serif" family; idempotent.
pub fn register() {
    REGISTER.call_once(|| {
        // The embedded bytes are a valid TTF; a failure here can only be a build defect,
        // and plots then lack text rather than aborting the run.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            DEJAVU_SANS,
        );
    });
}
