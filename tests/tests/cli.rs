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
    for (cmd, words) in [
        ("render", "PNG"),
        ("demo", "expert"),
        ("tasks", "variants"),
        ("datagen", "LeRobot"),
        ("data", "Inspect"),
        ("bench", "speed"),
        ("train-ae", "autoencoder"),
        ("pretrain", "robot"),
        ("meta-train", "paired"),
        ("train-baseline", "baselines"),
        ("adapt", "memory"),
        ("imagine", "imagines"),
        ("rollout", "closed-loop"),
        ("memory", "library"),
        ("dagger", "takes over"),
    ] {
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

    // Pretraining and meta-training run to completion on it (tiny model, a few steps).
    let (ds, ae) = (d.to_str().unwrap(), ck.to_str().unwrap());
    let pre = dir.path().join("pre.safetensors");
    let common = ["--data", ds, "--ae", ae, "--preset", "tiny", "--batch", "2", "--warmup", "1", "--save-every", "2"];
    let log = dir.path().join("pre.jsonl");
    let args: Vec<&str> = ["pretrain", "--steps", "3", "--out", pre.to_str().unwrap(), "--log", log.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(out.contains("pretrain: step 3 of 3"), "{out}");
    assert_eq!(std::fs::read_to_string(&log).unwrap().lines().count(), 3);
    // Resuming to 5 steps continues from step 3.
    let args: Vec<&str> = ["pretrain", "--steps", "5", "--resume", pre.to_str().unwrap(), "--out", pre.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok && out.contains("step 5 of 5"), "{out}{err}");
    assert!(out.contains("resuming at step 3 with the optimiser state"), "{out}{err}");
    assert!(dir.path().join("pre.optim.safetensors").exists());
    // The stride is the model's: a resumed run may not change it.
    let args: Vec<&str> = ["pretrain", "--steps", "6", "--frame-stride", "3", "--resume", pre.to_str().unwrap(), "--out", pre.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, _, err) = wam(&args);
    assert!(!ok && err.contains("trained with --frame-stride 4"), "{err}");
    let meta = dir.path().join("meta.safetensors");
    let args: Vec<&str> = ["meta-train", "--steps", "2", "--init", pre.to_str().unwrap(), "--out", meta.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(out.contains("meta-train: step 2 of 2"), "{out}");
    // With TTT-MLP's LayerNorm in the fast network, every pretrained tensor carries over.
    let ln = dir.path().join("meta-ln.safetensors");
    // Also with normalised keys and the memory adapted on two clips spread over the paired
    // human video, read at 5× the memory's change: the model records them, and the run says
    // what the inner step did.
    let args: Vec<&str> = [
        "meta-train",
        "--steps",
        "1",
        "--fast",
        "mlp-ln",
        "--qk-norm",
        "--human-clips",
        "2",
        "--vg",
        "off",
        "--ttt-lr-scale",
        "10",
        "--read-gain",
        "5",
        "--init",
        pre.to_str().unwrap(),
        "--out",
        ln.to_str().unwrap(),
    ]
    .into_iter()
    .chain(common)
    .collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(out.contains("on 2 human clips spread over the paired video") && out.contains("after the inner step"), "{out}");
    let m = wam_core::model::stages::TrainedWam::load(&ln, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert_eq!(m.wam.cfg.ttt.as_ref().map(|t| (t.0.kind, t.0.qk_norm, t.0.read_gain)), Some((wam_core::model::ttt::FastKind::MlpLn, true, 5.0)));
    assert_eq!(m.inner.map(|i| i.human_clips), Some(2));
    // A resumed run keeps its own layers.
    let (ok, _, err) = wam(&["meta-train", "--qk-norm", "--resume", ln.to_str().unwrap(), "--steps", "2", "--out", ln.to_str().unwrap(), "--data", common[1], "--ae", common[3]]);
    assert!(!ok && err.contains("--qk-norm"), "{err}");
    // Nor its inner loop: the error says what the run was trained with.
    let (ok, _, err) = wam(&["meta-train", "--resume", ln.to_str().unwrap(), "--steps", "2", "--out", ln.to_str().unwrap(), "--data", common[1], "--ae", common[3]]);
    assert!(!ok && err.contains("--vg off --human-clips 2"), "{err}");
    let m = wam_core::model::stages::TrainedWam::load(&meta, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert_eq!((m.stage.as_str(), m.step), ("meta-train", 2));
    // A clock given to a pretrained and to a meta-trained model (`--clock` with --init); a
    // resumed run keeps its own.
    let clocked = dir.path().join("clock.safetensors");
    let args: Vec<&str> = ["pretrain", "--steps", "1", "--clock", "--init", pre.to_str().unwrap(), "--out", clocked.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok && out.contains("gets a clock"), "{out}{err}");
    assert!(wam_core::model::stages::TrainedWam::load(&clocked, &wam_core::model::candle_core::Device::Cpu).unwrap().wam.cfg.clock);
    let meta_clocked = dir.path().join("meta-clock.safetensors");
    let args: Vec<&str> = ["meta-train", "--steps", "1", "--clock", "--init", meta.to_str().unwrap(), "--out", meta_clocked.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok && out.contains("gets a clock"), "{out}{err}");
    let m = wam_core::model::stages::TrainedWam::load(&meta_clocked, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert!(m.wam.cfg.clock && m.inner.is_some());
    let (ok, _, err) = wam(&["pretrain", "--clock", "--resume", clocked.to_str().unwrap(), "--steps", "2", "--out", clocked.to_str().unwrap(), "--data", ds, "--ae", ae]);
    assert!(!ok && err.contains("--clock"), "{err}");
    // A new model that reads the arms' path, rolled out: the rollout gives it every step's state.
    let moving = dir.path().join("motion.safetensors");
    let args: Vec<&str> = ["pretrain", "--steps", "1", "--motion-history", "--out", moving.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{out}{err}");
    assert!(wam_core::model::stages::TrainedWam::load(&moving, &wam_core::model::candle_core::Device::Cpu).unwrap().wam.cfg.motion_history);
    let (ok, out, err) = wam(&["rollout", "--model", moving.to_str().unwrap(), "--ae", ae, "--task", "stamp-paper", "--variant", "left-mark", "--max-steps", "6", "--ode-steps", "1"]);
    assert!(ok && out.contains("mean progress"), "{out}{err}");
    // Meta-trained from it, the memory model keeps reading the path.
    let meta_moving = dir.path().join("meta-motion.safetensors");
    let args: Vec<&str> = ["meta-train", "--steps", "1", "--init", moving.to_str().unwrap(), "--out", meta_moving.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{out}{err}");
    let m = wam_core::model::stages::TrainedWam::load(&meta_moving, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert!(m.wam.cfg.motion_history && m.inner.is_some());
    // The diagnostic oracle with the variant where the memory's read-out enters (here with the
    // TTT branch on both blocks, not the preset's last one): meta-training from it drops the
    // variant vectors, so the goal names the task only, and keeps the TTT blocks.
    let vt = dir.path().join("variant-at-ttt.safetensors");
    let args: Vec<&str> = ["pretrain", "--steps", "2", "--oracle", "--variant-at-ttt", "--ttt-blocks", "0,1", "--out", vt.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, _, err) = wam(&args);
    assert!(ok, "{err}");
    let m = wam_core::model::stages::TrainedWam::load(&vt, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert!(m.wam.cfg.variant_at_ttt && m.wam.cfg.variant_goals);
    assert_eq!(m.wam.ttt_blocks(), vec![0, 1]);
    for bad in ["1,1", "2"] {
        let args: Vec<&str> = ["pretrain", "--steps", "1", "--ttt-blocks", bad, "--out", vt.to_str().unwrap()].into_iter().chain(common).collect();
        let (ok, _, err) = wam(&args);
        assert!(!ok && err.contains("--ttt-blocks"), "{bad}: {err}");
    }
    let vm = dir.path().join("variant-at-ttt-meta.safetensors");
    let args: Vec<&str> = ["meta-train", "--steps", "1", "--init", vt.to_str().unwrap(), "--out", vm.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok && out.contains("variant vectors are dropped"), "{out}{err}");
    let m = wam_core::model::stages::TrainedWam::load(&vm, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert!(!m.wam.cfg.variant_at_ttt && !m.wam.cfg.variant_goals);
    assert_eq!(m.wam.cfg.goals, wam_core::sim::Task::ALL.len());
    assert_eq!(m.wam.ttt_blocks(), vec![0, 1]);
    // Its variant vectors can teach the memory's read-out instead (a training-only term the
    // log and the checkpoint record); a model without them cannot teach, and a resumed run
    // needs its teacher again.
    let vtt = dir.path().join("variant-teacher-meta.safetensors");
    let vtt_log = dir.path().join("variant-teacher-meta.jsonl");
    let args: Vec<&str> = [
        "meta-train",
        "--steps",
        "2",
        "--vg",
        "off",
        "--init",
        vt.to_str().unwrap(),
        "--variant-teacher",
        vt.to_str().unwrap(),
        "--teacher-weight",
        "0.5",
        "--out",
        vtt.to_str().unwrap(),
        "--log",
        vtt_log.to_str().unwrap(),
    ]
    .into_iter()
    .chain(common)
    .collect();
    let (ok, out, err) = wam(&args);
    assert!(ok && out.contains("variant teacher"), "{out}{err}");
    let m = wam_core::model::stages::TrainedWam::load(&vtt, &wam_core::model::candle_core::Device::Cpu).unwrap();
    assert_eq!(m.inner.map(|i| i.teacher_weight), Some(0.5));
    let logged: Vec<wam_core::model::stages::WamStep> = std::fs::read_to_string(&vtt_log).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(logged.len() == 2 && logged.iter().all(|s| s.teacher.is_finite() && s.teacher > 0.0), "{logged:?}");
    let (ok, _, err) = wam(&["meta-train", "--resume", vtt.to_str().unwrap(), "--vg", "off", "--steps", "3", "--out", vtt.to_str().unwrap(), "--data", ds, "--ae", ae]);
    assert!(!ok && err.contains("--variant-teacher CKPT --teacher-weight 0.5"), "{err}");
    let args: Vec<&str> =
        ["meta-train", "--steps", "1", "--vg", "off", "--init", vt.to_str().unwrap(), "--variant-teacher", pre.to_str().unwrap(), "--out", vtt.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, _, err) = wam(&args);
    assert!(!ok && err.contains("has no variant vectors"), "{err}");
    let args: Vec<&str> = ["meta-train", "--steps", "1", "--init", vt.to_str().unwrap(), "--variant-teacher", vt.to_str().unwrap(), "--out", vtt.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, _, err) = wam(&args);
    assert!(!ok && err.contains("--vg off"), "{err}");
    let (ok, _, err) = wam(&["pretrain", "--variant-at-ttt", "--steps", "1", "--out", vt.to_str().unwrap(), "--data", ds, "--ae", ae]);
    assert!(!ok && err.contains("--oracle"), "{err}");
    // The three baselines train from the pretrained model with their own architectures.
    for (method, stage) in [("cotrain", "cotrain"), ("icl", "icl-train"), ("lora", "meta-train")] {
        let p = dir.path().join(format!("{method}.safetensors"));
        let args: Vec<&str> = ["train-baseline", method, "--steps", "2", "--init", pre.to_str().unwrap(), "--out", p.to_str().unwrap()].into_iter().chain(common).collect();
        let (ok, out, err) = wam(&args);
        assert!(ok && out.contains("step 2 of 2"), "{method}: {out}{err}");
        let m = wam_core::model::stages::TrainedWam::load(&p, &wam_core::model::candle_core::Device::Cpu).unwrap();
        assert_eq!((m.stage.as_str(), m.step), (stage, 2), "{method}");
        match method {
            "icl" => assert_eq!(m.wam.cfg.icl_clips, 2),
            "lora" => assert_eq!(m.wam.cfg.ttt.as_ref().map(|t| (t.0.kind, t.0.fast_hidden)), Some((wam_core::model::ttt::FastKind::LowRank, 4))),
            _ => assert_eq!(m.wam.cfg, wam_core::model::stages::TrainedWam::load(&pre, &wam_core::model::candle_core::Device::Cpu).unwrap().wam.cfg),
        }
    }
    let (ok, _, err) = wam(&["train-baseline", "prompting", "--data", ds, "--ae", ae, "--init", pre.to_str().unwrap(), "--out", meta.to_str().unwrap()]);
    assert!(!ok && err.contains("invalid value 'prompting'") && err.contains("cotrain, icl, lora, oracle"), "{err}");
    let (ok, _, err) = wam(&["meta-train", "--vg", "second", "--data", ds, "--ae", ae, "--init", pre.to_str().unwrap(), "--out", meta.to_str().unwrap()]);
    assert!(!ok && err.contains("possible values: off, first-order, exact"), "{err}");
    // A model is refused with an autoencoder it was not trained on.
    let other = dir.path().join("ae2.safetensors");
    let (ok, _, err) = wam(&["train-ae", "--data", ds, "--steps", "1", "--batch", "2", "--width", "8", "--seed", "9", "--out", other.to_str().unwrap()]);
    assert!(ok, "{err}");
    let (ok, _, err) = wam(&["meta-train", "--data", ds, "--ae", other.to_str().unwrap(), "--init", pre.to_str().unwrap(), "--steps", "1", "--out", meta.to_str().unwrap()]);
    assert!(!ok && err.contains("trained on autoencoder"), "{err}");
    let (ok, _, err) = wam(&["meta-train", "--data", ds, "--ae", ae, "--steps", "1", "--out", meta.to_str().unwrap()]);
    assert!(!ok && err.contains("--init"), "{err}");
    // The open-loop memory contrast reads the other variant's human video of the robot
    // episode's own scene (episode k of every variant has the same scene seed): the first video of
    // the other variant would be another scene for the second episodes.
    let two = dir.path().join("two-variants");
    let (ok, _, err) = wam(&["datagen", "--tasks", "swap-place", "--settings", "orig", "--episodes", "2", "--resolution", "32", "--out", two.to_str().unwrap()]);
    assert!(ok, "{err}");
    let (ok, out, err) = wam(&["open-loop", "--model", pre.to_str().unwrap(), "--ae", ae, "--data", two.to_str().unwrap(), "--memory", "contrast", "--examples", "4"]);
    assert!(ok && out.contains("other memories from the robot episode's own scene: 4 of 4"), "{out}{err}");
    // Memories are written from the model's own clip count (16 for one never meta-trained)
    // unless --clips says otherwise; --variant keeps one variant's episodes, and names bad ones.
    assert!(out.contains("16 clips a video") && out.contains("from 4 episodes"), "{out}");
    let contrast = ["open-loop", "--model", pre.to_str().unwrap(), "--ae", ae, "--data", two.to_str().unwrap(), "--memory", "contrast", "--examples", "4", "--task", "swap-place"];
    let (ok, out, err) = wam(&[&contrast[..], &["--variant", "red-first", "--clips", "2"]].concat());
    assert!(ok && out.contains("2 clips a video") && out.contains("from 2 episodes"), "{out}{err}");
    let (ok, _, err) = wam(&[&contrast[..], &["--variant", "purple-first"]].concat());
    assert!(!ok && err.contains("purple-first") && err.contains("--variant"), "{err}");

    // Use the model: adapt on a human video, imagine, roll out.
    let demo = dir.path().join("human.mp4");
    let (ok, _, err) = wam(&["demo", "--task", "swap-place", "--embodiment", "human", "--resolution", "32", "--out", demo.to_str().unwrap()]);
    assert!(ok, "{err}");
    let mem = dir.path().join("mem.safetensors");
    let m = ["--model", meta.to_str().unwrap(), "--ae", ae];
    let args: Vec<&str> = ["adapt", "--videos", demo.to_str().unwrap(), "--task", "swap-place", "--steps", "2", "--out", mem.to_str().unwrap()].into_iter().chain(m).collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(out.contains("step   0: L_vg") && out.contains("step   2: L_vg") && out.contains("wrote"), "{out}");
    let preview = dir.path().join("preview.mp4");
    let args: Vec<&str> =
        ["imagine", "--memory", mem.to_str().unwrap(), "--task", "swap-place", "--chunks", "2", "--ode-steps", "2", "--demo", demo.to_str().unwrap(), "--out", preview.to_str().unwrap()]
            .into_iter()
            .chain(m)
            .collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{out}{err}");
    let v = video::decode(&preview, &DecodeOptions::default()).unwrap();
    assert_eq!(v.frames[0].width, 64, "demo and imagined frames side by side");
    let video_out = dir.path().join("roll.mp4");
    let trace = dir.path().join("roll.jsonl");
    let args: Vec<&str> = [
        "rollout",
        "--memory",
        mem.to_str().unwrap(),
        "--task",
        "swap-place",
        "--variant",
        "red-first",
        "--episodes",
        "2",
        "--max-steps",
        "12",
        "--ode-steps",
        "2",
        "--video",
        video_out.to_str().unwrap(),
        "--trace",
        trace.to_str().unwrap(),
    ]
    .into_iter()
    .chain(m)
    .collect();
    let (ok, out, err) = wam(&args);
    assert!(ok, "{out}{err}");
    assert!(out.contains("episode 1 (seed 1): progress") && out.contains("object A picked up") && out.contains("mean progress"), "{out}");
    assert_eq!(video::decode(&video_out, &DecodeOptions::default()).unwrap().frames.len(), 12);
    // The trace holds every step of both episodes: state, action and where the objects are.
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(&trace).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let keys: Vec<(u64, u64)> = rows.iter().map(|r| (r["seed"].as_u64().unwrap(), r["step"].as_u64().unwrap())).collect();
    assert_eq!(keys, (0..2).flat_map(|s| (0..12).map(move |t| (s, t))).collect::<Vec<_>>());
    for r in &rows {
        assert_eq!((r["state"].as_array().unwrap().len(), r["action"].as_array().unwrap().len()), (10, 10), "{r}");
        let objects = r["objects"].as_object().unwrap();
        assert_eq!(objects.keys().collect::<Vec<_>>(), ["blue", "red"], "{r}");
        assert!(objects["red"][2].as_f64().unwrap() > 0.5, "an object's position is a world position on the table: {r}");
    }
    // Each episode starts at the home pose, and each step's gripper state is the command the step
    // before executed: state and action are recorded at the same step.
    for e in rows.chunks(12) {
        let s0: Vec<f64> = e[0]["state"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert!((s0[0] + 0.22).abs() < 1e-3 && (s0[5] - 0.22).abs() < 1e-3, "{s0:?}");
        for w in e.windows(2) {
            assert_eq!((&w[1]["state"][4], &w[1]["state"][9]), (&w[0]["action"][4], &w[0]["action"][9]), "{} then {}", w[0], w[1]);
        }
    }
    // A memory is refused by another model.
    let args: Vec<&str> = ["rollout", "--memory", mem.to_str().unwrap(), "--task", "swap-place", "--max-steps", "2", "--model", pre.to_str().unwrap(), "--ae", ae].into_iter().collect();
    let (ok, _, err) = wam(&args);
    assert!(!ok && err.contains("adapted in model"), "{err}");
}

#[test]
fn bad_input_fails_clearly_without_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    for (args, want) in [
        (vec!["data", "inspect", "/nonexistent/dataset"], "LeRobot dataset"),
        (vec!["render", "--task", "pour-water"], "transfer-bottle"),
        (vec!["render", "--task", "swap-place", "--variant", "green-first", "--step", "3"], "red-first"),
        (vec!["render", "--setting", "moon"], "orig, new"),
        (vec!["train-ae", "--data", "/nonexistent/dataset", "--detail=-1"], "--detail wants a weight"),
        (vec!["eval", "--methods", "wam-ttt", "--guidance", "20"], "--guidance wants a weight"),
        (vec!["rollout", "--task", "stamp-paper", "--guidance", "2"], "give one with --memory"),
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

#[test]
fn the_memory_library_works_from_the_shell_with_the_default_model() {
    let dir = tempfile::tempdir().unwrap();
    let lib = dir.path().join("lib");
    let l = lib.to_str().unwrap();
    let demo = wam_tests::human_video(dir.path(), wam_core::sim::Task::StampPaper, 1, 9);
    let run = |args: &[&str]| {
        let out = Command::new(wam_bin()).args(args).env("WAM_LIBRARY", l).current_dir(dir.path()).output().expect("run wam");
        (out.status.success(), String::from_utf8_lossy(&out.stdout).to_string(), String::from_utf8_lossy(&out.stderr).to_string())
    };
    // From another directory than the clone: the default model is still found.
    let (ok, out, err) = run(&["adapt", "--videos", demo.to_str().unwrap(), "--task", "stamp-paper", "--variant", "right-mark", "--save", "stamp-right"]);
    assert!(ok, "{err}");
    assert!(out.contains("saved memory stamp-right"), "{out}");
    // A rising objective is said to be the step the model was meta-trained with, never silent.
    let l = out.lines().find_map(|l| l.strip_prefix("L_adapt ")).unwrap_or_else(|| panic!("{out}"));
    let (before, after) = l.split_once(" → ").map(|(b, a)| (b.parse::<f64>().unwrap(), a.parse::<f64>().unwrap())).unwrap();
    assert_eq!(after > before, out.contains("the inner step the model was meta-trained with"), "{out}");
    let (ok, _, err) = run(&["adapt", "--videos", demo.to_str().unwrap(), "--task", "stamp-paper", "--save", "stamp-right"]);
    assert!(!ok && err.contains("already exists") && err.contains("--force"), "{err}");
    let (ok, _, err) = run(&["adapt", "--videos", demo.to_str().unwrap(), "--task", "stamp-paper", "--save", "../evil"]);
    assert!(!ok && err.contains("not a valid memory name"), "{err}");

    let (ok, out, _) = run(&["memory", "list"]);
    assert!(ok && out.contains("stamp-right") && out.contains("right-mark"), "{out}");
    let (ok, out, _) = run(&["memory", "show", "stamp-right", "--thumbnail", "t.png"]);
    assert!(ok && out.contains("matches the loaded model") && out.contains("human-stamp-paper-1-9.mp4"), "{out}");
    assert!(dir.path().join("t.png").exists());
    assert!(run(&["memory", "tag", "stamp-right", "--add", "good", "--notes", "one demo"]).0);
    assert!(run(&["memory", "rename", "stamp-right", "stamp-r"]).0);
    assert!(run(&["memory", "export", "stamp-r", "shared.safetensors"]).0);
    assert!(run(&["memory", "import", "shared.safetensors", "--name", "stamp-copy"]).0);
    assert!(run(&["memory", "blend", "stamp-r", "stamp-copy", "--weight", "0.3", "--name", "stamp-mix"]).0);
    assert!(run(&["memory", "delete", "stamp-copy"]).0);
    let (_, out, _) = run(&["memory", "list", "--trash"]);
    assert!(out.contains("stamp-copy"), "{out}");
    assert!(run(&["memory", "restore", "stamp-copy"]).0);
    let (ok, out, _) = run(&["memory", "list", "--json", "--tag", "good"]);
    assert!(ok);
    let rows: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let names: Vec<&str> = rows.iter().map(|r| r["memory"]["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["stamp-copy", "stamp-mix", "stamp-r"], "tags travel with export/import and blends");
    assert_eq!(rows[0]["memory"]["notes"], "one demo");

    // A corrupt file in the library is listed as such; the others still list.
    std::fs::write(lib.join("broken.safetensors"), b"garbage").unwrap();
    let (ok, out, _) = run(&["memory", "list"]);
    assert!(ok && out.contains("broken") && out.contains("CORRUPT") && out.contains("stamp-mix"), "{out}");
    // A memory of another model is refused on import.
    let other = dir.path().join("other.safetensors");
    let mut m = wam_core::memory::Memory::read(&lib.join("stamp-r.safetensors")).unwrap();
    m.meta.model_fingerprint = "0123456789abcdef".into();
    m.write(&other, false).unwrap();
    let (ok, _, err) = run(&["memory", "import", other.to_str().unwrap()]);
    assert!(!ok && err.contains("0123456789abcdef") && err.contains("adapt it again"), "{err}");

    // Apply to a rollout by name; the variant comes from the memory ("as shown").
    let (ok, out, err) = run(&["rollout", "--memory", "stamp-r", "--task", "stamp-paper", "--max-steps", "8"]);
    assert!(ok, "{err}");
    assert!(out.contains("(stamp-paper / right-mark / new)"), "{out}");
    let (ok, _, err) = run(&["rollout", "--memory", "nope", "--task", "stamp-paper"]);
    assert!(!ok && err.contains("no memory named \"nope\""), "{err}");
}
