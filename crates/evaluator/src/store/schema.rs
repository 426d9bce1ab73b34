//! The database's tables and how a store written by an older version is brought up to
//! date: columns added since the first schema, and the per-scene summaries table built from
//! the rows it holds.

use std::collections::BTreeSet;

use rusqlite::Connection;

pub(super) const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    checkpoint TEXT NOT NULL,
    split TEXT NOT NULL,
    tasks INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    greedy INTEGER NOT NULL,
    state INTEGER NOT NULL,
    step INTEGER NOT NULL DEFAULT 0,
    variant TEXT NOT NULL DEFAULT '',
    total INTEGER NOT NULL DEFAULT 0,
    error TEXT NOT NULL DEFAULT '',
    created INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    job TEXT NOT NULL,
    scene TEXT NOT NULL,
    task INTEGER NOT NULL,
    success INTEGER NOT NULL,
    spl REAL NOT NULL,
    collisions INTEGER NOT NULL,
    actions INTEGER NOT NULL,
    shortest INTEGER NOT NULL,
    PRIMARY KEY (job, scene, task)
);
";

/// Per (job, scene) sums of the episode rows, kept up to date with every chunk of rows
/// stored, so that listing jobs reads one row per scene instead of every episode.
const SUMMARIES: &str = "
CREATE TABLE scene_summaries (
    job TEXT NOT NULL,
    scene TEXT NOT NULL,
    episodes INTEGER NOT NULL,
    success REAL NOT NULL,
    spl REAL NOT NULL,
    collisions REAL NOT NULL,
    PRIMARY KEY (job, scene)
);
";

/// Recomputes the summary of one (job, scene) from its rows.
pub(super) const RESUMMARISE: &str = "INSERT OR REPLACE INTO scene_summaries (job, scene, episodes, success, spl, collisions) SELECT job, scene, COUNT(*), SUM(success), SUM(spl), SUM(collisions) FROM episodes WHERE job = ?1 AND scene = ?2 GROUP BY job, scene";

/// Creates the summaries table of a store that predates it, from the rows it holds.
pub(super) fn add_summaries(conn: &Connection) -> rusqlite::Result<()> {
    let present: i64 = conn.query_row(
        "SELECT COUNT(*) FROM sqlite_master WHERE type = 'table' AND name = 'scene_summaries'",
        [],
        |r| r.get(0),
    )?;
    if present == 0 {
        conn.execute_batch(SUMMARIES)?;
        let built = conn.execute(
            "INSERT INTO scene_summaries (job, scene, episodes, success, spl, collisions) SELECT job, scene, COUNT(*), SUM(success), SUM(spl), SUM(collisions) FROM episodes GROUP BY job, scene",
            [],
        )?;
        tracing::debug!(summaries = built, "results store: scene summaries built");
    }
    Ok(())
}

/// Columns added after the first schema (`SCHEMA`), with the definition that gives a store
/// written before them its old behaviour (0.5 is `DEFAULT_STOP_THRESHOLD`, the only
/// threshold there was). A new store gets them the same way.
/// Jobs stored before the checkpoint's identity was kept read it as empty: unknown; those
/// stored before the revisit penalty ran without one.
const ADDED_JOB_COLUMNS: [(&str, &str); 4] = [
    ("stop_threshold", "REAL NOT NULL DEFAULT 0.5"),
    ("run_id", "TEXT NOT NULL DEFAULT ''"),
    ("checkpoint_sha256", "TEXT NOT NULL DEFAULT ''"),
    ("revisit_penalty", "REAL NOT NULL DEFAULT 0"),
];

/// Adds to the `jobs` table the columns it lacks.
pub(super) fn add_missing_columns(conn: &Connection) -> rusqlite::Result<()> {
    let mut stmt = conn.prepare("SELECT name FROM pragma_table_info('jobs')")?;
    let present = stmt
        .query_map([], |r| r.get::<_, String>(0))?
        .collect::<rusqlite::Result<BTreeSet<String>>>()?;
    for (name, definition) in ADDED_JOB_COLUMNS {
        if !present.contains(name) {
            conn.execute_batch(&format!("ALTER TABLE jobs ADD COLUMN {name} {definition}"))?;
            tracing::debug!(column = name, "results store: column added");
        }
    }
    Ok(())
}

/// Opens (or creates) the database at `path`, in WAL mode, with every table and column this
/// version reads.
pub(super) fn open(path: &std::path::Path) -> rusqlite::Result<Connection> {
    let conn = Connection::open(path)?;
    conn.execute_batch("PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;")?;
    conn.execute_batch(SCHEMA)?;
    add_missing_columns(&conn)?;
    add_summaries(&conn)?;
    Ok(conn)
}
