//! Where a recording goes: the value of a `--rerun` flag ([`RerunTarget`]), parsed from
//! `save=PATH`, `connect`, `connect=URL`, `spawn` or `off`, and turned into a
//! [`rerun::RecordingStream`] with [`RerunTarget::recording`].
//!
//! Nothing here phones home: the crate builds rerun without its analytics feature.

use crate::VizError;
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// Where the bridge's recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// Write an `.rrd` file (complete, footer included, once the bridge stops).
    Save(PathBuf),
    /// Stream over gRPC to a running viewer: its `rerun+http://HOST:PORT/proxy` URL, or
    /// `None` for the default `rerun+http://127.0.0.1:9876/proxy`.
    Connect(Option<String>),
    /// Start a viewer (`rerun` on `PATH`, e.g. from `pip install rerun-sdk==0.36.3`) and
    /// stream to it.
    Spawn,
    /// No recording at all.
    Off,
}

impl RerunTarget {
    /// Opens the recording for application `app_id`; `None` for [`RerunTarget::Off`].
    pub fn recording(&self, app_id: &str) -> Result<Option<rerun::RecordingStream>, VizError> {
        let id = rerun::ApplicationId::try_new(app_id).map_err(|e| VizError::AppId {
            app_id: app_id.to_string(),
            reason: e.to_string(),
        })?;
        let builder = rerun::RecordingStreamBuilder::new(id);
        Ok(Some(match self {
            RerunTarget::Save(path) => builder.save(path)?,
            RerunTarget::Connect(None) => builder.connect_grpc()?,
            RerunTarget::Connect(Some(url)) => builder.connect_grpc_opts(url.clone())?,
            RerunTarget::Spawn => builder.spawn()?,
            RerunTarget::Off => return Ok(None),
        }))
    }
}

impl FromStr for RerunTarget {
    type Err = VizError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |reason: &str| VizError::Target {
            input: s.to_string(),
            reason: reason.to_string(),
        };
        let input = s.trim();
        let (word, value) = match input.split_once('=') {
            Some((w, v)) => (w.trim(), Some(v.trim())),
            None => (input, None),
        };
        match (word, value) {
            ("save", Some("")) => Err(bad("`save=` needs a file path")),
            ("save", Some(path)) => Ok(RerunTarget::Save(PathBuf::from(path))),
            ("save", None) => Err(bad("`save` needs a file path: save=PATH")),
            ("connect", None) => Ok(RerunTarget::Connect(None)),
            ("connect", Some("")) => Err(bad("`connect=` needs a URL")),
            ("connect", Some(url)) => {
                if url.contains("://") {
                    Ok(RerunTarget::Connect(Some(url.to_string())))
                } else {
                    Err(bad(
                        "the URL needs a scheme, e.g. rerun+http://127.0.0.1:9876/proxy",
                    ))
                }
            }
            ("spawn", None) => Ok(RerunTarget::Spawn),
            ("off", None) => Ok(RerunTarget::Off),
            ("spawn" | "off", Some(_)) => Err(bad("takes no value")),
            ("", _) => Err(bad("empty")),
            _ => Err(bad("unknown target")),
        }
    }
}

impl fmt::Display for RerunTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RerunTarget::Save(path) => write!(f, "save={}", path.display()),
            RerunTarget::Connect(None) => f.write_str("connect"),
            RerunTarget::Connect(Some(url)) => write!(f, "connect={url}"),
            RerunTarget::Spawn => f.write_str("spawn"),
            RerunTarget::Off => f.write_str("off"),
        }
    }
}
