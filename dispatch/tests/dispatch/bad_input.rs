//! Files that are not a dispatch store, or no longer one: an error naming the file, never a
//! panic, and the file left as it was.

use crate::support::{crash, new_job, open, temp_store};
use capmesh_dispatch::{DispatchError, Store};
use std::path::Path;

/// Opens `path`, which must fail; returns the error after checking it names the file.
fn refused(path: &Path) -> DispatchError {
    let err = Store::open(path).expect_err("must not open");
    let text = err.to_string();
    assert!(
        text.contains(&path.display().to_string()),
        "the error does not name the file: {text}"
    );
    err
}

#[test]
fn a_file_that_is_not_sqlite_is_refused_by_name() {
    let (_dir, path) = temp_store();
    let garbage = b"this is a robot file, not a database\n".repeat(200);
    std::fs::write(&path, &garbage).expect("write");
    let err = refused(&path);
    assert!(matches!(err, DispatchError::Open { .. }), "{err:?}");
    assert!(err.to_string().contains("not a database"), "{err}");
    assert_eq!(
        std::fs::read(&path).expect("read"),
        garbage,
        "left as it was"
    );
}

#[test]
fn a_store_whose_pages_are_overwritten_is_refused_by_name() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    for i in 0..50 {
        store.submit(&new_job(&format!("j{i}")), i).expect("submit");
    }
    drop(store); // a clean close checkpoints the WAL into the db file
    let mut bytes = std::fs::read(&path).expect("read");
    assert!(bytes.len() > 4096 * 2, "{} bytes", bytes.len());
    // Keep the header page, scribble over every page after it.
    for b in &mut bytes[4096..] {
        *b = 0xA5;
    }
    std::fs::write(&path, &bytes).expect("write");
    let err = refused(&path);
    assert!(
        matches!(
            err,
            DispatchError::Open { .. } | DispatchError::NotAStore { .. }
        ),
        "{err:?}"
    );
}

#[test]
fn a_truncated_header_is_refused_by_name() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    store.submit(&new_job("j"), 0).expect("submit");
    drop(store);
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..60]).expect("write");
    refused(&path);
}

#[test]
fn another_applications_database_is_not_taken_over() {
    let (_dir, path) = temp_store();
    {
        let conn = rusqlite::Connection::open(&path).expect("open");
        conn.execute_batch("CREATE TABLE jobs (x); INSERT INTO jobs VALUES (1);")
            .expect("create");
    }
    let err = refused(&path);
    assert!(matches!(err, DispatchError::NotAStore { .. }), "{err:?}");
    let conn = rusqlite::Connection::open(&path).expect("open");
    let n: i64 = conn
        .query_row("SELECT count(*) FROM jobs", [], |r| r.get(0))
        .expect("its table");
    assert_eq!(n, 1);
}

#[test]
fn a_store_of_a_newer_schema_is_refused_with_both_versions() {
    let (_dir, path) = temp_store();
    crash(open(&path));
    {
        let conn = rusqlite::Connection::open(&path).expect("open");
        conn.pragma_update(None, "user_version", 99).expect("bump");
    }
    let err = refused(&path);
    assert!(
        matches!(
            err,
            DispatchError::SchemaVersion {
                found: 99,
                supported: 1,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("schema version 99"), "{err}");
}

#[test]
fn a_row_that_does_not_decode_is_an_error_not_a_panic() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    let id = store.submit(&new_job("j"), 0).expect("submit");
    drop(store);
    {
        let conn = rusqlite::Connection::open(&path).expect("open");
        conn.execute("UPDATE jobs SET spec = '{\"id\": 3}' WHERE id = ?1", [id])
            .expect("spoil the spec");
    }
    let store = open(&path);
    let err = store.job(id).expect_err("a spec that is not a JobSpec");
    assert!(
        matches!(err, DispatchError::Corrupt { field: "spec", .. }),
        "{err:?}"
    );
    assert!(
        err.to_string().contains(&path.display().to_string()),
        "{err}"
    );
    assert!(store.jobs().is_err());
}

#[test]
fn a_missing_directory_is_refused_by_name() {
    let (dir, _) = temp_store();
    let path = dir.path().join("no/such/dir/dispatch.db");
    let err = refused(&path);
    assert!(matches!(err, DispatchError::Open { .. }), "{err:?}");
}

#[test]
fn the_history_is_append_only_even_to_raw_sql() {
    let (_dir, path) = temp_store();
    let mut store = open(&path);
    store.submit(&new_job("j"), 0).expect("submit");
    drop(store);
    let conn = rusqlite::Connection::open(&path).expect("open");
    for sql in ["UPDATE history SET reason = 'x'", "DELETE FROM history"] {
        let err = conn.execute(sql, []).expect_err(sql);
        assert!(err.to_string().contains("append-only"), "{sql}: {err}");
    }
}
