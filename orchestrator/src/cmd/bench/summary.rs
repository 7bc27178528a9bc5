//! Figures the benchmarks share: nearest-rank percentiles of a series in ms ([`Summary`])
//! and this process's peak and current resident set ([`memory_mb`]).

use serde_json::json;

/// Percentiles and extremes of a series, in ms.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    /// The median.
    pub p50: f64,
    /// The 99th percentile.
    pub p99: f64,
    /// The mean.
    pub mean: f64,
    /// The smallest.
    pub min: f64,
    /// The largest.
    pub max: f64,
}

/// Nearest-rank percentiles (p50 of 200 samples is the 100th smallest, p99 the 198th).
pub fn summarize(values: &[f64]) -> Summary {
    if values.is_empty() {
        return Summary::default();
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = |p: f64| {
        let r = (p / 100.0 * v.len() as f64).ceil() as usize;
        v[r.clamp(1, v.len()) - 1]
    };
    Summary {
        p50: rank(50.0),
        p99: rank(99.0),
        mean: v.iter().sum::<f64>() / v.len() as f64,
        min: v[0],
        max: v[v.len() - 1],
    }
}

/// `x` rounded to three decimals.
pub fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

impl Summary {
    /// As JSON, in ms with three decimals.
    pub fn json(&self) -> serde_json::Value {
        json!({
            "p50_ms": round3(self.p50),
            "p99_ms": round3(self.p99),
            "mean_ms": round3(self.mean),
            "min_ms": round3(self.min),
            "max_ms": round3(self.max),
        })
    }
}

/// Peak and current resident set of this process, in MB (`VmHWM`, `VmRSS`).
pub fn memory_mb() -> (Option<f64>, Option<f64>) {
    memory_mb_of("self")
}

/// Peak and current resident set of process `pid` (a number, or `self`), in MB (`VmHWM`,
/// `VmRSS` of `/proc/<pid>/status`).
pub fn memory_mb_of(pid: &str) -> (Option<f64>, Option<f64>) {
    let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) else {
        return (None, None);
    };
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|rest| {
                rest.trim()
                    .trim_end_matches("kB")
                    .trim()
                    .parse::<f64>()
                    .ok()
            })
            .map(|kb| kb / 1024.0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        let s = summarize(&v);
        assert_eq!((s.p50, s.p99, s.min, s.max), (100.0, 198.0, 1.0, 200.0));
        assert_eq!(summarize(&[3.0]).p99, 3.0);
        assert_eq!(summarize(&[]), Summary::default());
    }

    #[test]
    fn peak_rss_is_read() {
        let (peak, now) = memory_mb();
        if cfg!(target_os = "linux") {
            assert!(peak.unwrap() >= now.unwrap() && now.unwrap() > 0.0);
            let pid = std::process::id().to_string();
            assert!(memory_mb_of(&pid).0.unwrap() > 0.0);
        }
        assert_eq!(memory_mb_of("no-such-process"), (None, None));
    }
}
