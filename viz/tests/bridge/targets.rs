//! Where a recording goes: the `--rerun` target parser, and (feature `web`) the web viewer
//! served from this process.

use super::*;

#[test]
fn targets_parse_and_bad_ones_say_what_is_expected() {
    let ok = |s: &str| s.parse::<RerunTarget>().unwrap();
    assert_eq!(ok("save=run.rrd"), RerunTarget::Save("run.rrd".into()));
    assert_eq!(
        ok(" save = /tmp/a b.rrd "),
        RerunTarget::Save("/tmp/a b.rrd".into())
    );
    assert_eq!(ok("connect"), RerunTarget::Connect(None));
    assert_eq!(
        ok("connect=rerun+http://10.0.0.2:9876/proxy"),
        RerunTarget::Connect(Some("rerun+http://10.0.0.2:9876/proxy".into()))
    );
    assert_eq!(ok("spawn"), RerunTarget::Spawn);
    assert_eq!(ok("off"), RerunTarget::Off);
    for t in [
        RerunTarget::Save("x.rrd".into()),
        RerunTarget::Connect(None),
        RerunTarget::Connect(Some("rerun+http://h:1/proxy".into())),
        RerunTarget::Spawn,
        RerunTarget::Off,
    ] {
        assert_eq!(ok(&t.to_string()), t, "Display and FromStr agree");
    }
    for bad in [
        "",
        "save",
        "save=",
        "connect=",
        "connect=localhost",
        "spawn=1",
        "view",
        "SAVE=x",
    ] {
        let err = bad.parse::<RerunTarget>().unwrap_err();
        assert!(matches!(err, VizError::Target { .. }), "{bad}: {err}");
        let msg = err.to_string();
        assert!(
            msg.contains("save=PATH") && msg.contains("connect=URL"),
            "{msg}"
        );
    }
    assert!(RerunTarget::Off.recording("x").unwrap().is_none());
}

/// `web`: the viewer's page and the recording's gRPC port are served from this process,
/// and stop with the sink. Only with the crate's `web` feature.
#[cfg(feature = "web")]
#[test]
fn web_serves_the_viewer_and_the_recording() {
    use std::io::{Read, Write};
    use std::net::TcpStream;
    let target: RerunTarget = "web=127.0.0.1:0".parse().unwrap();
    let sink = target.open("capmesh_viz_web_test").unwrap().unwrap();
    let web = sink.web.as_ref().expect("web has a viewer");
    let url = web.url().to_string();
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    assert!(
        url.contains("?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"),
        "{url}"
    );
    let host_port = |u: &str| {
        let rest = u.split("://").nth(1).unwrap();
        rest.split(['/', '?']).next().unwrap().to_string()
    };
    let page = host_port(&url);
    let grpc = host_port(web.grpc_url());
    assert_ne!(page, grpc);
    // The recording takes the layout and data.
    let mut logger = Logger::new(sink.stream.clone()).unwrap();
    logger
        .log(&status("L1", RobotState::Idle, [0.0, 0.0, 0.0]))
        .unwrap();
    logger.finish().unwrap();
    // The page: rerun's index.html.
    let get = |addr: &str, path: &str| -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out);
        String::from_utf8_lossy(&out[..out.len().min(4096)]).into_owned()
    };
    let index = get(&page, "/");
    assert!(index.starts_with("HTTP/1.1 200"), "{index}");
    assert!(index.to_lowercase().contains("<html"), "{index}");
    // The gRPC server listens.
    TcpStream::connect(&grpc).expect("the gRPC port listens");
    drop(sink);
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        TcpStream::connect(&page).is_err(),
        "the page is no longer served once the sink is gone"
    );
}
