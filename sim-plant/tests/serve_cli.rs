//! `sim-plant serve` as a user runs it: the built binary, its one-line messages and exit codes
//! for a bad config (2), a port in use (3) and an unusable PKI directory (4), and a clean stop
//! on SIGTERM.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("serve-cli-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

fn config(dir: &Path, body: &str) -> PathBuf {
    let path = dir.join("serve.toml");
    std::fs::write(&path, body).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

fn valid(port: u16, pki: &str) -> String {
    format!(
        "[plant]\nwarm_up_days = 0\n[time]\nmode = \"lockstep\"\n\
         [server]\nport = {port}\npki_dir = {pki:?}\n\
         [[endpoints]]\nsecurity = \"none\"\nanonymous = true\n"
    )
}

/// Runs `sim-plant serve --config path`; returns (exit code, stderr).
fn serve(path: &Path) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sim-plant"))
        .args(["serve", "--config"])
        .arg(path)
        .output()
        .unwrap_or_else(|e| panic!("sim-plant: {e}"));
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_bad_config_lists_every_problem_with_its_key_and_exits_2() {
    let dir = scratch("bad");
    let path = config(
        &dir,
        "[plant]\nscenario = \"mars\"\n[time]\nmode = \"scaled\"\nscale = -2.0\n\
         [[endpoints]]\nsecurity = \"none\"\n\
         [[faults]]\nat_s = 60\nkind = \"hang\"\n\
         [[faults]]\nat_s = 60\nkind = \"freeze\"\ntag = \"ph\"\n",
    );
    let (code, stderr) = serve(&path);
    assert_eq!(code, Some(2), "{stderr}");
    let line = stderr.trim();
    assert_eq!(line.lines().count(), 1, "one line: {stderr}");
    assert!(
        line.starts_with(&format!("sim-plant: config file {}: ", path.display())),
        "{line}"
    );
    for key in [
        "plant.scenario: scenario \"mars\"",
        "time.scale: value -2",
        "endpoints[0]: accepts nobody",
        "faults[0].duration_s: required by kind \"hang\"",
        "faults[1].tag: value \"ph\" is not a measurement tag",
    ] {
        assert!(line.contains(key), "{key:?} missing from {line}");
    }
    // Unknown keys and unreadable files are config errors too.
    let path = config(&dir, "[server]\nprot = 4840\n");
    let (code, stderr) = serve(&path);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("line 2 (prot = 4840): unknown field `prot`"),
        "{stderr}"
    );
    let (code, stderr) = serve(&dir.join("missing.toml"));
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("missing.toml: No such file"), "{stderr}");
}

#[test]
fn a_port_in_use_exits_3() {
    let dir = scratch("port");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let (code, stderr) = serve(&config(&dir, &valid(port, "pki")));
    assert_eq!(code, Some(3), "{stderr}");
    assert_eq!(
        stderr.trim(),
        format!("sim-plant: listen address 127.0.0.1:{port}: port already in use")
    );
}

#[test]
fn an_unusable_pki_directory_exits_4() {
    let dir = scratch("pki");
    // Tests may run as root, for whom permissions do not bar reading: use what root cannot
    // get past either, a file where a directory must be.
    std::fs::write(dir.join("pki-file"), b"not a directory").unwrap();
    let (code, stderr) = serve(&config(&dir, &valid(0, "pki-file")));
    assert_eq!(code, Some(4), "{stderr}");
    assert!(
        stderr.starts_with(&format!(
            "sim-plant: pki directory {}: cannot be created",
            dir.join("pki-file").display()
        )),
        "{stderr}"
    );
    std::fs::create_dir_all(dir.join("pki-sub")).unwrap();
    std::fs::write(dir.join("pki-sub/own"), b"not a directory").unwrap();
    let (code, stderr) = serve(&config(&dir, &valid(0, "pki-sub")));
    assert_eq!(code, Some(4), "{stderr}");
    assert!(stderr.contains("pki-sub: own: cannot be read"), "{stderr}");
}

#[cfg(unix)]
#[test]
fn serve_lists_its_tags_and_stops_cleanly_on_sigterm() {
    let dir = scratch("run");
    let path = config(&dir, &valid(0, "pki"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_sim-plant"))
        .args(["serve", "--config"])
        .arg(&path)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let mut seen = Vec::new();
    let started = Instant::now();
    while let Some(Ok(line)) = lines.next() {
        seen.push(line);
        if seen
            .last()
            .is_some_and(|l| l.contains("last_fallback_reason"))
        {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(120), "{seen:?}");
    }
    let text = seen.join("\n");
    assert!(
        text.contains("sim-plant: serving opc.tcp://localhost:"),
        "{text}"
    );
    for node in [
        "ns=2;s=Raceway.pH_S2",
        "ns=2;s=Raceway.ControllerMode",
        "ns=2;s=Raceway.PolicyVersion",
        "ns=2;s=Raceway.LastFallbackReason",
    ] {
        assert!(text.contains(node), "{node} missing: {text}");
    }
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "{status:?}");
}
