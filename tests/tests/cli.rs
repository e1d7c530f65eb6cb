//! The `wam` binary end to end: help, render, demo, datagen + inspect, and clear errors.
use std::process::Command;
use wam_core::video::{self, DecodeOptions};
use wam_tests::wam_bin;

fn wam(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(wam_bin()).args(args).output().expect("run wam");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

#[test]
fn help_lists_every_subcommand_with_its_purpose() {
    let (ok, out, _) = wam(&["--help"]);
    assert!(ok);
    for (cmd, words) in [("render", "PNG"), ("demo", "expert"), ("tasks", "variants"), ("datagen", "LeRobot"), ("data", "Inspect"), ("bench", "speed"), ("train-ae", "autoencoder")] {
        let line = out.lines().find(|l| l.trim_start().starts_with(&format!("{cmd} "))).unwrap_or_else(|| panic!("{cmd} missing from\n{out}"));
        assert!(line.contains(words), "{line}");
    }
    let (ok, out, _) = wam(&["datagen", "--help"]);
    assert!(ok && out.contains("--episodes") && out.contains("Example"));
}

#[test]
fn render_and_demo_write_real_images_and_videos() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("f.png");
    let (ok, _, err) = wam(&["render", "--task", "table-bussing", "--setting", "new", "--embodiment", "human", "--out", png.to_str().unwrap()]);
    assert!(ok, "{err}");
    let img = video::read_image(&png).unwrap();
    assert_eq!((img.width, img.height), (64, 64));

    let mp4 = dir.path().join("sub/demo.mp4");
    let sheet = dir.path().join("sheet.png");
    let (ok, out, err) = wam(&["demo", "--task", "deliver-drink", "--variant", "right", "--out", mp4.to_str().unwrap(), "--sheet", sheet.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("progress 1.00"), "{out}");
    assert!(out.contains("[x] 0.40  drink placed or released at the recipient"), "{out}");
    let v = video::decode(&mp4, &DecodeOptions::default()).unwrap();
    assert!(v.frames.len() > 30);
    assert_eq!(video::read_image(&sheet).unwrap().width, 4 * 64);
}

#[test]
fn datagen_then_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("ds");
    let (ok, out, err) = wam(&["datagen", "--tasks", "swap-place", "--variants", "red-first", "--settings", "orig", "--episodes", "1", "--resolution", "32", "--out", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("1 robot and 1 human episodes"), "{out}");
    let (ok, out, err) = wam(&["data", "inspect", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("no actions (human video)") && out.contains("with actions"), "{out}");
    let rows: Vec<_> = out.lines().filter(|l| l.contains("swap-place") && l.contains("red-first") && l.contains("orig")).collect();
    assert_eq!(rows.len(), 2, "{out}");
    let (ok, out, _) = wam(&["data", "inspect", d.join("human").to_str().unwrap(), "--json"]);
    assert!(ok);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v[0]["has_action"], false);
    assert_eq!(v[0]["episodes"], 1);

    // A few autoencoder steps on it write a checkpoint that loads.
    let ck = dir.path().join("ae.safetensors");
    let (ok, out, err) = wam(&["train-ae", "--data", d.to_str().unwrap(), "--steps", "3", "--batch", "4", "--width", "8", "--out", ck.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(out.contains("fingerprint"), "{out}");
    let m = wam_core::model::ae::TrainedAe::load(&ck, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert_eq!(m.ae.cfg.resolution, 32);
    let (ok, _, err) = wam(&["train-ae", "--data", dir.path().join("missing").to_str().unwrap(), "--out", ck.to_str().unwrap()]);
    assert!(!ok && err.contains("missing"), "{err}");
}

#[test]
fn bad_input_fails_clearly_without_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    for (args, want) in [
        (vec!["data", "inspect", "/nonexistent/dataset"], "LeRobot dataset"),
        (vec!["render", "--task", "pour-water"], "transfer-bottle"),
        (vec!["render", "--task", "swap-place", "--variant", "green-first", "--step", "3"], "red-first"),
        (vec!["render", "--setting", "moon"], "orig, new"),
    ] {
        let (ok, _, err) = wam(&args);
        assert!(!ok, "{args:?} should fail");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    // Writing a dataset over a non-empty folder is refused and the folder is untouched.
    let keep = dir.path().join("keep");
    std::fs::create_dir(&keep).unwrap();
    std::fs::write(keep.join("precious.txt"), "do not lose me").unwrap();
    let (ok, _, err) = wam(&["datagen", "--tasks", "swap-place", "--episodes", "1", "--out", keep.to_str().unwrap()]);
    assert!(!ok && err.contains("not empty"), "{err}");
    assert_eq!(std::fs::read_to_string(keep.join("precious.txt")).unwrap(), "do not lose me");
}
