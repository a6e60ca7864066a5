//! Progress of a long command on stderr: one line rewritten in place on a terminal, a
//! plain line every tenth of the way (and at the end) when stderr is a file or a pipe.

use std::io::{IsTerminal, Write};

/// Show `line`, the state after `done` of `total` items.
pub fn show(done: usize, total: usize, line: &str) {
    let mut e = std::io::stderr().lock();
    if std::io::stderr().is_terminal() {
        let _ = write!(e, "\r{line}\x1b[K");
        if done == total {
            let _ = writeln!(e);
        }
    } else if done == total || done.is_multiple_of((total / 10).max(1)) {
        let _ = writeln!(e, "{line}");
    }
}
