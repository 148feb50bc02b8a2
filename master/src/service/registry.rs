//! The service's own table of experiments, `experiments.sqlite` in the data directory: what was
//! submitted (request id, name, resolved configuration) and how far it got. Each experiment's
//! generations live in its own run store (`runs/<id>/run.sqlite`), so the table stays small and
//! an experiment directory can be analysed like any run.

use super::experiment::State;
use anyhow::Context;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::Path;

/// One submitted experiment as stored.
#[derive(Debug, Clone)]
pub(crate) struct Row {
    pub(crate) id: String,
    pub(crate) request_id: String,
    pub(crate) name: String,
    pub(crate) config_toml: String,
    pub(crate) state: State,
    pub(crate) error: String,
    pub(crate) submitted_unix: i64,
}

pub(crate) struct Registry {
    conn: Connection,
}

impl Registry {
    pub(crate) fn open(path: &Path) -> anyhow::Result<Registry> {
        let conn = Connection::open(path)
            .with_context(|| format!("cannot open the experiment table {}", path.display()))?;
        conn.busy_timeout(std::time::Duration::from_secs(30))?;
        conn.execute_batch(
            "PRAGMA synchronous = FULL;
             CREATE TABLE IF NOT EXISTS experiments (
                 seq INTEGER PRIMARY KEY AUTOINCREMENT,
                 id TEXT NOT NULL UNIQUE,
                 request_id TEXT NOT NULL UNIQUE,
                 name TEXT NOT NULL,
                 config TEXT NOT NULL,
                 state TEXT NOT NULL,
                 error TEXT NOT NULL DEFAULT '',
                 submitted_unix INTEGER NOT NULL
             );",
        )?;
        Ok(Registry { conn })
    }

    /// Every experiment, oldest first. A row whose state is unknown is an error naming it, not
    /// a silently dropped experiment.
    pub(crate) fn all(&self) -> anyhow::Result<Vec<Row>> {
        let mut q = self.conn.prepare(
            "SELECT id, request_id, name, config, state, error, submitted_unix FROM experiments ORDER BY seq",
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
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (id, request_id, name, config_toml, state, error, submitted_unix) = row?;
            let state = State::parse(&state)
                .with_context(|| format!("experiment {id} has an unknown state {state:?}"))?;
            out.push(Row {
                id,
                request_id,
                name,
                config_toml,
                state,
                error,
                submitted_unix,
            });
        }
        Ok(out)
    }

    /// The experiment a request id created, if any.
    pub(crate) fn by_request(&self, request_id: &str) -> anyhow::Result<Option<String>> {
        Ok(self
            .conn
            .query_row(
                "SELECT id FROM experiments WHERE request_id = ?1",
                [request_id],
                |r| r.get(0),
            )
            .optional()?)
    }

    /// Records a new experiment, queued, and returns its id (`exp-0001`, `exp-0002`, …).
    pub(crate) fn insert(
        &mut self,
        request_id: &str,
        name: &str,
        config_toml: &str,
        submitted_unix: i64,
    ) -> anyhow::Result<String> {
        let tx = self.conn.transaction()?;
        let next: i64 = tx.query_row(
            "SELECT COALESCE(MAX(seq), 0) + 1 FROM experiments",
            [],
            |r| r.get(0),
        )?;
        let id = format!("exp-{next:04}");
        tx.execute(
            "INSERT INTO experiments (seq, id, request_id, name, config, state, submitted_unix)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![
                next,
                id,
                request_id,
                name,
                config_toml,
                State::Queued.as_str(),
                submitted_unix
            ],
        )?;
        tx.commit()?;
        Ok(id)
    }

    pub(crate) fn set_state(&self, id: &str, state: State, error: &str) -> anyhow::Result<()> {
        self.conn.execute(
            "UPDATE experiments SET state = ?2, error = ?3 WHERE id = ?1",
            params![id, state.as_str(), error],
        )?;
        Ok(())
    }
}
