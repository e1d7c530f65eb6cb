//! The viewer in a real browser: `wam serve` in the background, then Debian's headless
//! Chromium driven by playwright-core (`web/tests/viewer.mjs`): the page builds and draws the
//! 3D scene, a rollout started from its button streams poses, camera frames and the score. It
//! serves on 0.0.0.0, so with a token that every request (the page's assets too) must carry.
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use wam_tests::wam_bin;

#[test]
fn the_page_shows_the_scene_and_a_rollout_started_from_its_button() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let missing: Vec<&str> = [("/usr/bin/chromium", "chromium"), ("web/node_modules/playwright-core", "playwright-core")]
        .iter()
        .filter(|(p, _)| !(Path::new(p).exists() || root.join(p).exists()))
        .map(|(_, n)| *n)
        .collect();
    if !missing.is_empty() || Command::new("node").arg("--version").output().is_err() {
        eprintln!("SKIPPED: {missing:?} or node missing (scripts/setup.sh --test installs them)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut server = Command::new(wam_bin()).args(["serve", "--port", "0", "--host", "0.0.0.0"]).env("WAM_LIBRARY", dir.path().join("lib")).stdout(Stdio::piped()).spawn().unwrap();
    let mut lines = BufReader::new(server.stdout.take().unwrap()).lines();
    let mut url = String::new();
    for line in lines.by_ref() {
        if let Some(u) = line.unwrap().strip_prefix("browser viewer: ") {
            url = u.to_string();
            break;
        }
    }
    // Keep reading what the server prints, so it never writes into a closed pipe.
    std::thread::spawn(move || lines.for_each(drop));
    // Exposed, so with a token: the page's script, style and three.js must reach it too (they
    // carry it in the cookie the page is served with), or nothing below would draw.
    assert!(url.starts_with("http://127.0.0.1:") && url.contains("?token="), "wam serve printed no URL with a token: {url:?}");
    let out = std::env::var("WAM_VIEWER_SHOTS").map(std::path::PathBuf::from).unwrap_or(dir.path().join("shots"));
    let run = Command::new("node").arg(root.join("web/tests/viewer.mjs")).arg(&url).arg(&out).output().unwrap();
    let _ = server.kill();
    let _ = server.wait();
    let (so, se) = (String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(run.status.success(), "{so}\n{se}");
    assert!(so.contains("\"ok\":true"), "{so}");
    assert!(out.join("viewer-rollout.png").exists());
}
