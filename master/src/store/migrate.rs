//! The one schema-migration path of the master's three SQLite files.
//!
//! Each file kind has a [`Schema`]: an ordered list of migrations, migration k taking the file
//! from version k − 1 to k (version 0 is an empty file). A file records its version in
//! `PRAGMA user_version`. Files made before versions were recorded there (user_version 0 with
//! their tables present) are recognised by their contents as version 1, and are not rewritten:
//! opening one changes nothing in it. A later schema is one more migration in the list, applied
//! in one transaction when a writer opens an older file; readers never migrate, they read the
//! versions they know and refuse newer ones with a message naming both.

use anyhow::{Context, bail};
use rusqlite::{Connection, OptionalExtension};

/// A file kind's schema history.
pub(crate) struct Schema {
    /// The file kind, for messages ("run store", "run index", "experiment table").
    pub(crate) kind: &'static str,
    /// Migration k (from 1) takes version k − 1 to k.
    pub(crate) migrations: &'static [Migration],
    /// The version of a file whose `user_version` is 0, judged by its contents: `Some(1)` for
    /// the files made before versions were recorded, `None` for an empty file.
    pub(crate) legacy: fn(&Connection) -> anyhow::Result<Option<u32>>,
}

/// One step of a schema's history.
pub(crate) enum Migration {
    /// Statements run as one batch.
    Sql(&'static str),
    /// A step that needs code (e.g. recompressing stored data), given the step's transaction.
    Code(fn(&rusqlite::Transaction<'_>) -> anyhow::Result<()>),
}

impl Schema {
    /// The newest version this build writes.
    pub(crate) fn latest(&self) -> u32 {
        self.migrations.len() as u32
    }
}

/// Whether `table` exists in the main database.
pub(crate) fn has_table(conn: &Connection, table: &str) -> anyhow::Result<bool> {
    Ok(conn
        .query_row(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?1",
            [table],
            |_| Ok(()),
        )
        .optional()?
        .is_some())
}

/// The version of an open file (0: empty).
pub(crate) fn version(conn: &Connection, schema: &Schema) -> anyhow::Result<u32> {
    let recorded: u32 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
    if recorded > 0 {
        return Ok(recorded);
    }
    Ok((schema.legacy)(conn)?.unwrap_or(0))
}

/// Refuses a file newer than this build reads.
fn check_known(version: u32, schema: &Schema) -> anyhow::Result<()> {
    if version > schema.latest() {
        bail!(
            "the {} has schema version {version}; this build reads versions up to {} (use a newer modbots)",
            schema.kind,
            schema.latest()
        );
    }
    Ok(())
}

/// Brings a file opened for writing to the latest version: each missing migration in its own
/// immediate transaction, which re-reads the version under the write lock (so two writers of a
/// shared file never both apply one) and sets `user_version` with it. A file already at the
/// latest version (today's files included) is not written. Returns the version.
pub(crate) fn migrate(conn: &mut Connection, schema: &Schema) -> anyhow::Result<u32> {
    let at = version(conn, schema)?;
    check_known(at, schema)?;
    if at == schema.latest() {
        return Ok(at);
    }
    loop {
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        let at = version(&tx, schema)?;
        check_known(at, schema)?;
        if at == schema.latest() {
            tx.commit()?;
            return Ok(at);
        }
        match &schema.migrations[at as usize] {
            Migration::Sql(batch) => tx.execute_batch(batch).map_err(anyhow::Error::from),
            Migration::Code(step) => step(&tx),
        }
        .with_context(|| format!("cannot migrate the {} to version {}", schema.kind, at + 1))?;
        tx.pragma_update(None, "user_version", at + 1)?;
        tx.commit()?;
    }
}

/// Refuses, before anything is written, a file opened for writing whose version is newer than
/// this build knows.
pub(crate) fn check_writable(conn: &Connection, schema: &Schema) -> anyhow::Result<()> {
    check_known(version(conn, schema)?, schema)
}

/// Checks that a file opened for reading is a version this build reads (and not empty).
pub(crate) fn check_readable(conn: &Connection, schema: &Schema) -> anyhow::Result<u32> {
    let at = version(conn, schema)?;
    if at == 0 {
        bail!("not a modbots {} (it has none of its tables)", schema.kind);
    }
    check_known(at, schema)?;
    Ok(at)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEST: Schema = Schema {
        kind: "test file",
        migrations: &[
            Migration::Sql("CREATE TABLE a (x INTEGER);"),
            Migration::Code(|tx| {
                tx.execute_batch("ALTER TABLE a ADD COLUMN y INTEGER;")?;
                Ok(())
            }),
        ],
        legacy: |c| Ok(has_table(c, "a")?.then_some(1)),
    };

    #[test]
    fn files_migrate_step_by_step_and_legacy_files_are_version_1() {
        let mut fresh = Connection::open_in_memory().unwrap();
        assert_eq!(version(&fresh, &TEST).unwrap(), 0);
        assert_eq!(migrate(&mut fresh, &TEST).unwrap(), 2);
        fresh
            .execute("INSERT INTO a (x, y) VALUES (1, 2)", [])
            .unwrap();

        // A file made before versions were recorded: version 1 by its contents.
        let mut legacy = Connection::open_in_memory().unwrap();
        legacy.execute_batch("CREATE TABLE a (x INTEGER);").unwrap();
        assert_eq!(version(&legacy, &TEST).unwrap(), 1);
        assert_eq!(check_readable(&legacy, &TEST).unwrap(), 1);
        assert_eq!(migrate(&mut legacy, &TEST).unwrap(), 2);
        legacy
            .execute("INSERT INTO a (x, y) VALUES (1, 2)", [])
            .unwrap();

        // A newer file is refused, by readers and writers alike, naming both versions.
        let mut newer = Connection::open_in_memory().unwrap();
        newer.pragma_update(None, "user_version", 3).unwrap();
        let e = migrate(&mut newer, &TEST).unwrap_err().to_string();
        assert!(
            e.contains("schema version 3") && e.contains("up to 2"),
            "{e}"
        );
        assert!(check_readable(&newer, &TEST).is_err());
        let empty = Connection::open_in_memory().unwrap();
        assert!(
            check_readable(&empty, &TEST)
                .unwrap_err()
                .to_string()
                .contains("not a modbots test file")
        );
    }
}
