//! Standard output that a closed pipe does not stop: `fusekit compare … | head -3` must
//! still write its files and exit 0.

use std::fmt::Display;
use std::io::{ErrorKind, Write};

/// Prints lines to stdout. A broken pipe (the reader went away) silences the rest of the
/// printing; any other write error is kept for [`Console::error`], so that a full disk
/// under a redirected stdout is not lost either.
#[derive(Debug, Default)]
pub struct Console {
    closed: bool,
    error: Option<std::io::Error>,
}

impl Console {
    /// Prints `text` and a newline, unless stdout is closed.
    pub fn line(&mut self, text: impl Display) {
        if self.closed {
            return;
        }
        let mut out = std::io::stdout().lock();
        if let Err(e) = writeln!(out, "{text}").and_then(|()| out.flush()) {
            self.closed = true;
            if e.kind() != ErrorKind::BrokenPipe {
                self.error = Some(e);
            }
        }
    }

    /// The first write error other than a broken pipe, if any.
    pub fn error(&mut self) -> Option<std::io::Error> {
        self.error.take()
    }
}

/// Prints to stderr, ignoring a closed stderr (there is nowhere left to report it).
pub fn warn(text: impl Display) {
    let _ = writeln!(std::io::stderr().lock(), "{text}");
}
