//! Shared helpers: find the built binaries and data, run a cloud process.
#![allow(dead_code)]

pub mod grpc;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const TOKEN: &str = "e2e-test-token";

/// `target/<profile>/NAME`, built by `cargo build --bins` (the test command does it).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test exe path");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not built: run `cargo build --workspace --bins --tests` before `cargo test` (scripts/test does both)",
        path.display()
    );
    path
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A 320x240 `semlink-sim` sequence of `frames` frames in `dir`.
pub fn simulate(dir: &Path, frames: u32, seed: u64) {
    let res = Command::new(bin("semlink-sim"))
        .args(["generate", "--width", "320", "--height", "240", "--frames"])
        .arg(frames.to_string())
        .arg("--seed")
        .arg(seed.to_string())
        .arg("--out")
        .arg(dir)
        .output()
        .expect("run semlink-sim");
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
}

pub fn fixture() -> PathBuf {
    repo_root().join("tests/fixtures/tum_fr1_rpy_5")
}

/// `../shared/data/NAME` beside the repository, or `None` with a message.
pub fn shared_data(name: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("SEMLINK_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared/data"))
        .join(name);
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: {} not found (set SEMLINK_DATA or put the shared data beside the repo)",
            dir.display()
        );
        None
    }
}

/// `serve --map` with the shipped segmenter, every frame mapped, the live map saved
/// every second; `extra` after them.
pub fn map_cloud_with(work: &Path, extra: &[&str]) -> Cloud {
    let seg = repo_root().join("models/seg");
    let mut args = vec![
        "--map",
        "--seg-model",
        seg.to_str().expect("UTF-8 path"),
        "--map-policy",
        "every-frame",
        "--map-snapshot-s",
        "1",
    ];
    args.extend_from_slice(extra);
    Cloud::start_with(work, &args)
}

pub fn token_file(dir: &Path) -> PathBuf {
    let p = dir.join("token");
    std::fs::write(&p, format!("{TOKEN}\n")).expect("write token");
    p
}

/// Ports this test binary has handed out. The OS may give a port just released to two
/// tests running side by side; the second cloud then fails to bind while its test
/// talks to the first one's (seen in CI: two `limits.rs` tests on one cloud).
static HANDED_OUT: std::sync::Mutex<std::collections::BTreeSet<u16>> =
    std::sync::Mutex::new(std::collections::BTreeSet::new());

/// A loopback port nothing listens on now, and no other test of this binary was given.
pub fn free_port() -> u16 {
    loop {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("free port")
            .port();
        let mut given = HANDED_OUT.lock().unwrap_or_else(|e| e.into_inner());
        if given.insert(port) {
            return port;
        }
    }
}

pub struct Cloud {
    child: Child,
    pub addr: String,
    pub out: PathBuf,
    scheme: &'static str,
}

impl Cloud {
    pub fn start(work: &Path) -> Self {
        Self::start_with(work, &[])
    }

    pub fn start_with(work: &Path, extra: &[&str]) -> Self {
        Self::start_on(work, free_port(), extra)
    }

    /// [`Self::start_with`] on a given port (an edge may be waiting for it already).
    pub fn start_on(work: &Path, port: u16, extra: &[&str]) -> Self {
        Self::spawn(work, extra, ("http", port), |c| {
            c.http_get("/healthz").is_some()
        })
    }

    /// A cloud serving TLS (`extra` names the certificate): up once its port accepts.
    pub fn start_tls(work: &Path, extra: &[&str]) -> Self {
        Self::spawn(work, extra, ("https", free_port()), |c| {
            TcpStream::connect(&c.addr).is_ok()
        })
    }

    fn spawn(
        work: &Path,
        extra: &[&str],
        (scheme, port): (&'static str, u16),
        up: impl Fn(&Self) -> bool,
    ) -> Self {
        let addr = format!("127.0.0.1:{port}");
        let out = work.join("cloud-out");
        let child = Command::new(bin("semlink-cloud"))
            .args(["serve", "--listen", &addr, "--out"])
            .arg(&out)
            .arg("--token-file")
            .arg(token_file(work))
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start semlink-cloud");
        let mut cloud = Self {
            child,
            addr,
            out,
            scheme,
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            // A cloud that exited (e.g. its port taken) must not pass for the one answering.
            if let Ok(Some(status)) = cloud.child.try_wait() {
                panic!("semlink-cloud on {} exited: {status}", cloud.addr);
            }
            if up(&cloud) {
                break;
            }
            assert!(Instant::now() < deadline, "semlink-cloud did not come up");
            std::thread::sleep(Duration::from_millis(50));
        }
        cloud
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn url(&self) -> String {
        format!("{}://{}", self.scheme, self.addr)
    }

    /// Body of a plain HTTP/1.1 GET, `None` if the server is not answering.
    pub fn http_get(&self, path: &str) -> Option<String> {
        self.http_get_bytes(path)
            .and_then(|b| String::from_utf8(b).ok())
    }

    /// [`Self::http_get`] for binary bodies (a map file).
    pub fn http_get_bytes(&self, path: &str) -> Option<Vec<u8>> {
        let mut s = TcpStream::connect(&self.addr).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
        write!(
            s,
            "GET {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            self.addr
        )
        .ok()?;
        let mut bytes = Vec::new();
        s.read_to_end(&mut bytes).ok()?;
        let split = bytes.windows(4).position(|w| w == b"\r\n\r\n")?;
        bytes[..split]
            .starts_with(b"HTTP/1.1 200")
            .then(|| bytes[split + 4..].to_vec())
    }

    /// SIGKILL, as a crash: nothing is flushed or shut down.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn assert_alive(&mut self) {
        assert!(
            self.child.try_wait().expect("try_wait").is_none(),
            "semlink-cloud exited"
        );
        assert_eq!(self.http_get("/healthz").as_deref(), Some("ok\n"));
    }
}

impl Drop for Cloud {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `frames_acked` of a `semlink-edge stream --json` that must have succeeded.
pub fn acked(out: &Output) -> u64 {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    summary["frames_acked"].as_u64().expect("frames_acked")
}

pub fn edge(args: &[&str]) -> Output {
    Command::new(bin("semlink-edge"))
        .args(args)
        .output()
        .expect("run semlink-edge")
}

pub fn stream(cloud: &Cloud, dump: &Path, token: &Path, run_id: u64) -> Output {
    stream_with(cloud, dump, token, run_id, &[])
}

/// [`stream`] with more `semlink-edge stream` flags.
pub fn stream_with(
    cloud: &Cloud,
    dump: &Path,
    token: &Path,
    run_id: u64,
    extra: &[&str],
) -> Output {
    let run_id = run_id.to_string();
    let mut args = vec![
        "stream",
        "--dump",
        dump.to_str().expect("utf-8 path"),
        "--cloud",
    ];
    let url = cloud.url();
    args.push(&url);
    args.extend([
        "--token-file",
        token.to_str().expect("utf-8 path"),
        "--codec",
        "jpeg",
        "--pace",
        "fast",
        "--run-id",
        &run_id,
        "--json",
    ]);
    args.extend(extra);
    edge(&args)
}
