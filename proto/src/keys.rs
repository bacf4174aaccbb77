//! Zenoh key expressions of ttpi, and the validation of the ids that go into them.
//!
//! | key | who declares it | what travels |
//! | --- | --- | --- |
//! | `ttpi/workers/<worker>` | worker, liveliness token | nothing (alive = ready) |
//! | `ttpi/coordinators/<id>` | coordinator, liveliness token (`<id>`: its zenoh session id) | nothing (workers log its arrival and loss) |
//! | `ttpi/work/<worker>` | worker, queryable | requests and replies (frames) |
//! | `ttpi/load/<worker>` | worker, put | [`crate::WorkerHello`] load reports |
//! | `ttpi/models/<hash>` | coordinator, queryable | model blobs by hash |
//! | `ttpi/cancel` | coordinator, put | [`crate::Cancel`] broadcasts |
//! | `ttpi/policy/<name>` | policy server, queryable | JSON or binary policy queries |
//! | `ttpi/dynamics/<name>/{step,spec,episode}` | external dynamics process, queryables | step and episode frames, its spec as JSON |
//!
//! One key per worker because zenoh does not load-balance a key served by several
//! queryables: the coordinator schedules.

use crate::error::{ProtoError, Result};
use crate::hash::ModelHash;

/// First chunk of every ttpi key.
pub const ROOT: &str = "ttpi";
/// Liveliness subscription matching every worker's token.
pub const WORKERS_ALL: &str = "ttpi/workers/*";
/// Liveliness subscription matching every coordinator's token.
pub const COORDINATORS_ALL: &str = "ttpi/coordinators/*";
/// Subscription matching every worker's load reports.
pub const LOAD_ALL: &str = "ttpi/load/*";
/// Broadcast key for cancellations (pub/sub, congestion control `Block`).
pub const CANCEL: &str = "ttpi/cancel";
/// Longest id accepted in a key, bytes.
pub const MAX_ID_LEN: usize = 128;

/// Checks that `id` can stand as one chunk of a key expression: 1 to [`MAX_ID_LEN`]
/// bytes, none of `/ * $ ? #`, no whitespace or control characters. O(len).
pub fn validate_id(id: &str) -> Result<()> {
    if id.is_empty() {
        return Err(ProtoError::InvalidId("empty id".into()));
    }
    if id.len() > MAX_ID_LEN {
        return Err(ProtoError::InvalidId(format!(
            "id of {} bytes, at most {MAX_ID_LEN} allowed",
            id.len()
        )));
    }
    if let Some(c) = id
        .chars()
        .find(|&c| matches!(c, '/' | '*' | '$' | '?' | '#') || c.is_whitespace() || c.is_control())
    {
        return Err(ProtoError::InvalidId(format!(
            "id {:?} contains {c:?}",
            truncate(id)
        )));
    }
    Ok(())
}

fn truncate(s: &str) -> &str {
    let mut end = s.len().min(40);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// `ttpi/workers/<worker>`: a worker's liveliness token. O(len).
pub fn worker_token(worker: &str) -> Result<String> {
    validate_id(worker)?;
    Ok(format!("{ROOT}/workers/{worker}"))
}

/// `ttpi/coordinators/<id>`: a coordinator's liveliness token. O(len).
pub fn coordinator_token(id: &str) -> Result<String> {
    validate_id(id)?;
    Ok(format!("{ROOT}/coordinators/{id}"))
}

/// `ttpi/work/<worker>`: the queryable a worker serves requests on. O(len).
pub fn work(worker: &str) -> Result<String> {
    validate_id(worker)?;
    Ok(format!("{ROOT}/work/{worker}"))
}

/// `ttpi/load/<worker>`: where a worker puts its load reports. O(len).
pub fn load(worker: &str) -> Result<String> {
    validate_id(worker)?;
    Ok(format!("{ROOT}/load/{worker}"))
}

/// `ttpi/models/<64 hex digits>`: a model blob by content hash. O(1).
pub fn model(hash: ModelHash) -> String {
    format!("{ROOT}/models/{hash}")
}

/// `ttpi/policy/<name>`: a served policy. O(len).
pub fn policy(name: &str) -> Result<String> {
    validate_id(name)?;
    Ok(format!("{ROOT}/policy/{name}"))
}

/// The keys of the external dynamics `name`: `ttpi/dynamics/<name>/` then `step`, `spec`
/// and `episode`. O(len).
pub fn dynamics(name: &str) -> Result<(String, String, String)> {
    validate_id(name)?;
    let base = format!("{ROOT}/dynamics/{name}");
    Ok((
        format!("{base}/step"),
        format!("{base}/spec"),
        format!("{base}/episode"),
    ))
}

/// The worker id of a `ttpi/workers/<worker>` key (as a liveliness sample carries it).
/// Errors on any other key. O(len).
pub fn parse_worker_token(key: &str) -> Result<&str> {
    parse_chunk(key, "workers").and_then(|id| validate_id(id).map(|_| id))
}

/// The hash of a `ttpi/models/<hash>` key. O(len).
pub fn parse_model(key: &str) -> Result<ModelHash> {
    parse_chunk(key, "models").and_then(ModelHash::parse)
}

fn parse_chunk<'k>(key: &'k str, family: &str) -> Result<&'k str> {
    key.strip_prefix(ROOT)
        .and_then(|k| k.strip_prefix('/'))
        .and_then(|k| k.strip_prefix(family))
        .and_then(|k| k.strip_prefix('/'))
        .ok_or_else(|| ProtoError::InvalidId(format!("key {:?} is not {ROOT}/{family}/<id>", truncate(key))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_built_and_parsed_back() {
        assert_eq!(worker_token("node-1.a").unwrap(), "ttpi/workers/node-1.a");
        assert_eq!(work("w7").unwrap(), "ttpi/work/w7");
        assert_eq!(load("w7").unwrap(), "ttpi/load/w7");
        assert_eq!(policy("hard_move").unwrap(), "ttpi/policy/hard_move");
        let h = ModelHash::of(b"m");
        assert_eq!(model(h), format!("ttpi/models/{h}"));
        assert_eq!(parse_worker_token("ttpi/workers/node-1.a").unwrap(), "node-1.a");
        assert_eq!(parse_model(&model(h)).unwrap(), h);
        assert!(parse_model("ttpi/models/00000000000000ab").is_err());
        assert!(parse_worker_token("ttpi/work/w7").is_err());
        assert!(parse_worker_token("ttpi/workers/a/b").is_err());
        assert!(parse_worker_token("ttpi/workers/").is_err());
        assert!(parse_model("ttpi/models/xyz").is_err());
    }

    #[test]
    fn ids_with_key_syntax_are_refused() {
        for bad in [
            "",
            "a/b",
            "a*",
            "$x",
            "q?",
            "#1",
            "a b",
            "tab\t",
            "nl\n",
            &"x".repeat(129),
        ] {
            assert!(
                matches!(validate_id(bad), Err(ProtoError::InvalidId(_))),
                "{bad:?} accepted"
            );
            assert!(work(bad).is_err());
        }
        for good in ["w1", "host-3.pid_42", "née", &"x".repeat(128)] {
            validate_id(good).unwrap();
        }
    }
}
