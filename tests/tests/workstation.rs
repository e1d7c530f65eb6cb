//! The session API end to end with the shipped model: a scripted session (load two human
//! videos, adapt with falling losses, imagine, roll out with streamed states and milestones,
//! save, reload in a new session, identical rollout), cancellation, busy refusal, bad input.
use std::sync::mpsc::Receiver;
use std::time::Duration;
use wam_core::memory::MemoryError;
use wam_core::sim::{Setting, Task};
use wam_core::workstation::{AdaptRequest, Event, Job, Options, Outcome, PreviewRequest, RolloutRequest, VariantChoice, Workstation, WorkstationError};
use wam_tests::{human_video, shipped_model};

fn open(dir: &std::path::Path) -> Workstation {
    open_with(dir, shipped_model())
}

fn open_with(dir: &std::path::Path, model: wam_core::workstation::Model) -> Workstation {
    let lib = dir.join("library");
    Workstation::new(model, &lib, Options::for_library(&lib)).unwrap()
}

/// Every event up to and including the job's `Finished`.
fn until_finished(rx: &Receiver<Event>) -> (Vec<Event>, Outcome) {
    let mut seen = Vec::new();
    loop {
        let e = rx.recv_timeout(Duration::from_secs(120)).expect("the job finishes");
        if let Event::Finished { outcome, .. } = &e {
            let o = outcome.clone();
            seen.push(e);
            return (seen, o);
        }
        seen.push(e);
    }
}

/// Waits for the next event that `wanted` accepts (the job's first progress report, say).
fn until_event(rx: &Receiver<Event>, wanted: impl Fn(&Event) -> bool) {
    while !wanted(&rx.recv_timeout(Duration::from_secs(60)).expect("the event arrives")) {}
}

fn rollout_req(seed: u64) -> RolloutRequest {
    RolloutRequest { max_steps: 24, ..RolloutRequest::new(Task::DeliverDrink, Setting::New, seed) }
}

#[test]
fn a_scripted_session_adapts_previews_rolls_out_saves_and_replays_identically() {
    let dir = tempfile::tempdir().unwrap();
    let ws = open(dir.path());
    let rx = ws.subscribe();
    let other = ws.subscribe(); // a second observer sees the same stream
    let a = ws.load_video(&human_video(dir.path(), Task::DeliverDrink, 2, 1)).unwrap();
    let b = ws.load_video(&human_video(dir.path(), Task::DeliverDrink, 2, 2)).unwrap();
    assert_eq!(ws.session().demos.len(), 2);
    ws.trim_demo(b, 2, ws.session().demos[1].decoded.len()).unwrap();

    // Adapt: progress per step, losses fall, the memory becomes current.
    let mut req = AdaptRequest::new(Task::DeliverDrink);
    req.variant = Some(2);
    req.cfg.steps = 3;
    req.cfg.eta = 0.05;
    ws.adapt(req).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    let totals: Vec<f64> = events.iter().filter_map(|e| if let Event::AdaptProgress { total, .. } = e { Some(*total) } else { None }).collect();
    assert_eq!(totals.len(), 4, "one event per step and one at W_N");
    assert!(totals.windows(2).all(|w| w[1] < w[0]), "L_TTT falls step by step: {totals:?}");
    assert!(events.iter().any(|e| matches!(e, Event::AdaptEncoding { demo: 1, demos: 2 })));
    let meta = ws.session().memory.as_ref().expect("current memory").meta.clone();
    assert_eq!((meta.task.as_str(), meta.variant.as_deref(), meta.sources.len()), ("deliver-drink", Some("right"), 2));
    assert_eq!(meta.sources[1].frames.0, 2, "the trim is recorded");
    assert!(meta.sources.iter().all(|s| s.sha256.len() == 16));
    assert_eq!(meta.model_fingerprint, ws.model().fingerprint);

    // Imagine: frames stream and are kept.
    ws.preview(PreviewRequest { task: Task::DeliverDrink, setting: Setting::New, seed: 3, chunks: 2, use_memory: true }).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    let n = events.iter().filter(|e| matches!(e, Event::PreviewFrame { .. })).count();
    assert!(n > 2);
    assert_eq!(ws.session().preview.as_ref().unwrap().len(), n);

    // Roll out "as shown": the scene, then a state and a camera frame per step; the
    // milestone events are exactly the ones the final score reached.
    ws.rollout(rollout_req(7)).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    assert!(matches!(events[1], Event::Scene { variant: Some(2), .. }), "{:?}", events[1]);
    let states: Vec<_> = events.iter().filter_map(|e| if let Event::SimState { poses, .. } = e { Some(poses.clone()) } else { None }).collect();
    assert_eq!(states.len(), 24);
    assert!(states.windows(2).all(|w| w[1].step == w[0].step + 1), "a state per control step");
    assert_ne!(states[0].poses, states[23].poses, "the robot moved");
    assert_eq!(events.iter().filter(|e| matches!(e, Event::CameraFrame { .. })).count(), 24);
    let Some(Event::RolloutScore { score, steps, .. }) = events.iter().find(|e| matches!(e, Event::RolloutScore { .. })).cloned() else { panic!("no score") };
    assert_eq!(steps, 24);
    let streamed: Vec<String> = events.iter().filter_map(|e| if let Event::Milestone { name, .. } = e { Some(name.clone()) } else { None }).collect();
    let reached: Vec<String> = score.milestones.iter().filter(|m| m.reached_at.is_some()).map(|m| m.name.clone()).collect();
    assert_eq!(streamed, reached);
    let first = ws.session().rollout.clone().unwrap();
    assert_eq!(first.poses.len(), 24);

    // The other observer saw the whole session too.
    let mut count = 0;
    while other.try_recv().is_ok() {
        count += 1;
    }
    assert!(count > 60, "{count} events");

    // The rollout's video is saved by a job (the UI thread never encodes); into a folder that
    // does not exist it fails, naming the file, and leaves nothing.
    let video = dir.path().join("rollout.avi");
    ws.save_rollout_video(&video).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    assert!(matches!(events.first(), Some(Event::Started { job: Job::SaveVideo, .. })), "{:?}", events.first());
    let saved = wam_core::video::decode(&video, &Default::default()).unwrap();
    assert_eq!(saved.frames.len(), first.frames.len());
    let nowhere = dir.path().join("no-such-folder").join("rollout.avi");
    ws.save_rollout_video(&nowhere).unwrap();
    assert!(matches!(until_finished(&rx).1, Outcome::Failed(why) if why.contains("rollout.avi")));
    assert!(!nowhere.exists());

    // Save, reload in a fresh session, apply, and the same seed gives the same rollout.
    ws.save_memory("drink-right", false).unwrap();
    assert!(matches!(ws.save_memory("drink-right", false), Err(WorkstationError::Memory(MemoryError::Exists(_)))));
    drop(ws);
    let ws2 = open(dir.path());
    let rx2 = ws2.subscribe();
    let meta2 = ws2.apply_memory("drink-right").unwrap();
    assert_eq!(meta2.loss_after, meta.loss_after);
    ws2.rollout(rollout_req(7)).unwrap();
    assert_eq!(until_finished(&rx2).1, Outcome::Done);
    let again = ws2.session().rollout.clone().unwrap();
    assert_eq!(again.poses.iter().map(|p| p.poses.clone()).collect::<Vec<_>>(), first.poses.iter().map(|p| p.poses.clone()).collect::<Vec<_>>());
    assert_eq!(again.score, first.score);
    // Without the memory the WAM acts differently: the memory is really read.
    ws2.rollout(RolloutRequest { use_memory: false, variant: VariantChoice::Index(2), ..rollout_req(7) }).unwrap();
    assert_eq!(until_finished(&rx2).1, Outcome::Done);
    assert_ne!(ws2.session().rollout.as_ref().unwrap().poses.last().unwrap().poses, first.poses.last().unwrap().poses);
    let _ = a;
}

#[test]
fn cancelling_stops_jobs_promptly_and_leaves_the_session_consistent() {
    let dir = tempfile::tempdir().unwrap();
    let ws = open(dir.path());
    let rx = ws.subscribe();
    ws.load_video(&human_video(dir.path(), Task::DeliverDrink, 0, 3)).unwrap();

    // A long rollout, cancelled after its first states.
    ws.rollout(RolloutRequest { max_steps: 5000, variant: VariantChoice::Index(0), ..rollout_req(1) }).unwrap();
    for _ in 0..3 {
        until_event(&rx, |e| matches!(e, Event::SimState { .. }));
    }
    // Busy: a second job is refused, naming the running one.
    let refused = ws.adapt(AdaptRequest::new(Task::DeliverDrink));
    assert!(matches!(refused, Err(WorkstationError::Busy(wam_core::workstation::Job::Rollout))), "{refused:?}");
    assert!(refused.unwrap_err().to_string().contains("busy with a rollout"));
    assert!(ws.cancel());
    let (_, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Cancelled);
    let r = ws.session().rollout.clone().unwrap();
    assert!(r.cancelled && r.poses.len() < 5000 && r.poses.len() >= 3, "{} steps", r.poses.len());
    assert_eq!(ws.busy(), None);

    // A long adaptation, cancelled after its first step: no memory appears.
    let mut req = AdaptRequest::new(Task::DeliverDrink);
    req.cfg.steps = 500;
    ws.adapt(req).unwrap();
    until_event(&rx, |e| matches!(e, Event::AdaptProgress { .. }));
    ws.cancel();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Cancelled);
    assert!(events.iter().filter(|e| matches!(e, Event::AdaptProgress { .. })).count() < 10);
    assert!(ws.session().memory.is_none(), "a cancelled adaptation changes nothing");
    // And the workstation takes the next job.
    ws.preview(PreviewRequest { task: Task::DeliverDrink, setting: Setting::Orig, seed: 0, chunks: 1, use_memory: true }).unwrap();
    assert_eq!(until_finished(&rx).1, Outcome::Done);
}

#[test]
fn bad_input_gives_clear_errors_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let ws = open(dir.path());
    let rx = ws.subscribe();
    // Adapting with no demos, rolling out "as shown" with no memory.
    let e = ws.adapt(AdaptRequest::new(Task::SwapPlace)).unwrap_err().to_string();
    assert!(e.contains("load a human video"), "{e}");
    let e = ws.rollout(rollout_req(0)).unwrap_err().to_string();
    assert!(e.contains("as shown") && e.contains("choose a variant"), "{e}");
    // A corrupt video and a missing one; the good demo stays.
    let good = ws.load_video(&human_video(dir.path(), Task::SwapPlace, 1, 4)).unwrap();
    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"this is not a video at all").unwrap();
    let e = ws.load_video(&junk).unwrap_err().to_string();
    assert!(e.contains("junk.mp4") && e.contains("not a readable video"), "{e}");
    assert!(ws.load_video(&dir.path().join("nope.mp4")).unwrap_err().to_string().contains("no such file"));
    assert_eq!(ws.session().demos.iter().map(|d| d.id).collect::<Vec<_>>(), vec![good]);
    let e = ws.trim_demo(good, 5, 1).unwrap_err().to_string();
    assert!(e.contains("cannot trim"), "{e}");
    assert!(ws.remove_demo(999).is_err());
    // Saving with nothing adapted; applying a memory that is not there; a bad name.
    assert!(ws.save_memory("x", false).unwrap_err().to_string().contains("adapt one first"));
    assert!(ws.apply_memory("missing").unwrap_err().to_string().contains("no memory named \"missing\""));
    assert!(ws.apply_memory("../etc/passwd").unwrap_err().to_string().contains("not a valid memory name"));
    // An inner loop run far past any step the model was meta-trained with writes weights no
    // memory may hold: refused where it ran, with what to change, and no memory is made.
    let mut req = AdaptRequest::new(Task::SwapPlace);
    req.cfg.eta = 1e9;
    req.cfg.steps = 2;
    ws.adapt(req).unwrap();
    let (_, outcome) = until_finished(&rx);
    match outcome {
        Outcome::Failed(why) => assert!(why.contains("inner loop diverged") && why.contains("fewer steps"), "{why}"),
        o => panic!("{o:?}"),
    }
    assert!(ws.session().memory.is_none());
    // No camera here (or camera 97 does not exist anywhere): the job fails clearly.
    ws.record(wam_core::workstation::RecordRequest { camera: 97, seconds: 1.0 }).unwrap();
    let (_, outcome) = until_finished(&rx);
    match outcome {
        Outcome::Failed(why) => assert!(why.contains("no camera at index 97"), "{why}"),
        o => panic!("{o:?}"),
    }
    assert_eq!(ws.session().demos.len(), 1);
    assert!(ws.session().last_error.as_deref().unwrap().contains("camera"));
}

#[test]
fn an_avatar_demo_adapts_and_rolls_out_judged_by_the_variant_performed() {
    let dir = tempfile::tempdir().unwrap();
    let ws = open(dir.path());
    let rx = ws.subscribe();
    // The built-in human avatar makes the demo: real frames of the chosen variant and scene.
    let id = ws.avatar_demo(Task::TableBussing, 1, Setting::New, 5).unwrap();
    let d = ws.session().demos.iter().find(|d| d.id == id).cloned().unwrap();
    let named = format!("table-bussing / {} / new / seed 5", Task::TableBussing.variants()[1]);
    assert!(d.len() > 30 && d.source.contains(&named), "{} frames from {}", d.len(), d.source);
    assert_eq!(d.sha256.len(), 16);
    assert!(ws.avatar_demo(Task::TableBussing, 9, Setting::New, 5).is_err(), "no variant 9");
    // Adapt without saying which variant the demo shows, then roll out "as shown".
    ws.adapt(AdaptRequest::new(Task::TableBussing)).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    let Some(Event::AdaptDone { stats, .. }) = events.iter().find(|e| matches!(e, Event::AdaptDone { .. })).cloned() else { panic!("no AdaptDone") };
    assert_eq!(stats.change.len(), 2, "one figure per TTT block");
    assert!(stats.change.iter().chain(&stats.residual_share).all(|v| v.is_finite() && *v > 0.0), "{stats:?}");
    assert_eq!(ws.resolve_variant(Task::TableBussing, VariantChoice::AsShown).unwrap(), None);
    ws.rollout(RolloutRequest { max_steps: 16, ..RolloutRequest::new(Task::TableBussing, Setting::New, 5) }).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    let Some(Event::RolloutScore { score, shown, performed, .. }) = events.iter().find(|e| matches!(e, Event::RolloutScore { .. })).cloned() else { panic!("no score") };
    assert_eq!(shown, None);
    let r = ws.session().rollout.clone().unwrap();
    assert_eq!((r.shown, r.performed), (None, performed));
    // Judged against the performed variant when there is one (else the best-scoring one).
    assert!(r.variant < 3 && (score.progress - r.score.progress).abs() < 1e-12);
    if let Some(p) = performed {
        assert_eq!(r.variant, p);
    }
}

#[test]
fn a_video_loads_as_a_job_with_progress_and_a_cancelled_or_failed_load_adds_nothing() {
    use wam_core::sim::world::Image;
    let dir = tempfile::tempdir().unwrap();
    let ws = open(dir.path());
    let rx = ws.subscribe();
    // 60 s at 30 fps of flat frames whose grey level moves: 1 800 source frames, 600 kept.
    let long = dir.path().join("long.avi");
    let frames: Vec<Image> = (0..1800u32).map(|i| Image { width: 32, height: 24, rgb: vec![(i % 256) as u8; 32 * 24 * 3] }).collect();
    wam_core::video::encode(&long, &frames, 30.0).unwrap();
    ws.load(&long).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    let progress: Vec<(usize, usize)> = events.iter().filter_map(|e| if let Event::Decoding { read, total } = e { Some((*read, *total)) } else { None }).collect();
    assert!(progress.len() >= 10, "{} progress events", progress.len());
    assert_eq!(progress.last(), Some(&(1800, 1800)));
    assert!(events.iter().any(|e| matches!(e, Event::DemosChanged)));
    let s = ws.session();
    assert_eq!((s.demos.len(), s.demos[0].len()), (1, 600));
    drop(s);
    // Cancelled at its first progress report: no demo appears, and the next job runs.
    ws.load(&long).unwrap();
    until_event(&rx, |e| matches!(e, Event::Decoding { .. }));
    ws.cancel();
    let (_, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Cancelled);
    assert_eq!(ws.session().demos.len(), 1, "a cancelled load adds nothing");
    // A file that is not a video fails, naming it, and loses nothing.
    let junk = dir.path().join("junk.mp4");
    std::fs::write(&junk, b"not a video").unwrap();
    ws.load(&junk).unwrap();
    let (_, outcome) = until_finished(&rx);
    assert!(matches!(&outcome, Outcome::Failed(why) if why.contains("junk.mp4: not a readable video")), "{outcome:?}");
    assert_eq!(ws.session().demos.len(), 1);
}

/// One test-time pipeline (issue 14): the workstation, `wam eval` and `wam bench model` write
/// the same memory, to the bit, from the same video, model and settings — the avatar's
/// deliver-drink / left demo in the new setting, seed 7, which is `bench model`'s demo.
#[test]
fn the_workstation_eval_and_bench_write_the_same_memory_from_one_video() {
    use wam_core::eval::{load_method, trial_memory, EvalConfig, Method};
    use wam_core::model::pipeline::weights_digest;
    let dir = tempfile::tempdir().unwrap();
    let ws = open(dir.path());
    let rx = ws.subscribe();
    ws.avatar_demo(Task::DeliverDrink, 0, Setting::New, 7).unwrap();
    let cfg = ws.adapt_config();
    assert_eq!((cfg.steps, cfg.seed), (1, 0));
    ws.adapt(AdaptRequest { cfg, ..AdaptRequest::new(Task::DeliverDrink) }).unwrap();
    assert!(matches!(until_finished(&rx).1, Outcome::Done), "adaptation finished");
    let from_ws = weights_digest(&ws.session().memory.expect("a memory").fast).unwrap();

    // `wam eval`'s memory for a trial shown this video (seed 0 is the inner loop's noise seed
    // the workstation uses).
    let assets = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let loaded = load_method(&assets, Method::WamTtt).unwrap();
    let frames = ws.session().demos[0].frames();
    let ecfg = EvalConfig::with_seed(0);
    let from_eval = weights_digest(&trial_memory(&loaded, &ecfg, true, Task::DeliverDrink, std::slice::from_ref(&frames), 0).unwrap()).unwrap();
    assert_eq!(from_eval, from_ws, "eval and the workstation wrote different memories");
    // Another video writes another memory (the digest is not constant).
    let other = trial_memory(&loaded, &ecfg, true, Task::DeliverDrink, &[frames[10..].to_vec()], 0).unwrap();
    assert_ne!(weights_digest(&other).unwrap(), from_ws);

    // `wam bench model` reports the digest of the memory it timed.
    let out = std::process::Command::new(wam_tests::wam_bin())
        .args(["bench", "model", "--model", assets.join("wam.safetensors").to_str().unwrap(), "--ae", assets.join("ae.safetensors").to_str().unwrap(), "--batch", "2", "--reps", "1", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["memory_digest"].as_str(), Some(from_ws.as_str()), "bench model timed another memory");
    // The meta-training step of the shipped model's own recipe (its four clips a demo and its
    // variant teacher), as the checkpoint records it.
    assert!(v["meta_step_recipe_b16_ms"].as_f64().is_some_and(|t| t > 0.0), "{v}");
    assert_eq!(v["meta_step_recipe"]["human_clips"].as_u64(), Some(4), "{v}");
    // Against another build (here the same binary), --json prints the ratios as JSON alone.
    let out = std::process::Command::new(wam_tests::wam_bin())
        .args([
            "bench",
            "model",
            "--model",
            assets.join("wam.safetensors").to_str().unwrap(),
            "--ae",
            assets.join("ae.safetensors").to_str().unwrap(),
            "--batch",
            "2",
            "--reps",
            "1",
            "--rounds",
            "1",
            "--json",
            "--compare",
        ])
        .arg(wam_tests::wam_bin())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)));
    for k in ["policy_step_ms", "adapt_10s_ms", "train_step_b16_ms"] {
        let r = v[k]["speedup"].as_f64().unwrap_or_else(|| panic!("no speed-up for {k}: {v}"));
        assert!(r.is_finite() && r > 0.0, "{k}: {r}");
    }
    assert!(String::from_utf8_lossy(&out.stderr).contains("figure (best of 1, ms)"));
}

/// Replaying a recorded episode and showing a scene are jobs like any other (issue 14): they
/// stream through the session's events, refuse to interleave with a rollout, and cancel.
#[test]
fn a_replay_and_a_shown_scene_are_jobs_that_nothing_interleaves_with() {
    use wam_core::data::replay::replay_episode;
    use wam_core::workstation::Job;
    let dir = tempfile::tempdir().unwrap();
    let ds = wam_tests::stamp_dataset(&dir.path().join("d"));
    let ws = open(dir.path());
    let rx = ws.subscribe();

    let r = replay_episode(&ds.robot, 0).unwrap();
    let steps = r.poses.len();
    ws.replay(r).unwrap();
    let busy = ws.rollout(RolloutRequest { variant: VariantChoice::Index(0), ..rollout_req(3) });
    assert!(matches!(busy, Err(WorkstationError::Busy(Job::Replay))), "{busy:?}");
    assert!(matches!(ws.show_scene(Task::DeliverDrink, Setting::New, 1), Err(WorkstationError::Busy(Job::Replay))));
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    assert!(matches!(events[0], Event::Started { job: Job::Replay, .. }));
    assert!(matches!(events[1], Event::Scene { task: Task::StampPaper, variant: Some(_), .. }), "{:?}", events[1]);
    assert_eq!(events.iter().filter(|e| matches!(e, Event::SimState { .. })).count(), steps);
    let score = events.iter().find_map(|e| if let Event::RolloutScore { score, .. } = e { Some(score.progress) } else { None }).expect("the replay's score");
    assert!((score - 1.0).abs() < 1e-9, "the expert's episode scores 1, got {score}");

    // Cancelled at its first state: it stops there, and the workstation is free again.
    ws.replay(replay_episode(&ds.robot, 0).unwrap()).unwrap();
    until_event(&rx, |e| matches!(e, Event::SimState { .. }));
    assert!(ws.cancel());
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Cancelled);
    assert!(events.iter().filter(|e| matches!(e, Event::SimState { .. })).count() < steps / 2);

    // A shown scene: its description (no variant), its first poses, nothing run.
    ws.show_scene(Task::TableBussing, Setting::Orig, 5).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    assert!(matches!(&events[1], Event::Scene { task: Task::TableBussing, variant: None, seed: 5, .. }), "{:?}", events[1]);
    assert!(matches!(&events[2], Event::SimState { poses, .. } if poses.step == 0));
    assert_eq!(events.len(), 4, "started, scene, first poses, finished");
}

#[test]
fn the_oracle_rolls_out_the_variant_it_is_given_and_asks_for_one() {
    // An oracle's goal names the variant; the workstation once gave it the task's index, which
    // in the oracle's goal table is another task's variant (table-bussing got transfer-bottle's
    // far box).
    let asset = |f: &str| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets").join(f);
    let model = wam_core::workstation::Model::load(&asset("wam-oracle.safetensors"), &asset("ae.safetensors")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let ws = open_with(dir.path(), model);
    let rx = ws.subscribe();
    ws.rollout(RolloutRequest { variant: VariantChoice::Index(0), ..RolloutRequest::new(Task::TableBussing, Setting::Orig, 200000) }).unwrap();
    let (events, outcome) = until_finished(&rx);
    assert_eq!(outcome, Outcome::Done);
    let Some(Event::RolloutScore { score, performed, .. }) = events.iter().find(|e| matches!(e, Event::RolloutScore { .. })).cloned() else { panic!("no score") };
    assert!(score.progress >= 0.5 && performed == Some(0), "the shipped oracle does table-bussing: {} {performed:?}", score.progress);
    // Without a memory that names its variant, an oracle has nothing to imagine: refused.
    let e = ws.preview(PreviewRequest { task: Task::TableBussing, setting: Setting::Orig, seed: 1, chunks: 1, use_memory: false });
    assert!(e.unwrap_err().to_string().contains("this model is an oracle"));
}
