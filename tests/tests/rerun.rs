//! A session logged to Rerun reads back with the Rerun CLI (from the rerun-sdk wheel that
//! `scripts/setup.sh --test` puts in .deps/) with LeRobot's entities and the expected time points.
use std::path::Path;
use std::process::Command;
use wam_tests::wam_bin;

fn rerun_cli() -> Option<std::path::PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../.deps/rerun-sdk/rerun_sdk/rerun_cli/rerun");
    p.exists().then_some(p)
}

#[test]
fn a_rollout_and_an_adaptation_logged_to_rrd_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("rollout.rrd");
    let out = Command::new(wam_bin())
        .args(["rollout", "--task", "deliver-drink", "--variant", "left", "--max-steps", "6", "--rerun", rrd.to_str().unwrap()])
        .env("WAM_LIBRARY", dir.path().join("lib"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    if err.contains("built without Rerun support") {
        panic!("the wam binary was built without the rerun feature: scripts/test.sh builds it with `--features rerun`");
    }
    assert!(out.status.success(), "{err}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("logged the session to"));
    assert!(std::fs::metadata(&rrd).unwrap().len() > 10_000);
    let Some(cli) = rerun_cli() else {
        eprintln!("SKIPPED the read-back: the Rerun CLI is not in .deps/ (scripts/setup.sh --test installs it)");
        return;
    };
    let run = |args: &[&str]| {
        let o = Command::new(&cli).args(args).stdin(std::process::Stdio::null()).output().unwrap();
        assert!(o.status.success(), "rerun {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr)
    };
    run(&["rrd", "verify", rrd.to_str().unwrap()]);
    let rows = rows_per_entity(&run(&["rrd", "print", rrd.to_str().unwrap()]));
    // Six control steps: one row per step on every per-step entity.
    for entity in ["/observation.images.ego", "/action/0", "/action/9", "/state/0", "/state/9", "/world/body_1", "/rubric/progress"] {
        assert_eq!(rows.get(entity).copied(), Some(6), "{entity}: {rows:?}");
    }
    assert!(rows.keys().any(|k| k.starts_with("/world/body_") && k.contains("/geom_")), "the scene geometry");
    assert!(rows.get("/rubric").copied().unwrap_or(0) >= 2, "the rollout's header and score");
    let verbose = run(&["rrd", "print", "-vvv", rrd.to_str().unwrap()]);
    assert!(verbose.contains("frame_index") && verbose.contains("timestamp"), "LeRobot's timelines");
    assert!(verbose.contains("Blueprint"), "a blueprint");
    // An adaptation logs the TTT losses on their own timeline.
    let demo = wam_tests::human_video(dir.path(), wam_core::sim::Task::DeliverDrink, 0, 3);
    let rrd2 = dir.path().join("adapt.rrd");
    let out = Command::new(wam_bin())
        .args(["adapt", "--videos", demo.to_str().unwrap(), "--task", "deliver-drink", "--steps", "2", "--save", "m", "--rerun", rrd2.to_str().unwrap()])
        .env("WAM_LIBRARY", dir.path().join("lib"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows = rows_per_entity(&run(&["rrd", "print", rrd2.to_str().unwrap()]));
    for entity in ["/ttt/loss_vg", "/ttt/loss_kvm", "/ttt/total"] {
        assert_eq!(rows.get(entity).copied(), Some(3), "{entity}: N = 2 steps log 3 points: {rows:?}");
    }
    assert!(run(&["rrd", "print", "-vvv", rrd2.to_str().unwrap()]).contains("ttt_step"));
}

/// Rows per entity path in `rerun rrd print` output (chunks of one entity are summed).
fn rows_per_entity(printed: &str) -> std::collections::BTreeMap<String, usize> {
    let mut m = std::collections::BTreeMap::new();
    for line in printed.lines().filter(|l| l.starts_with("Chunk(")) {
        let rows = line.split(" with ").nth(1).and_then(|r| r.split(' ').next()).and_then(|n| n.parse::<usize>().ok());
        let entity = line.split(" - ").nth(1).map(str::to_string);
        if let (Some(r), Some(e)) = (rows, entity) {
            *m.entry(e).or_insert(0) += r;
        }
    }
    m
}
