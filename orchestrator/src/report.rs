//! Decisions for people (a table) and for scripts (one JSON object).

use capmesh_core::Decision;
use capmesh_protocol::Domain;
use std::fmt::Write as _;

/// The decision as one JSON object (the fields of [`Decision`]).
pub fn json(d: &Decision) -> String {
    serde_json::to_string_pretty(d).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}

/// The decision as a readable table. `rows` labels `C_req`'s rows with their domains.
pub fn table(d: &Decision, c_req_domains: &[Domain]) -> String {
    let mut out = String::new();
    let method = d.method.title();
    let _ = writeln!(
        out,
        "{} -> {} ({method}): {} idle neighbour(s) answered",
        d.job, d.agent, d.responsive
    );
    let verdict = match d.mode {
        None => "infeasible".to_string(),
        Some(m) if d.stack.is_empty() && d.helpers.is_empty() => m.to_string(),
        Some(m) if d.stack.is_empty() => format!("{m} with {}", d.helpers.join(", ")),
        Some(m) => format!(
            "{m}, tower {} (bottom to top; helpers {})",
            d.stack.join(" / "),
            d.helpers.join(", ")
        ),
    };
    let _ = writeln!(out, "decision: {verdict}");
    let _ = writeln!(out, "why:      {}", d.why);
    if !d.candidates.is_empty() {
        let _ = writeln!(out, "\n{:>9}  {:<12} team", "score", "mode");
        for c in d.candidates.iter().take(12) {
            let _ = writeln!(
                out,
                "{:>9.1}  {:<12} {}",
                c.score,
                c.mode.to_string(),
                c.label()
            );
        }
        if d.candidates.len() > 12 {
            let _ = writeln!(out, "{:>9}  ({} more)", "...", d.candidates.len() - 12);
        }
    }
    if let Some(rows) = &d.c_req {
        let _ = writeln!(out, "\nC_req = [s q P]:");
        let _ = writeln!(
            out,
            "  {:<13} {:>2} {:>2}  {:>2} {:>2} {:>2}",
            "domain", "s", "q", "x", "y", "z"
        );
        for (row, domain) in rows.iter().zip(c_req_domains) {
            let _ = writeln!(
                out,
                "  {:<13} {:>2} {:>2}  {:>2} {:>2} {:>2}",
                domain.name(),
                row[0],
                row[1],
                row[2],
                row[3],
                row[4]
            );
        }
    }
    out
}
