//! Where a recording goes: the value of a `--rerun` flag ([`RerunTarget`]), parsed from
//! `save=PATH`, `connect`, `connect=URL`, `spawn`, `web`, `web=[HOST:]PORT` or `off`, and
//! opened with [`RerunTarget::open`] into a [`Sink`]: the [`rerun::RecordingStream`], and for
//! `web` the [`WebViewer`] that serves it.
//!
//! `web` serves rerun's web viewer over HTTP on `HOST:PORT` (default `127.0.0.1:9090`) and
//! the recording over gRPC on `HOST:PORT+1`, both from this process (rerun's `web_viewer`
//! and `server` features, behind this crate's `web` feature); [`WebViewer::url`] is the page
//! to open. Port 0 picks free ports. The gRPC server keeps the whole recording (up to a
//! quarter of the machine's memory), so a browser that connects late sees it from the start.
//! Bound to an address other than loopback, it also takes cross-origin requests from pages
//! on the web viewer's port of any host (the page and the gRPC server differ by port).
//!
//! Nothing here phones home: the crate builds rerun without its analytics feature.

use crate::VizError;
use std::fmt;
use std::net::IpAddr;
use std::path::PathBuf;
use std::str::FromStr;

/// Where the web viewer is served: an IP address and the HTTP port (the gRPC port is the
/// next one).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WebAddress {
    /// The address to bind: `127.0.0.1` (this machine only) or `0.0.0.0` (every interface).
    pub ip: IpAddr,
    /// The web viewer's HTTP port; the recording's gRPC port is `port + 1`. 0: free ports.
    pub port: u16,
}

impl Default for WebAddress {
    fn default() -> Self {
        Self {
            ip: IpAddr::from([127, 0, 0, 1]),
            port: 9090,
        }
    }
}

impl fmt::Display for WebAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.ip {
            IpAddr::V6(ip) => write!(f, "[{ip}]:{}", self.port),
            IpAddr::V4(ip) => write!(f, "{ip}:{}", self.port),
        }
    }
}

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
    /// Serve the web viewer and the recording from this process (needs the `web` feature).
    Web(WebAddress),
    /// No recording at all.
    Off,
}

/// An open recording: the stream to log to and, for [`RerunTarget::Web`], the web viewer
/// serving it (which stops when this is dropped).
pub struct Sink {
    /// Log here (the [`crate::Logger`] takes it).
    pub stream: rerun::RecordingStream,
    /// The web viewer, for `web`.
    pub web: Option<WebViewer>,
}

/// Rerun's web viewer and the gRPC server of one recording, served from this process. Both
/// stop when it is dropped.
pub struct WebViewer {
    url: String,
    grpc_url: String,
    // Keeps the gRPC server up after the logger has finished with the stream.
    _stream: rerun::RecordingStream,
    // The HTTP server of the viewer's files (rerun's `WebViewerServer`).
    _server: Box<dyn std::any::Any + Send>,
}

impl WebViewer {
    /// The page to open in a browser (the viewer, told where the recording is).
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Where the recording is served: `rerun+http://HOST:PORT/proxy` (a native viewer
    /// connects with `rerun --connect URL`).
    pub fn grpc_url(&self) -> &str {
        &self.grpc_url
    }
}

impl fmt::Debug for WebViewer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("WebViewer")
            .field("url", &self.url)
            .field("grpc_url", &self.grpc_url)
            .finish()
    }
}

impl RerunTarget {
    /// Opens the recording for application `app_id`; `None` for [`RerunTarget::Off`]. For
    /// [`RerunTarget::Web`] it starts both servers (an error when a port is taken, or when
    /// the crate is built without its `web` feature).
    pub fn open(&self, app_id: &str) -> Result<Option<Sink>, VizError> {
        self.open_recording(app_id, None, None)
    }

    /// [`RerunTarget::open`] with a given recording id (a saved recording sent on again
    /// keeps its own, see [`crate::rrd::replay`]; `None` for a new, random one) and, for
    /// [`RerunTarget::Web`], a file that gets a copy of everything served (`capmesh sim`
    /// keeps its `sim.rrd` so).
    pub fn open_recording(
        &self,
        app_id: &str,
        recording_id: Option<&str>,
        web_copy: Option<&std::path::Path>,
    ) -> Result<Option<Sink>, VizError> {
        let id = rerun::ApplicationId::try_new(app_id).map_err(|e| VizError::AppId {
            app_id: app_id.to_string(),
            reason: e.to_string(),
        })?;
        let mut builder = rerun::RecordingStreamBuilder::new(id);
        if let Some(r) = recording_id {
            builder = builder.recording_id(r);
        }
        let stream = match self {
            RerunTarget::Save(path) => builder.save(path)?,
            RerunTarget::Connect(None) => builder.connect_grpc()?,
            RerunTarget::Connect(Some(url)) => builder.connect_grpc_opts(url.clone())?,
            RerunTarget::Spawn => builder.spawn()?,
            RerunTarget::Web(addr) => return serve_web(builder, addr, web_copy).map(Some),
            RerunTarget::Off => return Ok(None),
        };
        Ok(Some(Sink { stream, web: None }))
    }

    /// The recording stream alone, for every target but [`RerunTarget::Web`] (whose servers
    /// must outlive the stream: use [`RerunTarget::open`]); `None` for [`RerunTarget::Off`].
    pub fn recording(&self, app_id: &str) -> Result<Option<rerun::RecordingStream>, VizError> {
        if let RerunTarget::Web(_) = self {
            return Err(VizError::Web(
                "`web` serves the recording from this process: open it with RerunTarget::open"
                    .into(),
            ));
        }
        Ok(self.open(app_id)?.map(|s| s.stream))
    }
}

/// Free ports on `ip`: the web viewer's and the gRPC server's (`port` and `port + 1`, or two
/// the OS picks for port 0).
fn web_ports(addr: &WebAddress) -> Result<(u16, u16), VizError> {
    if addr.port != 0 {
        return Ok((addr.port, addr.port + 1));
    }
    let pick = || -> Result<u16, VizError> {
        let l = std::net::TcpListener::bind((addr.ip, 0))
            .map_err(|e| VizError::Web(format!("cannot find a free port on {}: {e}", addr.ip)))?;
        Ok(l.local_addr()
            .map_err(|e| VizError::Web(e.to_string()))?
            .port())
    };
    // Both listeners are closed again before the servers bind (a tiny race with other
    // processes, acceptable for "any free port").
    let (a, b) = (pick()?, pick()?);
    if a == b {
        return Ok((a, pick()?));
    }
    Ok((a, b))
}

/// The host a browser uses for `ip`: loopback or every interface is `127.0.0.1` on this
/// machine.
fn shown_host(ip: IpAddr) -> String {
    match ip {
        ip if ip.is_unspecified() => "127.0.0.1".to_string(),
        IpAddr::V6(ip) => format!("[{ip}]"),
        IpAddr::V4(ip) => ip.to_string(),
    }
}

#[cfg(feature = "web")]
fn serve_web(
    builder: rerun::RecordingStreamBuilder,
    addr: &WebAddress,
    copy: Option<&std::path::Path>,
) -> Result<Sink, VizError> {
    let (web_port, grpc_port) = web_ports(addr)?;
    let host = shown_host(addr.ip);
    let grpc_url = format!("rerun+http://{host}:{grpc_port}/proxy");
    let mut cors = Vec::new();
    if !addr.ip.is_loopback() {
        cors.push(format!("http://*:{web_port}"));
    }
    let options = rerun::ServerOptions {
        memory_limit: rerun::MemoryLimit::from_fraction_of_total(0.25),
        cors_allowed_origins: cors,
        ..Default::default()
    };
    let stream = match copy {
        None => builder.serve_grpc_opts(addr.ip.to_string(), grpc_port, options)?,
        Some(path) => {
            let server =
                rerun::grpc_server::GrpcServerSink::new(&addr.ip.to_string(), grpc_port, options)
                    .map_err(|e| VizError::Web(format!("bad address {addr}: {e}")))?;
            let file = rerun::sink::FileSink::new(path)
                .map_err(|e| VizError::Web(format!("{}: {e}", path.display())))?;
            builder.set_sinks((server, file))?
        }
    };
    let server = rerun::web_viewer::WebViewerConfig {
        bind_ip: addr.ip.to_string(),
        web_port: web_port.into(),
        connect_to: vec![grpc_url.clone()],
        open_browser: false,
        ..Default::default()
    }
    .host_web_viewer()
    .map_err(|e| VizError::Web(format!("cannot serve the web viewer on {addr}: {e}")))?;
    // The server's own address (the port it bound, for port 0).
    let page = match server.server_url().rsplit_once(':') {
        Some((_, port)) => format!("http://{host}:{port}"),
        None => format!("http://{host}:{web_port}"),
    };
    let url = format!("{page}/?url={}", percent_encode(&grpc_url));
    Ok(Sink {
        stream: stream.clone(),
        web: Some(WebViewer {
            url,
            grpc_url,
            _stream: stream,
            _server: Box::new(server),
        }),
    })
}

#[cfg(not(feature = "web"))]
fn serve_web(
    _: rerun::RecordingStreamBuilder,
    addr: &WebAddress,
    _: Option<&std::path::Path>,
) -> Result<Sink, VizError> {
    let _ = (web_ports, shown_host, percent_encode);
    Err(VizError::Web(format!(
        "cannot serve the web viewer on {addr}: this capmesh was built without it; build \
         with `--features web` (cargo build -p capmesh-orchestrator --features web)"
    )))
}

/// `s` percent-encoded for a URL's query (everything but letters, digits and `-._~`).
fn percent_encode(s: &str) -> String {
    let mut out = String::with_capacity(s.len() * 3);
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

fn parse_web(value: &str) -> Result<WebAddress, String> {
    let value = value.trim();
    let (ip, port) = match value.rsplit_once(':') {
        // `[v6]:port`, `v4:port`
        Some((host, port))
            if !host.is_empty() && (!host.contains(':') || host.starts_with('[')) =>
        {
            let host = host.trim_start_matches('[').trim_end_matches(']');
            let ip: IpAddr = host.parse().map_err(|_| {
                format!("`{host}` is not an IP address (e.g. 127.0.0.1 or 0.0.0.0)")
            })?;
            (ip, port)
        }
        Some(_) => return Err("expected PORT or HOST:PORT (an IPv6 host in brackets)".into()),
        None => (WebAddress::default().ip, value),
    };
    let port: u16 = port
        .parse()
        .map_err(|_| format!("port `{port}` is not a number from 0 to 65534"))?;
    if port == u16::MAX {
        return Err("port 65535 leaves no room for the gRPC port (PORT + 1)".into());
    }
    Ok(WebAddress { ip, port })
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
            ("web", None) => Ok(RerunTarget::Web(WebAddress::default())),
            ("web", Some("")) => Err(bad("`web=` needs PORT or HOST:PORT")),
            ("web", Some(v)) => parse_web(v).map(RerunTarget::Web).map_err(|r| bad(&r)),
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
            RerunTarget::Web(addr) if *addr == WebAddress::default() => f.write_str("web"),
            RerunTarget::Web(addr) => write!(f, "web={addr}"),
            RerunTarget::Off => f.write_str("off"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn web_addresses_parse() {
        let web = |s: &str| match s.parse::<RerunTarget>() {
            Ok(RerunTarget::Web(a)) => Ok(a),
            Ok(other) => panic!("{s}: {other:?}"),
            Err(e) => Err(e.to_string()),
        };
        assert_eq!(web("web"), Ok(WebAddress::default()));
        assert_eq!(
            web("web=9000").unwrap(),
            WebAddress {
                ip: [127, 0, 0, 1].into(),
                port: 9000
            }
        );
        assert_eq!(
            web("web=0.0.0.0:0").unwrap(),
            WebAddress {
                ip: [0, 0, 0, 0].into(),
                port: 0
            }
        );
        assert_eq!(
            web("web=[::1]:80").unwrap().ip,
            "::1".parse::<IpAddr>().unwrap()
        );
        for (bad, says) in [
            ("web=", "needs PORT"),
            ("web=localhost:9090", "not an IP address"),
            ("web=127.0.0.1:x", "not a number"),
            ("web=65535", "no room"),
            ("web=::1:80", "in brackets"),
        ] {
            let e = web(bad).unwrap_err();
            assert!(
                e.contains(says) && e.contains("web[=[HOST:]PORT]"),
                "{bad}: {e}"
            );
        }
        for t in ["web", "web=0.0.0.0:8080", "web=[::1]:80"] {
            let parsed: RerunTarget = t.parse().unwrap();
            assert_eq!(parsed.to_string(), t);
        }
    }

    #[test]
    fn urls_name_a_host_a_browser_reaches() {
        assert_eq!(shown_host([0, 0, 0, 0].into()), "127.0.0.1");
        assert_eq!(shown_host([10, 0, 0, 2].into()), "10.0.0.2");
        assert_eq!(
            percent_encode("rerun+http://127.0.0.1:9091/proxy"),
            "rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9091%2Fproxy"
        );
        let (a, b) = web_ports(&WebAddress {
            ip: [127, 0, 0, 1].into(),
            port: 0,
        })
        .unwrap();
        assert!(a != 0 && b != 0 && a != b);
        assert_eq!(
            web_ports(&WebAddress::default()).unwrap(),
            (9090, 9091),
            "the gRPC port is the next one"
        );
    }
}
