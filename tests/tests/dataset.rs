//! LeRobot v3.0 round trip, refusal of broken datasets, and the paired dataset of `datagen`.
use std::sync::atomic::AtomicBool;
use wam_core::data::lerobot::{Dataset, IMAGE_KEY};
use wam_core::data::paired::{self, DatagenConfig, PairedDataset};
use wam_core::data::{phase_sync_all, DataError};
use wam_core::sim::expert::{human_episode, robot_episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task};

fn small(out: &std::path::Path) -> paired::Manifest {
    let cfg = DatagenConfig {
        tasks: vec![Task::DeliverDrink, Task::StampPaper],
        variants: vec!["left".into(), "right".into(), "left-mark".into()],
        settings: vec![Setting::Orig, Setting::New],
        episodes: 1,
        seed: 40,
        resolution: 48,
        action_noise: 0.0,
        lossless: false,
        workers: 2,
    };
    paired::generate(&cfg, out, &mut |_| {}, &AtomicBool::new(false)).unwrap()
}

#[test]
fn datagen_round_trips_through_the_reader() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paired");
    let m = small(&out);
    assert_eq!(m.robot_episodes, 6); // (left, right, left-mark) × (orig, new)
    let p = PairedDataset::open(&out).unwrap();
    assert!(p.robot.info.has_action() && !p.human.info.has_action());
    assert_eq!(p.pairs.len(), 6);
    assert_eq!(p.robot.info.codebase_version, "v3.0");

    // Episode 3 in job order is deliver-drink / right / new, seed 40: regenerate it and compare.
    let pair = &p.pairs[3];
    assert_eq!((pair.task.as_str(), pair.variant.as_str(), pair.setting.as_str()), ("deliver-drink", "right", "new"));
    let o = RecordOptions { render: true, max_steps: 400, action_noise: 0.0 };
    let spec = SceneSpec { task: Task::DeliverDrink, setting: Setting::New, embodiment: Embodiment::Robot, seed: 40, resolution: 48 };
    let want = robot_episode(spec, 2, o).unwrap();
    let got = p.robot.episode(pair.robot).unwrap();
    assert_eq!(got.states.len(), want.steps.len());
    for (g, w) in got.states.iter().zip(&want.steps) {
        assert_eq!(g.as_slice(), w.state.as_slice(), "states are stored exactly");
    }
    for (g, w) in got.actions.as_ref().unwrap().iter().zip(&want.steps) {
        assert_eq!(g.as_slice(), w.action.unwrap().as_slice(), "actions are stored exactly");
    }
    let frames = p.robot.frames(pair.robot, IMAGE_KEY).unwrap();
    assert_eq!(frames.len(), want.steps.len());
    for (g, w) in frames.iter().zip(&want.steps) {
        let w = w.image.as_ref().unwrap();
        let mad = g.rgb.iter().zip(&w.rgb).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>() / g.rgb.len() as f64;
        assert!(mad < 6.0, "frames within codec tolerance (mean abs diff {mad})");
    }
    let all = p.robot.all_frames(IMAGE_KEY).unwrap();
    assert_eq!(all.len(), p.robot.episodes.len());
    assert_eq!(all[pair.robot], frames, "one pass over the file gives the same frames");
    let info = got.meta.info.unwrap();
    assert_eq!((info.variant.as_str(), info.embodiment.as_str(), info.progress), ("right", "robot", 1.0));

    // Its human pair: same task and variant, no actions, phase-synchronisable.
    let h = p.human.episode(pair.human[0]).unwrap();
    assert!(h.actions.is_none());
    let hi = h.meta.info.unwrap();
    assert_eq!((hi.task_name.as_str(), hi.variant.as_str(), hi.embodiment.as_str()), ("deliver-drink", "right", "human"));
    let sync = phase_sync_all(got.states.len(), h.states.len());
    assert_eq!(sync[0], 0);
    assert!(sync.windows(2).all(|w| w[0] <= w[1]) && *sync.last().unwrap() < h.states.len());
    let hspec = SceneSpec { embodiment: Embodiment::Human, ..spec };
    assert_eq!(h.states.len(), human_episode(hspec, 2, 40, o).unwrap().steps.len());
    // Every pair lists only human episodes of its own task and variant.
    for pr in &p.pairs {
        for &hi in &pr.human {
            let i = p.human.episodes[hi].info.as_ref().unwrap();
            assert_eq!((&i.task_name, &i.variant), (&pr.task, &pr.variant));
        }
    }
    let rows = paired::summarize(&p.robot);
    assert_eq!(rows.len(), 6);
    assert!(rows.iter().all(|r| r.episodes == 1 && r.frames > 20));
}

#[test]
fn a_lossless_dataset_stores_the_rendered_frames_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paired");
    let cfg = DatagenConfig {
        tasks: vec![Task::TableBussing],
        variants: vec!["cup".into()],
        settings: vec![Setting::New],
        episodes: 1,
        seed: 3,
        resolution: 48,
        action_noise: 0.0,
        lossless: true,
        workers: 1,
    };
    paired::generate(&cfg, &out, &mut |_| {}, &AtomicBool::new(false)).unwrap();
    let p = PairedDataset::open(&out).unwrap();
    assert!(out.join(format!("robot/videos/{IMAGE_KEY}/chunk-000/file-000.mkv")).exists());
    let o = RecordOptions { render: true, max_steps: 400, action_noise: 0.0 };
    let spec = SceneSpec { task: Task::TableBussing, setting: Setting::New, embodiment: Embodiment::Robot, seed: p.robot.episodes[0].info.as_ref().unwrap().seed, resolution: 48 };
    let want = robot_episode(spec, 0, o).unwrap();
    let frames = p.robot.frames(0, IMAGE_KEY).unwrap();
    assert_eq!(frames.len(), want.steps.len());
    for (g, w) in frames.iter().zip(&want.steps) {
        assert!(g.rgb == w.image.as_ref().unwrap().rgb, "a lossless dataset's frames are the renders, bit for bit");
    }
}

#[test]
fn reader_refuses_broken_datasets_with_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paired");
    small(&out);
    let robot = out.join("robot");
    let info = robot.join("meta/info.json");
    let good = std::fs::read_to_string(&info).unwrap();

    std::fs::write(&info, "{ not json").unwrap();
    let e = Dataset::open(&robot).unwrap_err();
    assert!(matches!(e, DataError::Invalid(..)) && e.to_string().contains("info.json"), "{e}");

    std::fs::write(&info, good.replace("\"v3.0\"", "\"v2.1\"")).unwrap();
    let e = Dataset::open(&robot).unwrap_err();
    assert!(e.to_string().contains("v2.1"), "{e}");

    std::fs::write(&info, good.replace("\"fps\": 10", "\"fps\": \"ten\"")).unwrap();
    assert!(Dataset::open(&robot).unwrap_err().to_string().contains("fps"));

    std::fs::write(&info, &good).unwrap();
    Dataset::open(&robot).unwrap();
    let video = robot.join(format!("videos/{IMAGE_KEY}/chunk-000/file-000.mp4"));
    std::fs::remove_file(&video).unwrap();
    let e = Dataset::open(&robot).unwrap_err();
    assert!(matches!(e, DataError::Missing(..)) && e.to_string().contains("file-000.mp4"), "{e}");

    let e = Dataset::open(&dir.path().join("nowhere")).unwrap_err();
    assert!(e.to_string().contains("LeRobot dataset"), "{e}");

    // Writing over an existing dataset is refused.
    let e = paired::generate(
        &DatagenConfig { tasks: vec![Task::SwapPlace], variants: vec![], settings: vec![Setting::Orig], episodes: 1, seed: 0, resolution: 32, action_noise: 0.0, lossless: false, workers: 1 },
        &out,
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap_err();
    assert!(matches!(e, DataError::Exists(_)), "{e}");
    // An unknown variant name is refused before anything runs.
    let e = paired::generate(
        &DatagenConfig {
            tasks: vec![Task::SwapPlace],
            variants: vec!["far-box".into()],
            settings: vec![Setting::Orig],
            episodes: 1,
            seed: 0,
            resolution: 32,
            action_noise: 0.0,
            lossless: false,
            workers: 1,
        },
        &dir.path().join("other"),
        &mut |_| {},
        &AtomicBool::new(false),
    )
    .unwrap_err();
    assert!(e.to_string().contains("far-box"), "{e}");
}

#[test]
fn a_recorded_robot_episode_replays_in_its_scene_for_the_viewer() {
    use wam_core::data::replay::replay_episode;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paired");
    small(&out);
    let p = PairedDataset::open(&out).unwrap();
    for i in [0, 3] {
        let r = replay_episode(&p.robot, i).unwrap();
        let ep = p.robot.episode(i).unwrap();
        let info = ep.meta.info.unwrap();
        assert_eq!((r.spec.task.name(), r.spec.seed), (info.task_name.as_str(), info.seed));
        assert_eq!(r.poses.len(), ep.states.len() + 1, "a pose per step and the final one");
        assert!(r.max_state_error < 1e-4, "the replay follows the recording: {}", r.max_state_error);
        assert!((r.score.progress - info.progress).abs() < 1e-9, "{} vs {}", r.score.progress, info.progress);
        assert_eq!(r.frames.len(), ep.states.len());
        assert_eq!(r.description.bodies.len(), r.poses[0].poses.len());
        assert_ne!(r.poses[0].poses, r.poses.last().unwrap().poses, "the robot moved");
    }
    let e = replay_episode(&p.human, 0).err().expect("human episodes have no actions").to_string();
    assert!(e.contains("only robot episodes can be replayed"), "{e}");
}

#[test]
fn encoded_latents_are_cached_per_autoencoder_and_dataset() {
    use wam_core::model::ae::{AeConfig, TrainedAe};
    use wam_core::model::samples::encode_dataset;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paired");
    small(&out);
    let p = PairedDataset::open(&out).unwrap();
    let dev = wam_core::model::candle_core::Device::Cpu;
    let cfg = AeConfig { resolution: 48, latent: 12, channels: 4, width: 8 };
    let mut ae = TrainedAe::new(cfg, &dev, 3).unwrap();
    let flat = |eps: &[wam_core::model::samples::EncodedEpisode]| -> Vec<f32> { eps.iter().flat_map(|e| e.latents.flatten_all().unwrap().to_vec1::<f32>().unwrap()).collect() };
    // An autoencoder that was never saved has no fingerprint: nothing is cached.
    let fresh = flat(&encode_dataset(&p.robot, &ae, &dev).unwrap());
    let cache = p.robot.root.join(".wam-cache");
    assert!(!cache.exists());
    ae.save(&dir.path().join("ae.safetensors"), &Default::default()).unwrap();
    let first = flat(&encode_dataset(&p.robot, &ae, &dev).unwrap());
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1);
    let second = flat(&encode_dataset(&p.robot, &ae, &dev).unwrap());
    assert_eq!(fresh, first);
    assert_eq!(first, second);
    // Another autoencoder gets its own entry, with its own latents.
    let mut other = TrainedAe::new(cfg, &dev, 4).unwrap();
    other.save(&dir.path().join("ae2.safetensors"), &Default::default()).unwrap();
    let third = flat(&encode_dataset(&p.robot, &other, &dev).unwrap());
    assert_ne!(third, first);
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 2);
    // A cache file that is corrupt is re-encoded, not trusted.
    for f in std::fs::read_dir(&cache).unwrap() {
        std::fs::write(f.unwrap().path(), b"junk").unwrap();
    }
    assert_eq!(flat(&encode_dataset(&p.robot, &ae, &dev).unwrap()), first);
}
