//! `capmesh-agent`: one robot per process, the binary a Raspberry Pi runs.
//!
//! ```text
//! capmesh-agent --robot FILE [--zenoh-config FILE] [--fleet NAME] [--scope NAME]
//!               [--mode peer|client] [--listen ENDPOINT]... [--connect ENDPOINT]... [--multicast]
//!               [--driver none|dry-run]
//! ```
//!
//! It loads the robot file ([`capmesh_agent::spec::load_robot`]), opens its own zenoh session
//! and runs [`capmesh_agent::robot::run`] until SIGINT (Ctrl-C) or SIGTERM, then closes the
//! session (its liveliness token vanishes with it). It links no rerun and no orchestrator.
//! With `--driver dry-run` it also serves its own body with the example driver
//! ([`capmesh_agent::driver::DryRun`]); by default (`--driver none`) another process serves
//! it (`capmesh world`, or the robot's driver).
//!
//! The zenoh configuration, as in zenoh's own examples (the flags are
//! [`capmesh_mesh::MeshArgs`], shared with `capmesh inject`):
//! - without `--zenoh-config`, it is built from the flags: `--mode` (default `peer`),
//!   `--listen`, `--connect`, and multicast scouting **off** unless `--multicast`;
//! - with `--zenoh-config FILE`, the file is loaded as it is, and each flag that is given
//!   overrides that one setting of the file (`--listen`/`--connect` replace the file's whole
//!   endpoint list, `--multicast` turns scouting on; a flag that is not given leaves the
//!   file's setting alone).
//!
//! Logs go to stderr through `tracing-subscriber`, filtered by `RUST_LOG` (default
//! `info,zenoh=warn`).
//!
//! Exit codes: 0 after a signal (the robot left the mesh cleanly); 2 on bad input (bad
//! arguments, an unreadable or invalid robot file, a fleet or scope name that cannot be a key
//! expression chunk, a zenoh configuration file or endpoint zenoh refuses), with `error: ...`
//! naming the file or flag and the field; 1 when the mesh fails at run time (the session
//! cannot open, e.g. a listen port in use; a declaration fails; the session does not close).

use anyhow::anyhow;
use capmesh_agent::driver::{self, DriverOptions, DryRun};
use capmesh_agent::robot::{self, RobotConfig, Scopes, Timing};
use capmesh_agent::shutdown::Signals;
use capmesh_agent::{spec, DecideOptions};
use capmesh_mesh::{tidy, MeshArgs, Mode};
use capmesh_protocol::keys::{check_chunk, Keys};
use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// How long the session may take to close after the shutdown signal.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

#[derive(Parser, Debug)]
#[command(
    name = "capmesh-agent",
    version,
    about = "One capmesh robot on a zenoh mesh (the binary a Raspberry Pi runs)",
    after_help = "Without --zenoh-config the session is built from the flags (mode peer, \
                  multicast scouting off unless --multicast). With --zenoh-config the file is \
                  used as it is and every flag given overrides that one setting.\n\
                  Exit codes: 0 after SIGINT/SIGTERM, 2 bad input, 1 mesh failure at run time."
)]
struct Cli {
    /// The robot file (one robot, e.g. deploy/robots/M1.toml).
    #[arg(long, value_name = "FILE")]
    robot: PathBuf,
    /// The fleet: `capmesh/<fleet>/...` in every key expression.
    #[arg(long, value_name = "NAME", default_value = "capmesh")]
    fleet: String,
    /// The neighbourhood scope this robot asks on and listens to (one scope, both: its
    /// favor queryable and its rounds are on it; `Scopes::single`).
    #[arg(long, value_name = "NAME", default_value = "lab")]
    scope: String,
    /// The robot's body: `none` (served by another process: `capmesh world`, or the
    /// robot's own driver) or `dry-run` (the example driver, in this process: a body without
    /// motors or sensors, for a bench test).
    #[arg(long, value_enum, default_value_t = DriverKind::None)]
    driver: DriverKind,
    /// The zenoh session: --zenoh-config, --mode, --listen, --connect, --multicast.
    #[command(flatten)]
    mesh: MeshArgs,
}

/// Which body `--driver` starts in this process.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum DriverKind {
    /// None: another process serves the robot's `act` key.
    None,
    /// capmesh_agent::driver::DryRun.
    DryRun,
}

/// Without `--mode` and `--zenoh-config`, a robot is a peer.
const DEFAULT_MODE: Mode = Mode::Peer;

/// Why the process stops with an error.
enum Failure {
    /// Exit code 2.
    Input(anyhow::Error),
    /// Exit code 1.
    Mesh(anyhow::Error),
}

fn input(e: impl Into<anyhow::Error>) -> Failure {
    Failure::Input(e.into())
}

fn mesh(e: impl Into<anyhow::Error>) -> Failure {
    Failure::Mesh(e.into())
}

/// Everything checked before the process touches the network.
struct Prepared {
    config: zenoh::Config,
    robot: RobotConfig,
    driver: DriverKind,
}

fn prepare(cli: &Cli) -> Result<Prepared, Failure> {
    let spec = spec::load_robot(&cli.robot).map_err(input)?;
    check_chunk(&spec.id).map_err(|e| input(anyhow!("{}: id: {e}", cli.robot.display())))?;
    let keys = Keys::new(&cli.fleet).map_err(|e| input(anyhow!("--fleet: {e}")))?;
    check_chunk(&cli.scope).map_err(|e| input(anyhow!("--scope: {e}")))?;
    let config = cli.mesh.zenoh_config(DEFAULT_MODE).map_err(input)?;
    // A secure fleet: say now why peers would refuse this robot's certificate (they refuse
    // the TLS handshake, which this side would only see as links that never come up).
    if let Some(creds) = capmesh_mesh::secure::credentials_of(&config) {
        let info = capmesh_mesh::secure::check_credentials(&creds).map_err(|e| {
            tracing::error!(robot = %spec.id, reason = %e, "certificate refused");
            input(anyhow!("{e}"))
        })?;
        if info.name != spec.id {
            tracing::warn!(robot = %spec.id, certificate = %info.name,
                "the certificate is another member's: the fleet's rules let this robot say nothing as {}", spec.id);
        }
        if info.seconds_left < 30 * 86_400 {
            tracing::warn!(robot = %spec.id, expires = %info.not_after, "the certificate expires in less than 30 days (capmesh certs --reissue)");
        }
        tracing::info!(robot = %spec.id, certificate = %info.name, expires = %info.not_after, "mutual TLS");
    }
    if cli.mesh.reaches_nothing() {
        tracing::warn!(
            "no --listen, --connect, --multicast or --zenoh-config: no other robot can reach this one"
        );
    }
    Ok(Prepared {
        config,
        driver: cli.driver,
        robot: RobotConfig {
            keys,
            spec,
            scopes: Scopes::single(&cli.scope),
            pose: [0.0, 0.0, 0.0],
            timing: Timing::default(),
            options: DecideOptions::default(),
        },
    })
}

/// Opens the session and runs the robot until a signal.
async fn serve(prepared: Prepared, mut signals: Signals) -> Result<(), Failure> {
    let Prepared {
        config,
        robot: cfg,
        driver,
    } = prepared;
    let secure = capmesh_mesh::secure::credentials_of(&config).is_some();
    let id = cfg.spec.id.clone();
    tracing::info!(
        robot = %id,
        fleet = cfg.keys.fleet(),
        scope = %cfg.scopes.own,
        "opening the zenoh session"
    );
    let session = tokio::select! {
        opened = zenoh::open(config) => opened
            .map_err(|e| mesh(anyhow!(
                "robot {id}: cannot open the zenoh session: {}",
                tidy(&e.to_string())
            )))?,
        signal = signals.recv() => {
            tracing::info!(robot = %id, signal, "stopped before joining the mesh");
            return Ok(());
        }
    };
    tracing::info!(robot = %id, zid = %session.zid(), "zenoh session open");
    if secure {
        tokio::spawn(say_when_alone(session.clone(), id.clone()));
    }
    let body = match driver {
        DriverKind::None => None,
        DriverKind::DryRun => {
            let dry_run = DryRun::new(&cfg.spec, cfg.pose);
            let served = driver::serve(&session, &cfg.keys, &id, dry_run, DriverOptions::default())
                .await
                .map_err(mesh)?;
            tracing::info!(robot = %id, "dry-run driver serves the body");
            Some(served)
        }
    };
    let result = run_robot(session, cfg, &id, &mut signals).await;
    if let Some(body) = body {
        body.stop().await;
    }
    result
}

/// How long a secure robot may go without a single link before it says why that may be.
const ALONE_WARNING: std::time::Duration = std::time::Duration::from_secs(10);

/// A secure robot with no link after [`ALONE_WARNING`]: peers refuse a certificate at the
/// TLS handshake, which zenoh reports only at debug level on this side; say where to look.
async fn say_when_alone(session: zenoh::Session, id: String) {
    tokio::time::sleep(ALONE_WARNING).await;
    let linked = tokio::time::timeout(std::time::Duration::from_secs(2), async {
        session.info().peers_zid().await.count() + session.info().routers_zid().await.count()
    })
    .await
    .unwrap_or(0);
    if linked == 0 {
        tracing::warn!(
            robot = %id,
            "no link to any peer or router after {} s: if they refuse this robot's certificate \
             (another CA, expired), RUST_LOG=zenoh::net::runtime::orchestrator=debug shows each \
             handshake's error (e.g. `invalid peer certificate: BadSignature`)",
            ALONE_WARNING.as_secs()
        );
    }
}

/// Runs the robot on its open session until a signal.
async fn run_robot(
    session: zenoh::Session,
    cfg: RobotConfig,
    id: &str,
    signals: &mut Signals,
) -> Result<(), Failure> {
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let mut run = std::pin::pin!(robot::run(session, cfg, async move {
        let _ = stopped.await;
    }));
    let signal = tokio::select! {
        done = &mut run => {
            return Err(mesh(match done {
                Ok(_) => anyhow!("robot {id} stopped without a signal"),
                Err(e) => anyhow!(e),
            }));
        }
        signal = signals.recv() => signal,
    };
    tracing::info!(robot = %id, signal, "leaving the mesh");
    let _ = stop.send(());
    tokio::select! {
        done = &mut run => match done {
            Ok(stats) => {
                tracing::info!(robot = %id, ?stats, "left the mesh");
                Ok(())
            }
            Err(e) => Err(mesh(e)),
        },
        again = signals.recv() => Err(mesh(anyhow!(
            "robot {id}: {again} again: exiting before the session closed"
        ))),
        () = tokio::time::sleep(SHUTDOWN_GRACE) => Err(mesh(anyhow!(
            "robot {id}: the session did not close within {} s",
            SHUTDOWN_GRACE.as_secs()
        ))),
    }
}

fn run(cli: &Cli) -> Result<(), Failure> {
    let prepared = prepare(cli)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| mesh(anyhow!("cannot start the async runtime: {e}")))?;
    let result = runtime.block_on(async {
        let signals =
            Signals::new().map_err(|e| mesh(anyhow!("cannot install signal handlers: {e}")))?;
        serve(prepared, signals).await
    });
    runtime.shutdown_timeout(Duration::from_secs(1));
    result
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Zenoh warns on every link of a secure fleet of what is meant (see the constant).
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(
            capmesh_mesh::secure::log_directives(
                std::env::var("RUST_LOG").ok().as_deref(),
                "info,zenoh=warn",
            ),
        ))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Mesh(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
