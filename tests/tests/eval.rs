//! The evaluation harness: the steering classifier against hand-labelled expert rollouts of
//! every variant, trials reproducible from their seed, and `wam eval --quick` end to end with
//! resume.
use std::process::Command;
use wam_core::eval::{load_method, performed_variant, run_trial, trial_scene, EvalConfig, Method, TrialKey};
use wam_core::sim::expert::{robot_episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task};
use wam_tests::wam_bin;

#[test]
fn the_steering_classifier_names_the_variant_every_expert_performed() {
    let o = RecordOptions { render: false, max_steps: 400, action_noise: 0.0 };
    for task in Task::ALL {
        for (v, name) in task.variants().iter().enumerate() {
            for (setting, seed) in [(Setting::Orig, 5), (Setting::New, 6)] {
                let spec = SceneSpec { task, setting, embodiment: Embodiment::Robot, seed, resolution: 64 };
                let ep = robot_episode(spec, v, o).unwrap();
                let frames: Vec<_> = ep.steps.iter().map(|s| s.frame.clone()).collect();
                assert_eq!(performed_variant(&ep.layout, &frames), Some(v), "{task} {name} {setting}: the expert performed {name}");
            }
        }
    }
    // Doing nothing performs no variant.
    let spec = SceneSpec { task: Task::DeliverDrink, setting: Setting::New, embodiment: Embodiment::Robot, seed: 1, resolution: 64 };
    let ep = robot_episode(spec, 0, RecordOptions { render: false, max_steps: 400, action_noise: 0.0 }).unwrap();
    assert_eq!(performed_variant(&ep.layout, &[ep.steps[0].frame.clone()]), None);
}

#[test]
fn a_trial_is_reproducible_from_its_seed() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let cfg = EvalConfig { max_steps: Some(8), ode_steps: 4, eta: Some(0.01), ..EvalConfig::with_seed(500) };
    let m = load_method(&dir, Method::WamTtt).unwrap();
    let key = TrialKey { method: Method::WamTtt, task: Task::SwapPlace, setting: Setting::New, index: 3, demos: 1, swap: false };
    let a = run_trial(&m, &cfg, key).unwrap();
    let b = run_trial(&m, &cfg, key).unwrap();
    assert_eq!((a.seed, &a.shown, &a.performed, a.progress), (b.seed, &b.shown, &b.performed, b.progress));
    assert_eq!(a.seed, 503);
    assert!(Task::SwapPlace.variants().contains(&a.shown.as_str()));
    assert!(a.memory_bytes > 0, "wam-ttt keeps a memory");
    // Every method sees the same scene and variant for the same trial index.
    assert_eq!(trial_scene(&cfg, Task::SwapPlace, 3), (503, Task::SwapPlace.variant(&a.shown).unwrap()));
    // The baselines run on the same trial: icl keeps its context's keys and values, cotrain
    // nothing, lora an adapter far smaller than the TTT memory.
    let bytes = |m: Method| run_trial(&load_method(&dir, m).unwrap(), &cfg, TrialKey { method: m, ..key }).unwrap().memory_bytes;
    let (icl, cotrain, lora) = (bytes(Method::Icl), bytes(Method::Cotrain), bytes(Method::Lora));
    assert!(icl > 0 && cotrain == 0 && lora > 0 && lora < a.memory_bytes, "icl {icl}, cotrain {cotrain}, lora {lora}, wam-ttt {}", a.memory_bytes);
    // Two videos double icl's context; the memory of the TTT methods stays the same size.
    let two = |m: Method| run_trial(&load_method(&dir, m).unwrap(), &cfg, TrialKey { method: m, demos: 2, ..key }).unwrap().memory_bytes;
    assert_eq!(two(Method::Icl), 2 * icl);
    assert_eq!(two(Method::WamTtt), a.memory_bytes);
    // --clips reaches the memory: by default a video writes as many clips as meta-training
    // wrote from each paired video (the shipped wam: 4); 16 write another memory, the same size.
    assert_eq!(m.wam.clips_per_video(), 4);
    let with_clips = |c: Option<usize>| run_trial(&m, &EvalConfig { clips: c, ..cfg.clone() }, key).unwrap();
    let sixteen = with_clips(Some(16));
    assert_ne!(sixteen.memory_digest, a.memory_digest, "16 clips write the same memory as 4");
    assert_eq!(sixteen.memory_bytes, a.memory_bytes);
    assert_eq!(with_clips(Some(4)).memory_digest, a.memory_digest);
    // The memory is written with the paper's objective L_vg + λ L_KVM; --vg-weight reaches it.
    assert_eq!(m.wam.adapt_config().vg_weight, 1.0);
    let with_vg = |w: Option<f64>| run_trial(&m, &EvalConfig { vg_weight: w, ..cfg.clone() }, key).unwrap().memory_digest;
    assert_eq!(with_vg(Some(1.0)), a.memory_digest);
    assert_ne!(with_vg(Some(0.0)), a.memory_digest, "L_vg's step changes nothing");
    // --expert-prefix hands the first steps to the scripted expert: with all of them its
    // rollout is the expert's, which completes the shown variant.
    let expert = EvalConfig { max_steps: None, expert_prefix: Some(Task::TableBussing.horizon()), ..cfg.clone() };
    let nt = load_method(&dir, Method::NoTtt).unwrap();
    let t = run_trial(&nt, &expert, TrialKey { method: Method::NoTtt, task: Task::TableBussing, ..key }).unwrap();
    assert_eq!((t.progress, t.performed.as_deref()), (1.0, Some(t.shown.as_str())), "{t:?}");
    let empty = tempfile::tempdir().unwrap();
    assert!(load_method(empty.path(), Method::NoKvm).err().unwrap().to_string().contains("not trained yet"));
}

#[test]
fn wam_eval_quick_writes_a_well_formed_report_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let run_with = |extra: &[&str]| {
        Command::new(wam_bin())
            .args(["eval", "--quick", "--methods", "no-ttt,wam-ttt,icl,lora", "--tasks", "deliver-drink,stamp-paper", "--demos", "1,2", "--out", out.to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap()
    };
    let run = || run_with(&[]);
    let o = run();
    let (so, se) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{so}\n{se}");
    assert!(so.contains("16 trials to run (0 already done)"), "{so}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for part in [
        "## Progress (%) per task",
        "| deliver-drink |",
        "| stamp-paper |",
        "**average**",
        "## Steering accuracy",
        "## Protocol ablation",
        "| no-meta | not run |",
        "## Target",
        "wam-ttt − no-ttt on `new`",
        "## Demo-count scaling",
        "| icl | 2 |",
        "| wam-ttt | 1 |",
    ] {
        assert!(md.contains(part), "{part:?} missing from\n{md}");
    }
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["trials"].as_object().unwrap().len(), 16);
    let t = &json["trials"]["wam-ttt/deliver-drink/new/d1/0000"];
    assert!(t["progress"].as_f64().unwrap() >= 0.0 && t["shown"].is_string());
    // Each trial says where its rollout stopped: a step or null per milestone of the shown
    // variant's rubric, whose reached weights are its progress.
    for line in std::fs::read_to_string(out.join("trials.jsonl")).unwrap().lines() {
        let t: serde_json::Value = serde_json::from_str(line).unwrap();
        let task: Task = t["key"]["task"].as_str().unwrap().parse().unwrap();
        let shown = task.variants().iter().position(|v| *v == t["shown"].as_str().unwrap()).unwrap();
        let rules = wam_core::sim::tasks::rubric(task, shown);
        let reached = t["reached_at"].as_array().unwrap();
        assert_eq!(reached.len(), rules.len(), "{line}");
        let w: f64 = reached.iter().zip(&rules).filter(|(r, _)| r.is_u64()).map(|(_, r)| r.weight).sum();
        assert!((w - t["progress"].as_f64().unwrap()).abs() < 1e-9, "{line}");
    }
    assert!(std::fs::metadata(out.join("chart.png")).unwrap().len() > 1000);
    // Run again: nothing left to do, the same report.
    let o = run();
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 trials to run (16 already done)"));
    assert_eq!(std::fs::read_to_string(out.join("trials.jsonl")).unwrap().lines().count(), 16);

    // A method whose checkpoint is missing is skipped and named in the report.
    let models = dir.path().join("models");
    std::fs::create_dir(&models).unwrap();
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
    for f in ["ae.safetensors", "wam-pretrain.safetensors"] {
        std::fs::copy(assets.join(f), models.join(f)).unwrap();
    }
    let out2 = dir.path().join("eval2");
    let o =
        Command::new(wam_bin()).args(["eval", "--quick", "--methods", "no-ttt,icl", "--tasks", "swap-place", "--models", models.to_str().unwrap(), "--out", out2.to_str().unwrap()]).output().unwrap();
    let so = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && so.contains("skipping icl"), "{so}");
    assert!(std::fs::read_to_string(out2.join("report.md")).unwrap().contains("**icl** not run"));
    // Trials of a checkpoint that has since been replaced are not mixed with the new one's:
    // the resumed run is refused, naming the method and both checkpoints.
    std::fs::copy(assets.join("wam-oracle.safetensors"), models.join("wam-pretrain.safetensors")).unwrap();
    let o = Command::new(wam_bin()).args(["eval", "--quick", "--methods", "no-ttt", "--tasks", "swap-place", "--models", models.to_str().unwrap(), "--out", out2.to_str().unwrap()]).output().unwrap();
    let se = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && se.contains("cannot be resumed") && se.contains("no-ttt trials came from"), "{se}");
    // And so is a run with other settings (the way draws are combined among them).
    for other in [["--vg-weight", "0"], ["--combine", "medoid"]] {
        let o = run_with(&other);
        assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("other settings"), "{}", String::from_utf8_lossy(&o.stderr));
    }
    // Bad demo counts are refused.
    let o = Command::new(wam_bin()).args(["eval", "--quick", "--demos", "0", "--out", out2.to_str().unwrap()]).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--demos"));
    // So are a sampler without Euler steps, a temperature out of range and an unknown way to
    // combine draws.
    for bad in [["--ode-steps", "0"], ["--temperature", "5"], ["--combine", "mode"]] {
        let o = Command::new(wam_bin()).args(["eval", "--quick"]).args(bad).args(["--out", out2.to_str().unwrap()]).output().unwrap();
        assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains(bad[0]), "{}", String::from_utf8_lossy(&o.stderr));
    }
}
