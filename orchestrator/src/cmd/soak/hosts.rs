//! The soak's hosts and faults: the router, the processes it starts (host B's as another
//! uid), and the packet filters (loss, the cut of host B), each removed on drop.

use super::{Args, HOST_B_UID};
use anyhow::{anyhow, bail, Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Session;

pub(super) fn set_mode(path: &Path, mode: u32) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("chmod {}", path.display()))
}

pub(super) async fn open_router(endpoint: &str) -> Result<Session> {
    let config = capmesh_mesh::Topology::Router {
        listen: vec![endpoint.to_string()],
    }
    .config()
    .map_err(|e| anyhow!("{e}"))?;
    tokio::time::timeout(Duration::from_secs(10), zenoh::open(config))
        .await
        .map_err(|_| anyhow!("the router did not open within 10 s"))?
        .map_err(|e| anyhow!("the router: {e}"))
}

/// The router again on its port (the old socket may take a moment to be released).
pub(super) async fn reopen_router(endpoint: &str) -> Result<Session> {
    let mut last = None;
    for _ in 0..20 {
        match open_router(endpoint).await {
            Ok(s) => return Ok(s),
            Err(e) => last = Some(e),
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    Err(last.unwrap_or_else(|| anyhow!("the router did not reopen")))
}

pub(super) async fn open_client(router: &str) -> Result<Session> {
    let config = capmesh_mesh::Topology::Client {
        connect: vec![router.to_string()],
    }
    .config()
    .map_err(|e| anyhow!("{e}"))?;
    tokio::time::timeout(Duration::from_secs(10), zenoh::open(config))
        .await
        .map_err(|_| anyhow!("the observer session did not open within 10 s"))?
        .map_err(|e| anyhow!("the observer session: {e}"))
}

/// The processes the soak started: killed on drop.
pub(super) struct Procs {
    dir: PathBuf,
    children: Vec<(String, Child)>,
    logs: Vec<PathBuf>,
}

impl Procs {
    pub(super) fn new(dir: PathBuf) -> Procs {
        Procs {
            dir,
            children: Vec::new(),
            logs: Vec::new(),
        }
    }

    pub(super) fn log(&mut self, name: &str) -> Result<std::fs::File> {
        let path = self.dir.join(format!("{name}.{}.log", self.logs.len()));
        let f = std::fs::File::create(&path).with_context(|| format!("{}", path.display()))?;
        self.logs.push(path);
        Ok(f)
    }

    pub(super) fn spawn_world(&mut self, args: &Args, fleet: &str, router: &str) -> Result<()> {
        let me = std::env::current_exe().context("finding this program")?;
        let log = self.log("world")?;
        let child = Command::new(me)
            .args(["world", "--scenario"])
            .arg(&args.scenario)
            .args(["--fleet", fleet, "--mode", "client", "--connect", router])
            .args(["--seed", &args.seed.to_string()])
            .args(["--time-scale", &args.time_scale.to_string()])
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting capmesh world")?;
        self.children.push(("world".to_string(), child));
        Ok(())
    }

    pub(super) fn spawn_robot(
        &mut self,
        bin: &Path,
        id: &str,
        file: &Path,
        host_b: bool,
        fleet: &str,
        router: &str,
    ) -> Result<()> {
        use std::os::unix::process::CommandExt;
        let log = self.log(id)?;
        let mut cmd = Command::new(bin);
        cmd.arg("--robot")
            .arg(file)
            .args(["--fleet", fleet, "--mode", "client", "--connect", router])
            .current_dir(file.parent().unwrap_or(Path::new("/")))
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        if host_b && is_root() {
            cmd.uid(HOST_B_UID).gid(HOST_B_UID);
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("starting robot {id}"))?;
        self.children.push((id.to_string(), child));
        Ok(())
    }

    pub(super) fn robot_running(&self, id: &str) -> bool {
        self.children.iter().any(|(n, _)| n == id)
    }

    /// SIGKILL the robot's process.
    pub(super) fn kill_robot(&mut self, id: &str) -> bool {
        let Some(k) = self.children.iter().position(|(n, _)| n == id) else {
            return false;
        };
        let (_, mut child) = self.children.remove(k);
        let _ = child.kill();
        let _ = child.wait();
        true
    }

    /// SIGTERM every process, then SIGKILL what is left after 5 s.
    pub(super) fn terminate_all(&mut self) {
        for (_, c) in &self.children {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
        }
        let until = Instant::now() + Duration::from_secs(5);
        for (_, c) in &mut self.children {
            while Instant::now() < until {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
    }

    /// `panicked at` lines in every log.
    pub(super) fn panics(&self) -> usize {
        self.logs
            .iter()
            .filter_map(|p| std::fs::read_to_string(p).ok())
            .map(|t| t.matches("panicked at").count())
            .sum()
    }
}

impl Drop for Procs {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub(super) fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .map(|l| l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false)
}

/// The soak's packet filters: an iptables chain of its own jumped to from `OUTPUT` (the cut
/// rules), which jumps to a second one (the loss rules, replaced at each level); both
/// removed on drop.
pub(super) struct Filters {
    pub(super) usable: bool,
    chain: String,
    loss_chain: String,
    port: u16,
    log: PathBuf,
}

impl Filters {
    pub(super) fn new(port: u16, dir: &Path) -> Filters {
        let chain = format!("CAPMESH_SOAK_{}", std::process::id());
        let mut f = Filters {
            usable: false,
            loss_chain: format!("{chain}_LOSS"),
            chain,
            port,
            log: dir.join("iptables.log"),
        };
        if !is_root() {
            tracing::warn!("soak: not root: no packet loss, no partition");
            return f;
        }
        let (c, l) = (f.chain.clone(), f.loss_chain.clone());
        let ok = f.ipt(&["-N", &c]).is_ok()
            && f.ipt(&["-N", &l]).is_ok()
            && f.ipt(&["-A", &c, "-j", &l]).is_ok()
            && f.ipt(&["-I", "OUTPUT", "-j", &c]).is_ok();
        f.usable = true;
        if !ok {
            tracing::warn!("soak: iptables unusable: no packet loss, no partition");
            f.remove();
            f.usable = false;
        }
        f
    }

    pub(super) fn ipt(&self, args: &[&str]) -> Result<()> {
        let out = Command::new("iptables")
            .arg("-w")
            .args(args)
            .output()
            .context("running iptables")?;
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
        {
            use std::io::Write;
            let _ = writeln!(f, "iptables {} -> {}", args.join(" "), out.status);
        }
        if !out.status.success() {
            bail!(
                "iptables {}: {}",
                args.join(" "),
                String::from_utf8_lossy(&out.stderr).trim()
            );
        }
        Ok(())
    }

    /// Drops `pct` percent of the packets to and from the router, on loopback.
    pub(super) fn set_loss(&self, pct: f64) -> Result<()> {
        self.ipt(&["-F", &self.loss_chain])?;
        if pct > 0.0 {
            let (port, p) = (self.port.to_string(), format!("{:.4}", pct / 100.0));
            for dir in ["--dport", "--sport"] {
                self.ipt(&[
                    "-A",
                    &self.loss_chain,
                    "-o",
                    "lo",
                    "-p",
                    "tcp",
                    dir,
                    &port,
                    "-m",
                    "statistic",
                    "--mode",
                    "random",
                    "--probability",
                    &p,
                    "-j",
                    "DROP",
                ])?;
            }
        }
        Ok(())
    }

    /// Cuts off (or heals) every process of `uid`: all the packets they send are dropped.
    pub(super) fn cut_uid(&self, uid: u32, cut: bool) -> Result<()> {
        let uid = uid.to_string();
        let op = if cut { "-I" } else { "-D" };
        let args = [
            op,
            &self.chain,
            "-m",
            "owner",
            "--uid-owner",
            &uid,
            "-j",
            "DROP",
        ];
        if cut {
            self.ipt(&args)
        } else {
            while self.ipt(&args).is_ok() {}
            Ok(())
        }
    }

    pub(super) fn remove(&self) {
        let (c, l) = (self.chain.clone(), self.loss_chain.clone());
        let _ = self.ipt(&["-D", "OUTPUT", "-j", &c]);
        for chain in [&c, &l] {
            let _ = self.ipt(&["-F", chain]);
        }
        for chain in [&c, &l] {
            let _ = self.ipt(&["-X", chain]);
        }
    }
}

impl Drop for Filters {
    fn drop(&mut self) {
        if self.usable {
            self.remove();
        }
    }
}
