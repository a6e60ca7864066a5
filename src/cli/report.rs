//! How the binary prints an error: the message, then each cause that adds something.
//!
//! Our library errors put their cause in their own message *and* keep it as their
//! `source` (a log line then carries the whole story), so printing every link of the
//! chain, as `anyhow`'s default does, repeats the same text two or three times. Here a
//! cause is printed only when the text above does not already contain it.

use std::fmt::Write;

/// `Error: <message>` and the causes not already said, one per line, ending in a newline.
pub fn render(e: &anyhow::Error) -> String {
    let mut out = String::new();
    let mut said = String::new();
    for (i, cause) in e.chain().enumerate() {
        let text = clean(&cause.to_string());
        if i > 0 && said.contains(text.as_str()) {
            continue;
        }
        if i == 0 {
            let _ = writeln!(out, "Error: {text}");
        } else {
            if said.lines().count() == 1 {
                out.push_str("\nCaused by:\n");
            }
            let _ = writeln!(out, "    {text}");
        }
        said.push_str(&text);
        said.push('\n');
    }
    out
}

/// Control characters (bytes of a binary file quoted in a message) shown as `\u{..}`
/// escapes, so an error never rewrites the operator's terminal.
pub fn clean(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_control() && c != '\n' && c != '\t' {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("inner failed: disk")]
    struct Inner;

    #[derive(Debug, thiserror::Error)]
    #[error("outer step: inner failed: disk")]
    struct Outer(#[source] Inner);

    #[test]
    fn causes_already_in_the_message_are_not_repeated() {
        let e = anyhow::Error::new(Outer(Inner)).context("install refused");
        let text = render(&e);
        assert_eq!(
            text,
            "Error: install refused\n\nCaused by:\n    outer step: inner failed: disk\n"
        );
    }

    #[test]
    fn a_new_cause_is_printed() {
        let e = anyhow::anyhow!("root cause").context("while doing it");
        assert_eq!(
            render(&e),
            "Error: while doing it\n\nCaused by:\n    root cause\n"
        );
    }

    #[test]
    fn control_characters_are_escaped() {
        assert_eq!(
            clean("bad \u{1b}[2J bytes\u{0}"),
            "bad \\u{1b}[2J bytes\\u{0}"
        );
    }
}
