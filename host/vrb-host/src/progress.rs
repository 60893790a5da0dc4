//! The one progress bar every long command draws on stderr.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `total` steps (0: set later) named `prefix`, counting `unit`s
/// (empty: bare counts); `set_message` adds live figures after the count.
pub fn bar(total: u64, prefix: impl Into<String>, unit: &str) -> ProgressBar {
    let pb = ProgressBar::new(total);
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    let template = format!(
        "{{prefix}} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}}{unit} {{msg}} (eta {{eta}})"
    );
    pb.set_style(
        ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_prefix(prefix.into());
    pb
}
