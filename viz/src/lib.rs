//! # capmesh-viz
//!
//! Turns capmesh state into pictures people can read:
//!
//! - capability matrices as greyscale images in the manner of the paper's Fig. 14 (each
//!   entry of `[s q P]` one pixel, brighter for larger values, on a scale shared by every
//!   matrix compared): [`capability_image`], [`shared_scale`];
//! - the **rerun bridge**, one more mesh session beside the robots (so the robot binary
//!   never links rerun):
//!   - [`logger`]: [`Logger`], synchronous, owns a [`rerun::RecordingStream`] and turns
//!     decoded messages into rerun entities (the fleet as one batch of boxes labelled with
//!     id and state, the LED classes as an annotation context and a legend, job objects and
//!     sites, each team's two-layer knowledge graph, Phase 1 matrices with their values,
//!     decisions, events, metrics), on a `sim_time` timeline and the wall-clock `log_time`;
//!   - [`paths`]: the entity paths and the `sim_time` timeline, the one spelling the
//!     logger, the blueprint and [`rrd`] share; [`led`]: the LED classes (what a robot's
//!     colour means); [`style`]: robots' labels and the colours of what is drawn;
//!   - [`blueprint`]: the layout sent with every recording and stream;
//!   - [`layout`]: where graph nodes and matrix cells are drawn (labels never overlap);
//!   - [`bridge`]: [`Bridge`], zenoh subscribers feeding one `Logger` on a thread of its
//!     own, counting what does not decode;
//!   - [`target`]: [`RerunTarget`], where the recording goes (`save=PATH`, `connect`,
//!     `connect=URL`, `spawn`, `web[=HOST:PORT]`, `off`), and [`target::Sink`], the open
//!     recording with the web viewer it is served to.
//! - [`rrd`]: reading a saved `.rrd` back ([`rrd::read`] into an [`rrd::Recording`]:
//!   entity paths, rows and latest batches by component, each robot's pose updates, a
//!   team's graph counts and node positions, text lines, the blueprint's views), for tests
//!   and tools that check a run without a viewer; [`rrd::serve`] streams a saved recording to
//!   a sink (the web viewer) again.
//!
//! Rerun is built without default features (`sdk` only): no analytics, no importers. The
//! cargo feature `web` adds rerun's `server` and `web_viewer` features: then
//! [`RerunTarget::Web`] serves rerun's web viewer (its wasm ships in the crate
//! `re_web_viewer_server`) and the recording from this process, and a browser is all one
//! needs to watch. A saved `.rrd` also opens in the viewer of the same version
//! (`pip install rerun-sdk==0.36.3`, then `rerun FILE.rrd`).

pub mod blueprint;
pub mod bridge;
mod error;
pub mod layout;
pub mod led;
pub mod logger;
mod matrices;
pub mod paths;
pub mod rrd;
pub mod style;
pub mod target;
mod team_graph;
mod text_lines;

pub use bridge::{Bridge, BridgeStats};
pub use error::VizError;
pub use logger::{Logger, LoggerStats};
/// The recording stream a [`Logger`] writes to, and entity paths (rerun's).
pub use rerun::{EntityPath, RecordingStream};
pub use target::{RerunTarget, Sink, WebViewer};

/// A row-major 8-bit greyscale image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MatrixImage {
    /// Pixels per row (the matrix's columns).
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` luminance values, row by row.
    pub luminance: Vec<u8>,
}

/// The largest entry of several matrices: the shared scale of a side-by-side comparison.
pub fn shared_scale<'a>(matrices: impl IntoIterator<Item = &'a [[i64; 5]]>) -> i64 {
    matrices
        .into_iter()
        .flat_map(|m| m.iter().flatten().copied())
        .max()
        .unwrap_or(0)
}

/// Maps a capability matrix (rows `[s, q, x, y, z]`) onto `[0, 255]`: 0 stays black,
/// `scale_max` (and anything above it) is white, negative entries count as 0.
pub fn capability_image(rows: &[[i64; 5]], scale_max: i64) -> MatrixImage {
    let top = scale_max.max(1) as f64;
    let luminance = rows
        .iter()
        .flatten()
        .map(|&v| ((v.clamp(0, scale_max.max(1)) as f64 / top) * 255.0).round() as u8)
        .collect();
    MatrixImage {
        width: 5,
        height: rows.len(),
        luminance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_scale_maps_the_largest_entry_to_white() {
        let job = [[1, 1, 1, 4, 1], [2, 0, 0, 0, 0]];
        let own = [[1, 1, 2, 3, 2], [2, 0, 0, 0, 0]];
        let scale = shared_scale([&job[..], &own[..]]);
        assert_eq!(scale, 4);
        let img = capability_image(&job, scale);
        assert_eq!((img.width, img.height), (5, 2));
        assert_eq!(img.luminance, vec![64, 64, 64, 255, 64, 128, 0, 0, 0, 0]);
        assert_eq!(
            capability_image(&[[-3, 9, 0, 0, 0]], 4).luminance[..2],
            [0, 255]
        );
    }
}
