//! A status line for long-running commands: redrawn in place on a terminal, and on anything
//! else (a file, a pipe, a CI log) one plain line per second, so a log holds readable lines
//! instead of one endless line of carriage returns.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// How often a terminal's line is redrawn, and a log's line written.
const REDRAW: Duration = Duration::from_millis(200);
const LOG_EVERY: Duration = Duration::from_secs(1);

pub struct LiveLine {
    terminal: bool,
    last: Option<Instant>,
    drawn: bool,
}

impl LiveLine {
    /// For stderr, where status lines go.
    pub fn stderr() -> Self {
        Self::new(std::io::stderr().is_terminal())
    }

    pub fn new(terminal: bool) -> Self {
        Self {
            terminal,
            last: None,
            drawn: false,
        }
    }

    /// Whether a line is due now; build the line only then.
    pub fn due(&self) -> bool {
        let every = if self.terminal { REDRAW } else { LOG_EVERY };
        self.last.is_none_or(|t| t.elapsed() >= every)
    }

    /// Show `line` if it is due.
    pub fn show(&mut self, line: &str) {
        if self.due() {
            self.last = Some(Instant::now());
            self.write(line);
        }
    }

    /// The last state, shown whether due or not, and the terminal's line ended.
    pub fn finish(&mut self, line: &str) {
        self.write(line);
        if self.terminal && self.drawn {
            eprintln!();
        }
        self.drawn = false;
    }

    fn write(&mut self, line: &str) {
        let mut err = std::io::stderr().lock();
        // A status line that cannot be written is not worth failing the command for.
        let _ = if self.terminal {
            // Clear what a longer previous line left.
            write!(err, "\r{line}\x1b[K")
        } else {
            writeln!(err, "{line}")
        };
        let _ = err.flush();
        self.drawn = true;
    }
}

impl torus_recording::Progress for LiveLine {
    fn due(&self) -> bool {
        LiveLine::due(self)
    }
    fn show(&mut self, line: &str) {
        LiveLine::show(self, line)
    }
    fn finish(&mut self, line: &str) {
        LiveLine::finish(self, line)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_gets_a_line_a_second_a_terminal_five() {
        let mut log = LiveLine::new(false);
        assert!(log.due());
        log.show("first");
        assert!(!log.due(), "the next line waits a second");
        let term = LiveLine::new(true);
        assert!(term.due());
    }
}
