//! Progress bars on stderr for long work.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` steps labelled `label`; `unit` names the steps, and the message slot
/// (`{msg}`) shows whatever the caller sets, such as the loss.
pub fn bar(len: u64, label: &str, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    let template = format!(
        "{{spinner}} {label} [{{bar:30}}] {{pos}}/{{len}} {unit} {{msg}} {{per_sec}} eta {{eta}}"
    );
    bar.set_style(
        ProgressStyle::with_template(&template)
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
}
