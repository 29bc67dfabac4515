//! Progress on a terminal: a bar with its count, rate and time left (indicatif). Off a
//! terminal the bar is hidden and callers print plain periodic lines instead.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A bar toward `total` of `unit`, starting at `done`; hidden when stderr is not a terminal.
pub fn bar(total: u64, done: u64, unit: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    let template = format!(
        "{{elapsed_precise}} [{{wide_bar}}] {{human_pos}}/{{human_len}} {unit} \
         ({{per_sec}}, {{eta}} left) {{msg}}"
    );
    if let Ok(style) = ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_position(done);
    bar.reset_eta();
    bar
}
