//! The binaries' one logging story (`cli` feature): every library module reports through
//! `tracing`, and the binaries install this subscriber once, at start.
//!
//! * **stderr** gets `<program>: <message>` (then the event's fields, if any, as `name=value`)
//!   for events at INFO and above, the lines a user of the command line reads (a worker that
//!   left the pool, a requeued job, an experiment that started). Events whose target is
//!   [`RECORD`] (one per committed generation, say) are for the log file only.
//! * **a log file** (a run's `run.log`, a sweep's `sweep.log`, the service's `serve.log`), once
//!   [`LogFile::open`] names it: every event at INFO and above, with its time, level and fields.
//!
//! What a command prints as its result (JSON, tables, `validate` errors) is not logging and
//! does not go through here.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::{Arc, Mutex};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields, MakeWriter};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::{Layer, filter};

/// The target of events meant for the log file only: `tracing::info!(target: RECORD, ...)`.
pub const RECORD: &str = "modbots::record";

/// The log file of the process, once one is opened: a cloneable handle that the file layer
/// writes through (nothing is written before [`LogFile::open`]).
#[derive(Clone, Default)]
pub struct LogFile(Arc<Mutex<Option<std::fs::File>>>);

impl LogFile {
    /// Appends every later event to `path` (created if missing). A second call switches files.
    pub fn open(&self, path: &Path) -> std::io::Result<()> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        *self.0.lock().expect("log file lock") = Some(file);
        Ok(())
    }
}

/// The writer of one event into the log file (or nowhere).
pub struct FileWriter(Arc<Mutex<Option<std::fs::File>>>);

impl std::io::Write for FileWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self.0.lock().expect("log file lock").as_mut() {
            Some(f) => f.write(buf),
            None => Ok(buf.len()),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match self.0.lock().expect("log file lock").as_mut() {
            Some(f) => f.flush(),
            None => Ok(()),
        }
    }
}

impl<'a> MakeWriter<'a> for LogFile {
    type Writer = FileWriter;

    fn make_writer(&'a self) -> FileWriter {
        FileWriter(self.0.clone())
    }
}

/// Formats an event for stderr as `<program>: <message> name=value ...`, without time or level.
struct Terse {
    program: &'static str,
}

/// Collects an event's message and its other fields.
#[derive(Default)]
struct Message {
    text: String,
    fields: String,
}

impl Visit for Message {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.text.push_str(value);
        } else {
            let _ = write!(self.fields, " {}={value:?}", field.name());
        }
    }

    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.text, "{value:?}");
        } else {
            let _ = write!(self.fields, " {}={value:?}", field.name());
        }
    }
}

impl<S, N> FormatEvent<S, N> for Terse
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> std::fmt::Result {
        let mut message = Message::default();
        event.record(&mut message);
        writeln!(
            writer,
            "{}: {}{}",
            self.program, message.text, message.fields
        )
    }
}

/// Installs the process's subscriber: terse lines on stderr and, once opened, the returned log
/// file. Call once, at the start of `main`; a second call leaves the first subscriber in place.
pub fn init(program: &'static str) -> LogFile {
    let file = LogFile::default();
    let stderr = tracing_subscriber::fmt::layer()
        .event_format(Terse { program })
        .with_writer(std::io::stderr)
        .with_filter(filter::filter_fn(|m| {
            *m.level() <= Level::INFO && m.target() != RECORD
        }));
    let to_file = tracing_subscriber::fmt::layer()
        .with_ansi(false)
        .with_target(false)
        .with_writer(file.clone())
        .with_filter(filter::LevelFilter::INFO);
    let subscriber = tracing_subscriber::registry().with(stderr).with(to_file);
    let _ = tracing::subscriber::set_global_default(subscriber);
    file
}
