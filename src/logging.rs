//! Logs written to stderr by a thread of their own: a node's control thread formats its line
//! and hands it over, and never waits on a slow terminal or a journald pipe that is full.
//! Lines that find the queue full are dropped and counted, and the count is written with the
//! next line that gets through.

use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};

/// Lines waiting to be written before new ones are dropped.
const QUEUE: usize = 1024;

/// Hands formatted lines to the writer thread (a `MakeWriter` for `tracing_subscriber`).
#[derive(Clone)]
pub struct LogWriter {
    tx: SyncSender<Vec<u8>>,
    dropped: Arc<AtomicU64>,
}

/// Keeps the writer thread; dropping it writes what is queued and waits for that.
pub struct LogGuard {
    writer: LogWriter,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LogWriter {
    /// The writer and the guard that flushes it at exit.
    pub fn stderr() -> (LogWriter, LogGuard) {
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let thread = std::thread::Builder::new()
            .name("torus-log".into())
            .spawn({
                let dropped = dropped.clone();
                move || write_lines(&rx, &dropped)
            })
            .ok();
        let writer = LogWriter { tx, dropped };
        (writer.clone(), LogGuard { writer, thread })
    }
}

fn write_lines(rx: &Receiver<Vec<u8>>, dropped: &AtomicU64) {
    let mut err = std::io::stderr();
    // An empty line is the guard's "write what you have and stop" (events are never empty).
    while let Ok(line) = rx.recv() {
        if line.is_empty() {
            break;
        }
        let lost = dropped.swap(0, Ordering::Relaxed);
        if lost > 0 {
            let _ = writeln!(err, "({lost} log lines dropped: the log could not keep up)");
        }
        let _ = err.write_all(&line);
    }
}

impl Drop for LogGuard {
    fn drop(&mut self) {
        // Behind every line already queued; the subscriber keeps its writer to the end.
        if let Some(t) = self.thread.take()
            && self.writer.tx.send(Vec::new()).is_ok()
        {
            let _ = t.join();
        }
    }
}

/// One event's line, sent when tracing is done writing it.
pub struct LineWriter {
    buf: Vec<u8>,
    writer: LogWriter,
}

impl Write for LineWriter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for LineWriter {
    fn drop(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        let line = std::mem::take(&mut self.buf);
        match self.writer.tx.try_send(line) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.writer.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LogWriter {
    type Writer = LineWriter;
    fn make_writer(&'a self) -> LineWriter {
        LineWriter {
            buf: Vec::with_capacity(256),
            writer: self.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::fmt::MakeWriter;

    #[test]
    fn a_full_queue_drops_and_counts_and_never_blocks() {
        let (tx, rx) = std::sync::mpsc::sync_channel(2);
        let w = LogWriter {
            tx,
            dropped: Arc::new(AtomicU64::new(0)),
        };
        for i in 0..5 {
            let mut line = w.make_writer();
            let _ = writeln!(line, "line {i}");
        }
        assert_eq!(w.dropped.load(Ordering::Relaxed), 3);
        assert_eq!(rx.try_recv().ok(), Some(b"line 0\n".to_vec()));
        assert_eq!(rx.try_recv().ok(), Some(b"line 1\n".to_vec()));
    }
}
