//! How many zenoh entities each robot costs its router, counted by the router itself: a
//! router's admin space (`@/<zid>/router/<kind>/<key>`, zenoh 1.10) lists every subscriber,
//! publisher, queryable, querier and liveliness token it holds, each with the zenoh ids of the
//! clients that declared it (`net/runtime/adminspace.rs`, `hat/broker/*.rs`
//! `sourced_*`). A publisher and a querier are there as the subscriber or queryable interest
//! their client sent; a liveliness subscriber (a token interest) and interests on the whole
//! key space are not listed. This is what the router walks its faces for, so it is the count
//! that matters for its cost, and it needs nothing from the robot.
//!
//! The router must run with its admin space on and readable (`adminspace: { enabled: true }`,
//! zenohd `--cfg adminspace/enabled:true --adminspace-permissions r`); otherwise no reply
//! comes and there is nothing to count. `capmesh bench router` starts its zenohd so;
//! `capmesh fleet` asks the router it is a client of.

use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Duration;
use zenoh::Session;

/// The kinds of entities a router's admin space lists, as they appear in its keys.
pub const KINDS: [&str; 5] = ["subscriber", "publisher", "queryable", "querier", "token"];

/// Entities per client, by the client's zenoh id, then by kind.
pub type Tally = BTreeMap<String, BTreeMap<String, usize>>;

/// Declarations of a set of robots, as their router counts them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Declarations {
    /// The robots counted.
    pub robots: usize,
    /// Entities per robot, every kind together (the mean over the robots counted).
    pub per_robot: f64,
    /// The same by kind.
    pub by_kind: BTreeMap<String, f64>,
    /// The fewest and the most one robot declares.
    pub min: usize,
    /// See `min`.
    pub max: usize,
}

/// Adds one admin-space reply (`@/<router>/router/<kind>/<key>` and its JSON, `{"routers":
/// [..], "peers": [..], "clients": [zid, ..]}`) to `tally`: one entity of that kind for each
/// client listed (a client that declared two on one key is listed twice). Replies of another
/// shape are ignored.
pub fn add_reply(tally: &mut Tally, key: &str, payload: &[u8]) {
    let mut chunks = key.split('/');
    let (Some("@"), Some(_), Some("router"), Some(kind)) =
        (chunks.next(), chunks.next(), chunks.next(), chunks.next())
    else {
        return;
    };
    if !KINDS.contains(&kind) {
        return;
    }
    let Ok(sources) = serde_json::from_slice::<serde_json::Value>(payload) else {
        return;
    };
    for zid in sources["clients"].as_array().into_iter().flatten() {
        if let Some(zid) = zid.as_str() {
            *tally
                .entry(zid.to_string())
                .or_default()
                .entry(kind.to_string())
                .or_default() += 1;
        }
    }
}

/// Asks the routers `session` is a client of (every router, if none) for their entities
/// (one `get` per router and kind, each within `timeout`) and tallies them by client. Empty
/// when no router's admin space answers.
pub async fn ask_routers(session: &Session, timeout: Duration) -> Tally {
    let mut routers: Vec<String> = session
        .info()
        .routers_zid()
        .await
        .map(|z| z.to_string())
        .collect();
    if routers.is_empty() {
        routers.push("*".into());
    }
    let mut tally = Tally::new();
    for (router, kind) in routers.iter().flat_map(|r| KINDS.map(|k| (r, k))) {
        let key = format!("@/{router}/router/{kind}/**");
        let Ok(replies) = session.get(&key).timeout(timeout).await else {
            continue;
        };
        let deadline = tokio::time::Instant::now() + timeout + Duration::from_millis(500);
        while let Ok(Ok(reply)) = tokio::time::timeout_at(deadline, replies.recv_async()).await {
            if let Ok(sample) = reply.result() {
                add_reply(
                    &mut tally,
                    sample.key_expr().as_str(),
                    &sample.payload().to_bytes(),
                );
            }
        }
    }
    tally
}

/// The declarations of the clients `zids` (one per robot) in `tally`; `None` when the tally
/// is empty (no admin space answered) or `zids` is.
pub fn of_robots<'a>(
    tally: &Tally,
    zids: impl IntoIterator<Item = &'a str>,
) -> Option<Declarations> {
    if tally.is_empty() {
        return None;
    }
    let per: Vec<&str> = zids.into_iter().collect();
    if per.is_empty() {
        return None;
    }
    let none = BTreeMap::new();
    let each: Vec<&BTreeMap<String, usize>> = per
        .iter()
        .map(|zid| tally.get(*zid).unwrap_or(&none))
        .collect();
    let totals: Vec<usize> = each.iter().map(|kinds| kinds.values().sum()).collect();
    let n = per.len() as f64;
    let mean = |sum: usize| (sum as f64 / n * 100.0).round() / 100.0;
    let by_kind = KINDS
        .iter()
        .map(|kind| {
            let sum = each.iter().filter_map(|kinds| kinds.get(*kind)).sum();
            (kind.to_string(), mean(sum))
        })
        .collect();
    Some(Declarations {
        robots: per.len(),
        per_robot: mean(totals.iter().sum()),
        by_kind,
        min: totals.iter().copied().min().unwrap_or(0),
        max: totals.iter().copied().max().unwrap_or(0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replies_are_tallied_by_client_and_kind() {
        let mut t = Tally::new();
        let both = br#"{"routers":[],"peers":[],"clients":["a1","b2"]}"#;
        add_reply(
            &mut t,
            "@/r0/router/queryable/capmesh/x/robot/A/rpc/*",
            both,
        );
        add_reply(
            &mut t,
            "@/r0/router/token/capmesh/x/alive/A",
            br#"{"clients":["a1"]}"#,
        );
        add_reply(
            &mut t,
            "@/r0/router/queryable/k",
            br#"{"clients":["a1","a1"]}"#,
        );
        // Not an entity of a client: ignored.
        add_reply(&mut t, "@/r0/router/linkstate/routers", both);
        add_reply(&mut t, "@/r0/router/token/k", b"not json");
        add_reply(&mut t, "capmesh/x/alive/A", both);
        assert_eq!(t["a1"]["queryable"], 3);
        assert_eq!(t["a1"]["token"], 1);
        assert_eq!(t["b2"].values().sum::<usize>(), 1);
        assert_eq!(t.len(), 2);

        let d = of_robots(&t, ["a1", "b2", "c3"]).unwrap();
        assert_eq!((d.robots, d.min, d.max), (3, 0, 4));
        assert_eq!(d.per_robot, 1.67);
        assert_eq!(d.by_kind["queryable"], 1.33);
        assert_eq!(d.by_kind["subscriber"], 0.0);
        assert_eq!(of_robots(&Tally::new(), ["a1"]), None);
        assert_eq!(of_robots(&t, []), None);
    }
}
