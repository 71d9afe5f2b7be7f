//! Text that came from a file or a peer, made safe for the engine's one-line messages: they go
//! to operator logs, `error:` lines and websocket replies, where a newline would split one
//! message into two and an unbounded reason could flood a log.

/// Control characters escaped (`\n`, `\u{1b}`, …), everything else kept as it is (quotes
/// included): for names and values quoted out of a file or a message.
pub fn escape_controls(text: &str) -> String {
    text.chars()
        .map(|c| match c.is_control() {
            true => c.escape_default().to_string(),
            false => c.to_string(),
        })
        .collect()
}

/// The longest reason [`one_line`] keeps, in bytes (cut at a character boundary, then `…`).
pub const MAX_REASON_BYTES: usize = 1000;

/// Every run of whitespace (newlines included) as one space, and at most
/// [`MAX_REASON_BYTES`]: for a decoder's or a library's message passed on to a user.
pub fn one_line(reason: &str) -> String {
    let mut s: String = reason.split_whitespace().collect::<Vec<_>>().join(" ");
    if s.len() > MAX_REASON_BYTES {
        let mut cut = MAX_REASON_BYTES;
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push('…');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_controls_and_keeps_the_rest() {
        assert_eq!(escape_controls("a\nb\t\"c\"\u{1b}"), "a\\nb\\t\"c\"\\u{1b}");
    }

    #[test]
    fn one_line_joins_whitespace_and_bounds_length() {
        assert_eq!(
            one_line(" io error:\n  broken\r\npipe \n"),
            "io error: broken pipe"
        );
        let long = "é".repeat(MAX_REASON_BYTES);
        let cut = one_line(&long);
        assert!(cut.ends_with('…'));
        assert!(cut.len() <= MAX_REASON_BYTES + '…'.len_utf8());
        assert_eq!(
            cut.trim_end_matches('…').chars().count(),
            MAX_REASON_BYTES / 2
        );
    }
}
