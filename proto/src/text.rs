//! Error text fit for a terminal.

/// Longest line of a parser's message shown as it is.
pub const MAX_LINE_CHARS: usize = 200;

/// A parser's message with every line longer than [`MAX_LINE_CHARS`] cut to that length and
/// marked: TOML's errors quote the offending source line (and put a caret under the column),
/// and a file of one 500 KB line would otherwise be printed whole.
pub fn clip_long_lines(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(4 * MAX_LINE_CHARS));
    for (i, line) in message.split('\n').enumerate() {
        if i > 0 {
            out.push('\n');
        }
        let chars = line.chars().count();
        if chars > MAX_LINE_CHARS {
            out.extend(line.chars().take(MAX_LINE_CHARS));
            out.push_str(&format!(" … ({} more characters)", chars - MAX_LINE_CHARS));
        } else {
            out.push_str(line);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_lines_are_cut_and_short_ones_kept() {
        let long = "x".repeat(500_000);
        let message =
            format!("TOML parse error at line 1, column 9\n  |\n1 | {long}\n  |   ^\nbad");
        let clipped = clip_long_lines(&message);
        assert!(clipped.len() < 400, "{} bytes", clipped.len());
        assert!(clipped.starts_with("TOML parse error at line 1, column 9\n  |\n1 | xxx"));
        assert!(
            clipped.contains(" … (499804 more characters)\n  |   ^\nbad"),
            "{clipped}"
        );
        assert_eq!(clip_long_lines("short\nlines"), "short\nlines");
    }
}
