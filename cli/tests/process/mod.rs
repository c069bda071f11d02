//! `sideslip` child processes for the multi-process tests: a router or a
//! service started from the test's own binary, waited on until it prints
//! its readiness line, and killed if the test ends with it still running.
//!
//! A child's stderr goes to the test's; `SIDESLIP_TEST_LOG` sets its
//! `RUST_LOG` (e.g. `sideslip=debug`).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::channel;
use std::time::{Duration, Instant};

/// How long a child may take to print its readiness line or to exit.
const TIMEOUT: Duration = Duration::from_secs(30);

/// A `sideslip` child process, killed on drop.
pub struct Process {
    child: Child,
    name: String,
}

impl Process {
    /// Starts `sideslip ARGS` and waits for its first stdout line, which
    /// must start with `ready`.
    pub fn start(name: &str, args: &[String], ready: &str) -> Process {
        let mut child = Command::new(env!("CARGO_BIN_EXE_sideslip"))
            .args(args)
            .env(
                "RUST_LOG",
                std::env::var("SIDESLIP_TEST_LOG").unwrap_or_else(|_| "sideslip=warn,zenoh=warn".to_owned()),
            )
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the sideslip binary starts");
        let (tx, rx) = channel();
        let out = child.stdout.take().expect("stdout");
        std::thread::spawn(move || {
            let mut lines = BufReader::new(out).lines();
            let _ = tx.send(lines.next().and_then(Result::ok));
            for _ in lines {}
        });
        let line = rx.recv_timeout(TIMEOUT).ok().flatten().unwrap_or_default();
        assert!(line.starts_with(ready), "{name}: readiness line `{line}`");
        Process {
            child,
            name: name.to_owned(),
        }
    }

    /// `sideslip router` on `tcp/127.0.0.1:{port}`, with the Zenoh config
    /// file `config` if given.
    pub fn router(port: u16, config: Option<&Path>) -> Process {
        let mut args = vec![
            "router".to_owned(),
            "--listen".into(),
            format!("tcp/127.0.0.1:{port}"),
        ];
        if let Some(config) = config {
            args.extend(["--config".to_owned(), config.display().to_string()]);
        }
        Self::start("router", &args, "sideslip: router ")
    }

    /// `kill -9`, and waits for the exit.
    pub fn kill(mut self) {
        self.child.kill().expect("kill -9");
        let _ = self.child.wait();
    }

    /// SIGTERM, and the exit code once it has exited.
    pub fn terminate(mut self) -> Option<i32> {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .expect("kill -TERM");
        assert!(sent.success(), "kill -TERM {pid}");
        let deadline = Instant::now() + TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                return status.code();
            }
            assert!(
                Instant::now() < deadline,
                "{} did not exit after SIGTERM",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
            eprintln!("{} killed at the end of the test", self.name);
        }
    }
}
