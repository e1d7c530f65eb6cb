//! `wam dagger`: the shipped oracle acts, the scripted expert labels every state it reaches or
//! takes over in turn, and the episodes are a paired dataset that the training stages read
//! beside another.
use std::process::Command;
use wam_core::data::paired::PairedDataset;
use wam_tests::wam_bin;

fn wam(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(wam_bin()).args(args).output().expect("run wam");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

const ASSETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets");

#[test]
fn dagger_writes_labelled_pairs_that_training_reads_beside_other_data() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dg");
    let o = out.to_str().unwrap();
    let (ok, stdout, err) =
        wam(&["dagger", "--method", "oracle", "--models", ASSETS, "--tasks", "deliver-drink", "--settings", "orig", "--episodes", "1", "--seed", "60000", "--expert-steps", "0", "--out", o]);
    assert!(ok, "{err}");
    assert!(stdout.contains("1 labelled rollouts of oracle"), "{stdout}");

    // A paired dataset: the robot episode carries the expert's labels, the human one none.
    let p = PairedDataset::open(&out).unwrap();
    assert_eq!((p.robot.episodes.len(), p.human.episodes.len()), (1, 1));
    assert_eq!(p.pairs[0].human, vec![0]);
    let ep = p.robot.episode(0).unwrap();
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("dagger.json")).unwrap()).unwrap();
    let actions = ep.actions.expect("robot episodes carry actions");
    assert_eq!(m["episodes"][0]["steps"].as_u64().unwrap() as usize, actions.len());
    assert_eq!(m["episodes"][0]["seed"], 60000);
    assert!(m["episodes"][0].get("draw_steps").is_none(), "every labelled step is an example");
    // The labels are the expert's: within its speed limit, grippers fully open or closed (a
    // policy's sampled command would be neither now and then).
    for a in &actions {
        for o in [0, 5] {
            assert!(a[o..o + 3].iter().all(|v| v.abs() <= 0.8 * 0.03 + 1e-6), "{a:?}");
            assert!(a[o + 4] == 0.0 || a[o + 4] == 1.0, "{a:?}");
        }
    }

    // Interventions: the policy acts 12 steps, the expert 16, in turn; examples may start only
    // where the next 8 steps (the chunk, and the future frames 4 and 8 steps on) were the
    // expert's: 12–20 of each 28, or near the end when the expert ran to it.
    let iv = dir.path().join("iv");
    let (ok, _, err) =
        wam(&["dagger", "--method", "oracle", "--models", ASSETS, "--tasks", "deliver-drink", "--settings", "orig", "--episodes", "1", "--seed", "60000", "--out", iv.to_str().unwrap()]);
    assert!(ok, "{err}");
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(iv.join("dagger.json")).unwrap()).unwrap();
    assert_eq!((m["config"]["policy_steps"].as_u64(), m["config"]["expert_steps"].as_u64()), (Some(12), Some(16)));
    let len = m["episodes"][0]["steps"].as_u64().unwrap() as usize;
    let draws: Vec<usize> = m["episodes"][0]["draw_steps"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    assert!(draws.len() >= 9, "{draws:?}");
    assert!(draws.iter().all(|t| (12..=20).contains(&(t % 28)) || (t % 28 >= 12 && len - t < 8)), "{len} {draws:?}");
    assert!((12..=20).all(|t| draws.contains(&t)), "the first stretch of the expert's gives 9 examples: {draws:?}");
    let acts = PairedDataset::open(&iv).unwrap().robot.episode(0).unwrap().actions.unwrap();
    assert_eq!(acts.len(), len);
    // What ran at the draws is the expert's (its speed limit, its gripper), not a sampled chunk.
    for &t in &draws {
        for o in [0, 5] {
            assert!(acts[t][o..o + 3].iter().all(|v| v.abs() <= 0.8 * 0.03 + 1e-6), "{t}: {:?}", acts[t]);
        }
    }
    // Training reads the draw steps; a dagger.json that does not describe its dataset is refused.
    let ae = format!("{ASSETS}/ae.safetensors");
    let ivs = iv.to_str().unwrap();
    let tiny = ["pretrain", "--steps", "1", "--data", ivs, "--ae", ae.as_str(), "--preset", "tiny", "--batch", "2", "--warmup", "1", "--out"];
    let p1 = dir.path().join("p1.safetensors");
    let (ok, _, err) = wam(&[&tiny[..], &[p1.to_str().unwrap()]].concat());
    assert!(ok, "{err}");
    let mut bad = m.clone();
    bad["episodes"] = serde_json::json!([]);
    std::fs::write(iv.join("dagger.json"), bad.to_string()).unwrap();
    let (ok, _, err) = wam(&[&tiny[..], &[dir.path().join("p2.safetensors").to_str().unwrap()]].concat());
    assert!(!ok && err.contains("it lists 0 episodes, the dataset holds 1"), "{err}");
    let (ok, _, err) = wam(&["dagger", "--method", "oracle", "--models", ASSETS, "--policy-steps", "0", "--out", dir.path().join("np").to_str().unwrap()]);
    assert!(!ok && err.contains("at least one policy step"), "{err}");

    // The folder is not written twice.
    let (ok, _, err) = wam(&["dagger", "--method", "oracle", "--models", ASSETS, "--tasks", "deliver-drink", "--settings", "orig", "--episodes", "1", "--out", o]);
    assert!(!ok && err.contains("already exists"), "{err}");
    let (ok, _, err) = wam(&["dagger", "--method", "nope", "--out", dir.path().join("x").to_str().unwrap()]);
    assert!(!ok && err.contains("unknown method"), "{err}");

    // Pretraining and meta-training read two datasets as one (here the same one twice).
    let pre = dir.path().join("pre.safetensors");
    let common = ["--data", o, "--data", o, "--ae", ae.as_str(), "--preset", "tiny", "--batch", "2", "--warmup", "1"];
    let args: Vec<&str> = ["pretrain", "--steps", "1", "--out", pre.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, stdout, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(stdout.contains("pretrain: 2 robot episodes"), "{stdout}");
    let meta = dir.path().join("meta.safetensors");
    let args: Vec<&str> = ["meta-train", "--steps", "1", "--init", pre.to_str().unwrap(), "--out", meta.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, stdout, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(stdout.contains("meta-train: step 1 of 1"), "{stdout}");
    // A meta-trained model fine-tuned on them (--init) is a new run from step 0.
    let tuned = dir.path().join("tuned.safetensors");
    let args: Vec<&str> = ["meta-train", "--steps", "1", "--init", meta.to_str().unwrap(), "--out", tuned.to_str().unwrap()].into_iter().chain(common).collect();
    let (ok, stdout, err) = wam(&args);
    assert!(ok, "{err}");
    assert!(stdout.contains("meta-train: step 1 of 1"), "{stdout}");
}
