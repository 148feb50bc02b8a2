//! The experiment table of `modbots serve`: `experiments.sqlite` in the data directory, what was
//! submitted (request id, name, resolved configuration) and how far it got. Each experiment's
//! generations live in its own run store (`runs/<id>/run.sqlite`), so the table stays small and
//! an experiment directory can be analysed like any run.

use super::migrate::{self, Migration, Schema, has_table};
use anyhow::Context;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// How every experiment's id begins (`exp-0001`, `exp-0002`, …, in submission order). The
/// service names an experiment's thread by its id, which `modbots bench-cluster` relies on to
/// tell the experiments' CPU from the runtime's.
pub const EXPERIMENT_ID_PREFIX: &str = "exp-";

/// The table's file name, in the service's data directory.
pub const EXPERIMENT_TABLE_FILE: &str = "experiments.sqlite";

const SCHEMA: Schema = Schema {
    kind: "experiment table",
    migrations: &[
        Migration::Sql(
            "CREATE TABLE IF NOT EXISTS experiments (
             seq INTEGER PRIMARY KEY AUTOINCREMENT,
             id TEXT NOT NULL UNIQUE,
             request_id TEXT NOT NULL UNIQUE,
             name TEXT NOT NULL,
             config TEXT NOT NULL,
             state TEXT NOT NULL,
             error TEXT NOT NULL DEFAULT '',
             submitted_unix INTEGER NOT NULL
         );",
        ),
        // Version 2: each experiment's share of the workers.
        Migration::Sql("ALTER TABLE experiments ADD COLUMN weight INTEGER NOT NULL DEFAULT 1;"),
    ],
    legacy: |c| Ok(has_table(c, "experiments")?.then_some(1)),
};

/// Where an experiment is in its life. The one list of states: the table stores [`name`], the
/// service's proto conversion maps each to its wire value, clients print [`name`].
///
/// [`name`]: ExperimentState::name
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExperimentState {
    /// Submitted, not started.
    Queued,
    /// Its run loop is going (or it was going when the service stopped: it resumes).
    Running,
    /// Every generation is committed.
    Finished,
    /// Cancelled by a client; its committed generations stay.
    Cancelled,
    /// Ended by an error.
    Failed,
}

impl ExperimentState {
    /// Every state.
    pub const ALL: [ExperimentState; 5] = [
        ExperimentState::Queued,
        ExperimentState::Running,
        ExperimentState::Finished,
        ExperimentState::Cancelled,
        ExperimentState::Failed,
    ];

    /// The state's name, as stored and printed.
    pub fn name(self) -> &'static str {
        match self {
            ExperimentState::Queued => "queued",
            ExperimentState::Running => "running",
            ExperimentState::Finished => "finished",
            ExperimentState::Cancelled => "cancelled",
            ExperimentState::Failed => "failed",
        }
    }

    /// The state a name stands for.
    pub fn from_name(s: &str) -> Option<ExperimentState> {
        ExperimentState::ALL.into_iter().find(|st| st.name() == s)
    }

    /// No more generations will come.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            ExperimentState::Finished | ExperimentState::Cancelled | ExperimentState::Failed
        )
    }
}

/// One submitted experiment as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentRow {
    /// The service's id (`exp-0001`, …).
    pub id: String,
    /// The client's request id (idempotency key).
    pub request_id: String,
    /// The client's label.
    pub name: String,
    /// The resolved configuration as TOML.
    pub config_toml: String,
    /// Where it is in its life.
    pub state: ExperimentState,
    /// Why it failed (empty otherwise).
    pub error: String,
    /// When it was submitted, s since the Unix epoch.
    pub submitted_unix: i64,
    /// Its share of the workers: dispatch slots per worker thread (1 for experiments of
    /// schema version 1).
    pub weight: u32,
}

/// The open experiment table.
pub struct ExperimentTable {
    conn: Connection,
}

impl ExperimentTable {
    /// Opens (creating if needed) the table at `path`.
    pub fn open(path: &Path) -> anyhow::Result<ExperimentTable> {
        let mut conn = Connection::open(path)
            .with_context(|| format!("cannot open the experiment table {}", path.display()))?;
        conn.busy_timeout(std::time::Duration::from_secs(30))?;
        // Durable when a statement returns, and readable by other processes meanwhile (a
        // rollback journal, not WAL, whose shared memory does not work across the hosts of a
        // network filesystem). The journal is kept between transactions, its header zeroed,
        // rather than created and deleted in each, so that a change costs no update of the
        // data directory (docs/campaign.md, "Slots that start on time").
        conn.execute_batch(
            "PRAGMA journal_mode = PERSIST;
             PRAGMA synchronous = FULL;",
        )?;
        migrate::migrate(&mut conn, &SCHEMA)
            .with_context(|| format!("the experiment table {}", path.display()))?;
        Ok(ExperimentTable { conn })
    }

    /// Every experiment, oldest first. A row whose state is unknown is an error naming it, not
    /// a silently dropped experiment.
    pub fn all(&self) -> anyhow::Result<Vec<ExperimentRow>> {
        let mut q = self.conn.prepare(
            "SELECT id, request_id, name, config, state, error, submitted_unix, weight FROM experiments ORDER BY seq",
        )?;
        let rows = q.query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, String>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, String>(3)?,
                r.get::<_, String>(4)?,
                r.get::<_, String>(5)?,
                r.get::<_, i64>(6)?,
                r.get::<_, u32>(7)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, request_id, name, config_toml, state, error, submitted_unix, weight) = row?;
            let state = ExperimentState::from_name(&state)
                .with_context(|| format!("experiment {id} has an unknown state {state:?}"))?;
            out.push(ExperimentRow {
                id,
                request_id,
                name,
                config_toml,
                state,
                error,
                submitted_unix,
                weight,
            });
        }
        Ok(out)
    }

    /// The experiment a request id created, if any.
    pub fn by_request(&self, request_id: &str) -> anyhow::Result<Option<String>> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM experiments WHERE request_id = ?1",
                [request_id],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// Records a new experiment, queued, and returns its row (its id is `exp-0001`,
    /// `exp-0002`, …).
    pub fn insert(
        &mut self,
        request_id: &str,
        name: &str,
        config_toml: &str,
        weight: u32,
        submitted_unix: i64,
    ) -> anyhow::Result<ExperimentRow> {
        let tx = self.conn.transaction()?;
        let next: i64 = tx.query_row(
            "SELECT COALESCE(MAX(seq), 0) + 1 FROM experiments",
            [],
            |r| r.get(0),
        )?;
        let id = format!("{EXPERIMENT_ID_PREFIX}{next:04}");
        tx.execute(
            "INSERT INTO experiments (seq, id, request_id, name, config, state, submitted_unix, weight)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
            params![
                next,
                id,
                request_id,
                name,
                config_toml,
                ExperimentState::Queued.name(),
                submitted_unix,
                weight
            ],
        )?;
        tx.commit()?;
        Ok(ExperimentRow {
            id,
            request_id: request_id.to_string(),
            name: name.to_string(),
            config_toml: config_toml.to_string(),
            state: ExperimentState::Queued,
            error: String::new(),
            submitted_unix,
            weight,
        })
    }

    /// Records an experiment's state (and why, for a failure).
    pub fn set_state(&self, id: &str, state: ExperimentState, error: &str) -> anyhow::Result<()> {
        self.conn.execute(
            "UPDATE experiments SET state = ?2, error = ?3 WHERE id = ?1",
            params![id, state.name(), error],
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A table of schema version 1, as `modbots serve` wrote it before weights, becomes version
    /// 2 when a service opens it: every experiment kept, each of weight 1.
    #[test]
    fn a_version_1_table_is_migrated_with_its_experiments_kept() {
        let dir = std::env::temp_dir().join(format!("modbots-exp-table-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(EXPERIMENT_TABLE_FILE);
        let _ = std::fs::remove_file(&path);
        {
            let c = Connection::open(&path).unwrap();
            let Migration::Sql(version_1) = SCHEMA.migrations[0] else {
                unreachable!("version 1 is SQL")
            };
            c.execute_batch(version_1).unwrap();
            c.execute(
                "INSERT INTO experiments (seq, id, request_id, name, config, state, submitted_unix)
                 VALUES (1, 'exp-0001', 'r1', 'first', 'controller = \"sine\"', 'running', 7)",
                [],
            )
            .unwrap();
        }
        let mut table = ExperimentTable::open(&path).unwrap();
        let rows = table.all().unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(
            (rows[0].id.as_str(), rows[0].state, rows[0].weight),
            ("exp-0001", ExperimentState::Running, 1)
        );
        let second = table
            .insert("r2", "", "controller = \"copy\"", 3, 8)
            .unwrap();
        assert_eq!((second.id.as_str(), second.weight), ("exp-0002", 3));
        let version: u32 = table
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(version, 2);
        drop(table);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
