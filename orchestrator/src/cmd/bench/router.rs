//! `capmesh bench router --robots N`: what N robots cost the one `zenohd` they are clients
//! of, beside the floor, in one run. Each of two measurements gets a fresh `zenohd` process
//! (`--zenohd PATH`, default `$CAPMESH_ZENOHD`; `--router-config FILE`, default
//! `deploy/zenoh/router.json5`) on a free loopback port, with multicast scouting off, a
//! fixed zenoh id and its admin space on and read-only (to count declarations):
//!
//! - **capmesh**: the floor `capmesh fleet` runs (the scenario's robots, then copies, placed
//!   from `--seed`), every robot its own client session of that router, started by
//!   [`Fleet::start`] as `capmesh fleet` starts them;
//! - **floor**: N bare zenoh client sessions that each declare what any robot must have to
//!   be reached: one queryable on its own key (`robot/<id>/rpc/*`) and one liveliness token
//!   (`alive/<id>`).
//!
//! Each is timed from the first session opening (the observer's, a [`Client`] opened first)
//! to every robot visible and answering: the observer sees all N liveliness tokens, and a
//! `get` on each robot's own key (`rpc/<id>/bench`, a `Hello`, which a robot answers with its
//! status and the floor with an `Ack`) is answered. Over that window the router's CPU
//! seconds are utime + stime of `/proc/<pid>/stat` in clock ticks (`AT_CLKTCK` of the
//! process's auxiliary vector); its peak RSS is `VmHWM` at the end. Then the router's admin
//! space counts each robot's declarations ([`crate::declarations`]). `ratio` is the
//! capmesh router's CPU seconds over the floor's.
//!
//! Every wait is bounded by `--timeout-s`; the zenohd child is killed and reaped on every
//! path (on drop: an error, or Ctrl-C, which drops the measurement), its log goes to a temporary file removed
//! with it. The figures and findings are in `docs/benchmarks.md`.

use super::summary::{memory_mb_of, round3};
use crate::cmd::fleet;
use crate::declarations::{self, Declarations};
use crate::local_fleet::{Fleet, FleetOptions, Mesh};
use anyhow::{anyhow, bail, Context, Result};
use capmesh_agent::shutdown::Signals;
use capmesh_agent::spec;
use capmesh_client::Client;
use capmesh_mesh::Topology;
use capmesh_protocol::keys::Keys;
use capmesh_protocol::Message;
use serde::Serialize;
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Session;
use zenoh::Wait;

/// Arguments of `capmesh bench router`.
#[derive(clap::Args, Debug, Clone)]
pub struct RouterArgs {
    /// Robots (and bare clients of the floor).
    #[arg(long, default_value_t = 1000)]
    pub robots: usize,
    /// Scenario file: the robots' models.
    #[arg(long, default_value = "orchestrator/scenarios/paper.toml")]
    pub scenario: PathBuf,
    /// Seed of the placement.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The zenohd binary (zenoh 1.10.2 with capmesh's patch, `deploy/zenohd.sh`) [default:
    /// $CAPMESH_ZENOHD].
    #[arg(long, value_name = "PATH")]
    pub zenohd: Option<PathBuf>,
    /// zenohd's configuration; the bench sets its listener, zenoh id, admin space,
    /// `max_sessions` and no multicast scouting on top.
    #[arg(long, value_name = "FILE", default_value = "deploy/zenoh/router.json5")]
    pub router_config: PathBuf,
    /// How many sessions open at once (as `capmesh fleet --open-concurrency`).
    #[arg(long, value_name = "K", default_value_t = 32)]
    pub open_concurrency: usize,
    /// The longest each measurement may take, from zenohd's start to every robot answering.
    #[arg(long, value_name = "S", default_value_t = 900)]
    pub timeout_s: u64,
    /// Give up waiting after this long without one more robot visible or answering (the
    /// figures are then those up to the last one, `complete: false`, exit code 1).
    #[arg(long, value_name = "S", default_value_t = 60)]
    pub stall_s: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// utime + stime, in clock ticks, from the text of `/proc/<pid>/stat` (fields 14 and 15;
/// the command name, field 2, is in parentheses and may hold spaces).
pub fn cpu_ticks(stat: &str) -> Option<u64> {
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // `rest` starts at field 3 (the state).
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// `AT_CLKTCK` (17) from an auxiliary vector (`/proc/self/auxv`: native-endian pairs of
/// words): the clock ticks per second of `/proc/<pid>/stat`.
pub fn clock_ticks(auxv: &[u8]) -> Option<u64> {
    const AT_CLKTCK: u64 = 17;
    let word = std::mem::size_of::<usize>();
    let read = |b: &[u8]| -> u64 {
        let bytes: [u8; std::mem::size_of::<usize>()] = b.try_into().unwrap_or_default();
        usize::from_ne_bytes(bytes) as u64
    };
    auxv.chunks_exact(2 * word)
        .map(|pair| (read(&pair[..word]), read(&pair[word..])))
        .find(|&(key, _)| key == AT_CLKTCK)
        .map(|(_, ticks)| ticks)
        .filter(|&t| t > 0)
}

/// Clock ticks per second on this machine.
fn ticks_per_second() -> Result<u64> {
    let auxv = std::fs::read("/proc/self/auxv").context("/proc/self/auxv")?;
    clock_ticks(&auxv).context("no AT_CLKTCK in /proc/self/auxv")
}

/// A zenohd child process: killed and reaped when dropped, on every path (an error, or the
/// measurement dropped on a signal).
struct Zenohd {
    child: std::process::Child,
    pid: u32,
    endpoint: String,
    ticks: u64,
    log: tempfile::NamedTempFile,
}

impl Zenohd {
    /// Starts `binary` with `config` on a free loopback port for up to `clients` clients;
    /// returns once it accepts connections (within `timeout`).
    async fn start(
        binary: &Path,
        config: &Path,
        clients: usize,
        timeout: Duration,
    ) -> Result<Zenohd> {
        let port = capmesh_mesh::free_local_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let log = tempfile::Builder::new()
            .prefix("capmesh-bench-zenohd-")
            .suffix(".log")
            .tempfile()?;
        let child = std::process::Command::new(binary)
            .arg("--config")
            .arg(config)
            .arg("--no-multicast-scouting")
            .arg("--adminspace-permissions")
            .arg("r")
            .arg(format!("--cfg=listen/endpoints:[\"{endpoint}\"]"))
            .arg("--cfg=connect/endpoints:[]")
            .arg("--cfg=adminspace/enabled:true")
            .arg(format!(
                "--cfg=transport/unicast/max_sessions:{}",
                clients + 100
            ))
            .env("RUST_LOG", "error")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log.reopen()?)
            .spawn()
            .with_context(|| format!("cannot start {}", binary.display()))?;
        let pid = child.id();
        let mut router = Zenohd {
            child,
            pid,
            endpoint,
            ticks: ticks_per_second()?,
            log,
        };
        let deadline = Instant::now() + timeout.min(Duration::from_secs(60));
        loop {
            if let Some(status) = router.child.try_wait()? {
                bail!(
                    "{} exited ({status}) before it listened: {}",
                    binary.display(),
                    router.log_tail()
                );
            }
            if tokio::net::TcpStream::connect(("127.0.0.1", port))
                .await
                .is_ok()
            {
                return Ok(router);
            }
            if Instant::now() > deadline {
                bail!("zenohd does not listen on port {port} after {timeout:?}");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The router's CPU seconds so far (user and system).
    fn cpu_s(&self) -> Result<f64> {
        let path = format!("/proc/{}/stat", self.pid);
        let stat = std::fs::read_to_string(&path).with_context(|| path.clone())?;
        let ticks = cpu_ticks(&stat).with_context(|| format!("{path}: no utime and stime"))?;
        Ok(ticks as f64 / self.ticks as f64)
    }

    /// The last lines of its log.
    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(self.log.path()).unwrap_or_default();
        let lines: Vec<&str> = text.lines().rev().take(5).collect();
        lines.into_iter().rev().collect::<Vec<_>>().join("\n")
    }
}

impl Zenohd {
    /// Kills it and waits for it (again: nothing).
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Zenohd {
    /// Kills it and waits for it (its log file goes with it).
    fn drop(&mut self) {
        self.kill();
    }
}

/// One measurement's figures.
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    /// Every robot visible and answering.
    pub complete: bool,
    /// How many were.
    #[serde(flatten)]
    pub reach: Reach,
    /// The router's CPU seconds, first session opening to every robot answering.
    pub router_cpu_s: f64,
    /// The same window, wall clock.
    pub wall_s: f64,
    /// From the first session opening to every robot visible (before any answered).
    pub visible_s: Option<f64>,
    /// Router CPU ms per robot.
    pub cpu_ms_per_robot: f64,
    /// The router's peak resident set (VmHWM), MB.
    pub router_peak_rss_mb: Option<f64>,
    /// Entities per robot, as the router counts them (`None`: its admin space did not
    /// answer).
    pub declarations_per_robot: Option<f64>,
    /// The same by kind, and the spread.
    pub declarations: Option<Declarations>,
}

/// What each robot of a measurement answers on: its id and its session's zenoh id.
struct Reached {
    observer: Client,
    zids: BTreeMap<String, String>,
}

/// The bare clients of the floor: each a session with one queryable and one token.
struct FloorClients {
    sessions: Vec<(
        Session,
        zenoh::query::Queryable<()>,
        zenoh::liveliness::LivelinessToken,
    )>,
}

/// Opens the floor's observer and `ids.len()` bare clients of `endpoint`, `concurrency` at
/// a time.
async fn open_floor(
    endpoint: &str,
    keys: &Keys,
    ids: &[String],
    concurrency: usize,
) -> Result<(Reached, FloorClients)> {
    let topology = Topology::Client {
        connect: vec![endpoint.to_string()],
    };
    let config = topology.config()?;
    let observer = Client::new(
        zenoh::open(config.clone())
            .await
            .map_err(|e| anyhow!("observer: {e}"))?,
        keys.clone(),
    )
    .await?;
    let ack = Arc::new(capmesh_mesh::encode(&Message::Ack)?);
    let mut clients = FloorClients {
        sessions: Vec::with_capacity(ids.len()),
    };
    let mut zids = BTreeMap::new();
    for batch in ids.chunks(concurrency.max(1)) {
        let mut opening = tokio::task::JoinSet::new();
        for id in batch {
            let (config, keys, ack, id) = (config.clone(), keys.clone(), ack.clone(), id.clone());
            opening.spawn(async move {
                let fail = |e: zenoh::Error| anyhow!("floor client {id}: {e}");
                let session = zenoh::open(config).await.map_err(fail)?;
                let queryable = session
                    .declare_queryable(keys.rpc_of(&id))
                    .callback(move |query| {
                        let _ = query.reply(query.key_expr().clone(), ack.to_vec()).wait();
                    })
                    .await
                    .map_err(fail)?;
                let token = session
                    .liveliness()
                    .declare_token(keys.alive(&id))
                    .await
                    .map_err(fail)?;
                anyhow::Ok((id, session, queryable, token))
            });
        }
        while let Some(opened) = opening.join_next().await {
            let (id, session, queryable, token) = opened??;
            zids.insert(id, session.zid().to_string());
            clients.sessions.push((session, queryable, token));
        }
    }
    Ok((Reached { observer, zids }, clients))
}

/// How far a measurement got: robots visible (their tokens seen by the observer) and
/// answering (a `Hello` on their own key answered).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Reach {
    /// Robots whose liveliness token the observer saw.
    pub visible: usize,
    /// Robots that answered on their own key.
    pub answering: usize,
}

/// Asks each of `ids` a `Hello` on its own key (64 at a time, 5 s each); the ones that
/// answered.
async fn ask_each(observer: &Client, ids: &[String]) -> Result<BTreeSet<String>> {
    let mut answered = BTreeSet::new();
    for batch in ids.chunks(64) {
        let mut asking = tokio::task::JoinSet::new();
        for id in batch {
            let (session, key, id) = (
                observer.session().clone(),
                observer.keys().rpc(id, "bench"),
                id.clone(),
            );
            asking.spawn(async move {
                let timeout = Duration::from_secs(5);
                let mut any = false;
                if let Ok(mut replies) =
                    capmesh_mesh::call(&session, &key, &Message::Hello, timeout).await
                {
                    while let Some(reply) = replies.recv_raw().await {
                        any |= reply.message.is_ok();
                    }
                }
                (id, any)
            });
        }
        while let Some(asked) = asking.join_next().await {
            let (id, any) = asked?;
            if any {
                answered.insert(id);
            }
        }
    }
    Ok(answered)
}

/// Waits until `reached.observer` sees every robot's token, then until a `Hello` on each
/// robot's own key is answered; gives up at `deadline`, or after `stall` without one more
/// robot visible or answering. How far it got, when it last got further and when every
/// robot was visible.
async fn until_answering(
    label: &str,
    reached: &Reached,
    deadline: Instant,
    stall: Duration,
) -> Result<(Reach, Instant, Option<Instant>)> {
    let ids: BTreeSet<String> = reached.zids.keys().cloned().collect();
    let observer = &reached.observer;
    let mut changes = observer.presence().changes();
    let mut reach = Reach::default();
    let mut progress = Instant::now();
    loop {
        let visible = ids.intersection(&changes.borrow_and_update()).count();
        if visible > reach.visible {
            reach.visible = visible;
            progress = Instant::now();
        }
        if visible == ids.len() {
            break;
        }
        let now = Instant::now();
        if now > deadline || now - progress > stall {
            eprintln!(
                "capmesh bench router: {label}: {visible} of {} robots visible now, {} at \
                 most; giving up",
                ids.len(),
                reach.visible
            );
            return Ok((reach, progress, None));
        }
        let _ = tokio::time::timeout(Duration::from_secs(1), changes.changed()).await;
    }
    eprintln!("capmesh bench router: {label}: every robot visible");
    let visible_at = Some(progress);
    let mut pending: Vec<String> = ids.iter().cloned().collect();
    loop {
        let answered = ask_each(observer, &pending).await?;
        if !answered.is_empty() {
            reach.answering += answered.len();
            progress = Instant::now();
        }
        pending.retain(|id| !answered.contains(id));
        let now = Instant::now();
        if pending.is_empty() || now > deadline || now - progress > stall {
            if !pending.is_empty() {
                eprintln!(
                    "capmesh bench router: {label}: {} robots visible but not answering \
                     (first: {}); giving up",
                    pending.len(),
                    pending[0]
                );
            }
            return Ok((reach, progress, visible_at));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Which of the two a measurement is.
#[derive(Debug, Clone, Copy)]
enum Side {
    Capmesh,
    Floor,
}

/// One measurement against a fresh zenohd.
async fn measure(
    side: Side,
    args: &RouterArgs,
    zenohd: &Path,
    scenario: &spec::Scenario,
) -> Result<Figures> {
    let timeout = Duration::from_secs(args.timeout_s);
    let router = Zenohd::start(zenohd, &args.router_config, args.robots, timeout).await?;
    let mut router = router;
    let measured = on_router(side, args, scenario, &mut router, Instant::now() + timeout).await;
    let measured = measured.map_err(|e| anyhow!("{e:#}; zenohd's log ends: {}", router.log_tail()));
    drop(router);
    measured
}

/// What holds a measurement's robots up until it is over.
enum Running {
    Fleet(Fleet),
    Floor(FloorClients, Client),
}

async fn on_router(
    side: Side,
    args: &RouterArgs,
    scenario: &spec::Scenario,
    router: &mut Zenohd,
    deadline: Instant,
) -> Result<Figures> {
    let keys = Keys::new("capmesh").map_err(|e| anyhow!("{e}"))?;
    let members = fleet::floor(&scenario.robots, args.robots, args.seed);
    let cpu_before = router.cpu_s()?;
    let started = Instant::now();
    let left = deadline.saturating_duration_since(started);
    let (reached, running) = match side {
        Side::Capmesh => {
            let opts = FleetOptions {
                name: keys.fleet().to_string(),
                mesh: Mesh::Router(vec![router.endpoint.clone()]),
                open_concurrency: args.open_concurrency.max(1),
                wait_until_visible: false,
                ..FleetOptions::default()
            };
            let fleet = tokio::time::timeout(left, Fleet::start(members, &opts))
                .await
                .map_err(|_| anyhow!("the fleet did not open within {left:?}"))??;
            let zids = fleet
                .robots()
                .values()
                .map(|r| (r.id().to_string(), r.session().zid().to_string()))
                .collect();
            let observer = fleet.operator().clone();
            (Reached { observer, zids }, Running::Fleet(fleet))
        }
        Side::Floor => {
            let ids: Vec<String> = members.into_iter().map(|m| m.spec.id).collect();
            let opened = open_floor(&router.endpoint, &keys, &ids, args.open_concurrency);
            let (reached, clients) = tokio::time::timeout(left, opened)
                .await
                .map_err(|_| anyhow!("the floor's clients did not open within {left:?}"))??;
            let observer = reached.observer.clone();
            (reached, Running::Floor(clients, observer))
        }
    };
    let label = match side {
        Side::Capmesh => "capmesh",
        Side::Floor => "floor",
    };
    eprintln!(
        "capmesh bench router: {label}: {} sessions open after {:.1} s",
        args.robots,
        started.elapsed().as_secs_f64()
    );
    let stall = Duration::from_secs(args.stall_s);
    let answered = until_answering(label, &reached, deadline, stall).await;
    let router_cpu_s = router.cpu_s()? - cpu_before;
    let counted = match answered {
        Ok((reach, last, visible_at)) => {
            let tally =
                declarations::ask_routers(reached.observer.session(), Duration::from_secs(10))
                    .await;
            let counted =
                declarations::of_robots(&tally, reached.zids.values().map(String::as_str));
            Ok((reach, last, visible_at, counted))
        }
        Err(e) => Err(e),
    };
    let (peak_rss, _) = memory_mb_of(&router.pid.to_string());
    // The router goes first: a session closes at once without it, where closing 2,000
    // sessions one by one on a router still busy with their declarations took minutes.
    router.kill();
    drop(reached);
    let closing = async {
        match running {
            Running::Fleet(fleet) => fleet.stop().await,
            Running::Floor(clients, observer) => {
                for (session, queryable, token) in clients.sessions {
                    drop((queryable, token));
                    let _ = session.close().await;
                }
                observer.close(Duration::from_secs(5)).await;
            }
        }
    };
    let _ = tokio::time::timeout(Duration::from_secs(30), closing).await;
    let (reach, last, visible_at, counted) = counted?;
    let since = |t: Instant| round3(t.saturating_duration_since(started).as_secs_f64());
    // When it gave up: the window ends at the last robot that became visible or answered.
    let wall_s = last.saturating_duration_since(started).as_secs_f64();
    Ok(Figures {
        complete: reach.answering == args.robots,
        reach,
        router_cpu_s: round3(router_cpu_s),
        wall_s: round3(wall_s),
        visible_s: visible_at.map(since),
        cpu_ms_per_robot: round3(router_cpu_s * 1e3 / args.robots as f64),
        router_peak_rss_mb: peak_rss.map(|m| (m * 10.0).round() / 10.0),
        declarations_per_robot: counted.as_ref().map(|d| d.per_robot),
        declarations: counted,
    })
}

/// The JSON object `--json` prints.
pub fn report(robots: usize, capmesh: &Figures, floor: &Figures) -> serde_json::Value {
    let ratio = if floor.router_cpu_s > 0.0 {
        Some(round3(capmesh.router_cpu_s / floor.router_cpu_s))
    } else {
        None
    };
    json!({
        "robots": robots,
        "capmesh": capmesh,
        "floor": floor,
        "ratio": ratio,
    })
}

/// Runs `capmesh bench router` (until it is done or a signal comes).
pub async fn run(args: RouterArgs) -> Result<()> {
    if args.robots == 0 {
        bail!("--robots: at least one robot");
    }
    let zenohd = match (&args.zenohd, std::env::var_os("CAPMESH_ZENOHD")) {
        (Some(path), _) => path.clone(),
        (None, Some(path)) => PathBuf::from(path),
        (None, None) => bail!(
            "--zenohd PATH or CAPMESH_ZENOHD: zenohd 1.10.2 with capmesh's patch \
             (deploy/zenohd.sh prints its path)"
        ),
    };
    if !args.router_config.is_file() {
        bail!(
            "--router-config {}: no such file",
            args.router_config.display()
        );
    }
    let scenario = spec::load_scenario(&args.scenario)
        .map_err(|e| anyhow!("{}: {e}", args.scenario.display()))?;
    if scenario.robots.is_empty() {
        bail!("{}: no robots", args.scenario.display());
    }
    let mut signals = Signals::new().map_err(|e| anyhow!("cannot install signal handlers: {e}"))?;
    let both = async {
        let capmesh = measure(Side::Capmesh, &args, &zenohd, &scenario)
            .await
            .context("capmesh robots")?;
        let floor = measure(Side::Floor, &args, &zenohd, &scenario)
            .await
            .context("the floor")?;
        anyhow::Ok((capmesh, floor))
    };
    // A signal drops the measurement, and with it the zenohd child (killed on drop).
    let (capmesh, floor) = tokio::select! {
        done = both => done?,
        signal = signals.recv() => bail!("{signal}: stopped"),
    };
    let out = report(args.robots, &capmesh, &floor);
    let incomplete = [("capmesh", &capmesh), ("floor", &floor)]
        .iter()
        .filter(|(_, f)| !f.complete)
        .map(|(name, f)| {
            format!(
                "{name}: {} visible, {} answering of {}",
                f.reach.visible, f.reach.answering, args.robots
            )
        })
        .collect::<Vec<_>>();
    let done = || {
        if incomplete.is_empty() {
            Ok(())
        } else {
            Err(crate::cmd::CliError::Mesh(anyhow!(
                "not every robot visible and answering: {}",
                incomplete.join("; ")
            ))
            .into())
        }
    };
    if args.json {
        println!("{out}");
        return done();
    }
    println!(
        "router cost of {} robots, one zenohd ({}), each measurement on a fresh router",
        args.robots,
        zenohd.display()
    );
    println!();
    println!(
        "{:<8} {:>13} {:>9} {:>10} {:>14} {:>12} {:>12} {:>10}",
        "",
        "router CPU s",
        "wall s",
        "visible s",
        "CPU ms/robot",
        "peak RSS MB",
        "decl./robot",
        "answering"
    );
    let na = |v: Option<f64>| v.map_or_else(|| "n/a".to_string(), |v| format!("{v:.1}"));
    for (name, f) in [("capmesh", &capmesh), ("floor", &floor)] {
        println!(
            "{name:<8} {:>13.2} {:>9.2} {:>10} {:>14.3} {:>12} {:>12} {:>10}",
            f.router_cpu_s,
            f.wall_s,
            na(f.visible_s),
            f.cpu_ms_per_robot,
            na(f.router_peak_rss_mb),
            f.declarations_per_robot
                .map_or_else(|| "n/a".to_string(), |d| format!("{d:.2}")),
            f.reach.answering
        );
    }
    println!();
    match out["ratio"].as_f64() {
        Some(r) => println!("router CPU, capmesh / floor: {r:.2}x"),
        None => println!("router CPU, capmesh / floor: n/a (the floor took no measurable CPU)"),
    }
    if let Some(d) = &capmesh.declarations {
        let kinds: Vec<String> = d
            .by_kind
            .iter()
            .filter(|(_, n)| **n > 0.0)
            .map(|(k, n)| format!("{k} {n}"))
            .collect();
        println!(
            "a capmesh robot's declarations as the router counts them: {} (min {}, max {})",
            kinds.join(", "),
            d.min,
            d.max
        );
    }
    done()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_ticks_are_utime_plus_stime() {
        // A command name with spaces and a parenthesis, as the kernel writes it.
        let stat = "4242 (zenohd (x) y) S 1 4242 4242 0 -1 4194560 900 0 0 0 1234 567 0 0 \
                    20 0 12 0 100 1000000 2000 18446744073709551615";
        assert_eq!(cpu_ticks(stat), Some(1234 + 567));
        assert_eq!(cpu_ticks("4242 (zenohd) S 1 2"), None);
        assert_eq!(cpu_ticks("no parenthesis"), None);
        if cfg!(target_os = "linux") {
            let own = std::fs::read_to_string("/proc/self/stat").unwrap();
            assert!(cpu_ticks(&own).is_some());
        }
    }

    #[test]
    fn clock_ticks_come_from_the_auxiliary_vector() {
        let word = std::mem::size_of::<usize>();
        let mut auxv = Vec::new();
        for (k, v) in [(6usize, 4096usize), (17, 100), (0, 0)] {
            auxv.extend_from_slice(&k.to_ne_bytes()[..word]);
            auxv.extend_from_slice(&v.to_ne_bytes()[..word]);
        }
        assert_eq!(clock_ticks(&auxv), Some(100));
        assert_eq!(clock_ticks(&auxv[..2 * word]), None);
        if cfg!(target_os = "linux") {
            assert!(ticks_per_second().unwrap() > 0);
        }
    }

    #[test]
    fn the_json_has_both_sides_and_their_ratio() {
        let side = |cpu: f64| Figures {
            complete: true,
            reach: Reach {
                visible: 20,
                answering: 20,
            },
            router_cpu_s: cpu,
            wall_s: 2.0,
            visible_s: Some(1.0),
            cpu_ms_per_robot: cpu * 1e3 / 20.0,
            router_peak_rss_mb: Some(50.0),
            declarations_per_robot: Some(2.0),
            declarations: None,
        };
        let v = report(20, &side(3.0), &side(1.5));
        assert_eq!(v["robots"], 20);
        assert_eq!(v["ratio"], 2.0);
        for s in ["capmesh", "floor"] {
            for field in [
                "complete",
                "visible",
                "answering",
                "router_cpu_s",
                "wall_s",
                "cpu_ms_per_robot",
                "router_peak_rss_mb",
                "declarations_per_robot",
            ] {
                assert!(v[s].get(field).is_some(), "{s}.{field} in {v}");
            }
        }
        assert_eq!(
            report(20, &side(3.0), &side(0.0))["ratio"],
            serde_json::Value::Null
        );
    }
}
