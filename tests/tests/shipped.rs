//! The model files shipped in `assets/` load, belong together (the WAM names the autoencoder's
//! fingerprint, the meta-trained model descends from the pretrained one's shape), and produce
//! a real action chunk on a sim frame.
use std::path::PathBuf;
use wam_core::model::ae::TrainedAe;
use wam_core::model::candle_core::Device;
use wam_core::model::policy::{Combine, Policy};
use wam_core::model::stages::TrainedWam;
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, World};

fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets").join(name)
}

#[test]
fn shipped_models_load_and_fit_together() {
    let dev = Device::Cpu;
    let ae = TrainedAe::load(&asset("ae.safetensors"), &dev).expect("assets/ae.safetensors");
    let pre = TrainedWam::load(&asset("wam-pretrain.safetensors"), &dev).expect("assets/wam-pretrain.safetensors");
    let wam = TrainedWam::load(&asset("wam.safetensors"), &dev).expect("assets/wam.safetensors");
    let no_kvm = TrainedWam::load(&asset("wam-no-kvm.safetensors"), &dev).expect("assets/wam-no-kvm.safetensors (the no-kvm baseline)");
    let afp = ae.fingerprint.clone().unwrap();
    assert_eq!(pre.ae_fingerprint, afp);
    assert_eq!(wam.ae_fingerprint, afp);
    // The no-kvm baseline is wam's meta-training with λ = 0 from the same backbone, so its inner
    // step is the L_vg step alone (first-order): the same model and inner loop otherwise
    // (results §20, §33, §36).
    assert_eq!((no_kvm.ae_fingerprint.as_str(), no_kvm.stage.as_str(), &no_kvm.wam.cfg), (afp.as_str(), "meta-train", &wam.wam.cfg));
    let nk = no_kvm.inner.expect("no-kvm records its inner loop");
    assert_eq!((nk.eta, nk.lambda, nk.vg, nk.human_clips), (1.0, 0.0, wam_core::model::meta::VgGrad::FirstOrder, 4));
    assert!(wam.wam.cfg.state_norm.is_some(), "the shipped WAM standardises its proprioception");
    // The shipped WAM records the inner loop it was meta-trained with (η 1, λ 10, no L_vg
    // step, 4 clips spread over the paired video; its backbone's variant vectors teaching the
    // read-out at weight 0.1, results §32, where no-kvm had no teacher); test time uses it.
    let inner = wam.inner.expect("the shipped WAM records its inner loop");
    assert_eq!((inner.eta, inner.lambda, inner.vg, inner.human_clips, inner.teacher_weight), (1.0, 10.0, wam_core::model::meta::VgGrad::Off, 4, 0.1));
    assert_eq!(nk.teacher_weight, 0.0);
    assert_eq!((wam.adapt_config().eta, wam.adapt_config().lambda), (1.0, 10.0));
    // and a demo writes as many clips into a memory as each paired video did there; a model
    // meta-trained without spread clips, or not at all, takes 16.
    assert_eq!((wam.clips_per_video(), pre.clips_per_video()), (4, wam_core::model::pipeline::DEMO_CLIPS));
    assert_ne!(no_kvm.fingerprint, wam.fingerprint);
    assert_eq!((pre.stage.as_str(), wam.stage.as_str()), ("pretrain", "meta-train"));
    // Meta-trained from a policy pretrained with the variant at the TTT blocks (results §12–§13),
    // whose variant vectors were dropped: the conditioning names the task only, as
    // wam-pretrain's does, the TTT layers normalise their keys and queries, and the policy reads
    // the arms' recent path as wam-pretrain's does (results §31, §33).
    let mut ttt = pre.wam.cfg.ttt.clone().unwrap();
    ttt.0.qk_norm = true;
    assert_eq!(wam.wam.cfg, wam_core::model::wam::WamConfig { ttt: Some(ttt), ..pre.wam.cfg.clone() });
    assert!(!wam.wam.cfg.variant_at_ttt && !wam.wam.cfg.variant_goals);
    assert!(!wam.wam.ttt_blocks().is_empty());
    // The oracle diagnostic: pretrained on the same frames, one goal per task × variant.
    let oracle = TrainedWam::load(&asset("wam-oracle.safetensors"), &dev).expect("assets/wam-oracle.safetensors (the oracle diagnostic)");
    assert_eq!((oracle.ae_fingerprint.as_str(), oracle.stage.as_str()), (afp.as_str(), "pretrain"));
    // It reads the arms' recent path (results §30), as scripts/train-default.sh trains it.
    assert!(oracle.wam.cfg.variant_goals && !oracle.wam.cfg.variant_at_ttt && oracle.wam.cfg.motion_history);
    assert_eq!(oracle.wam.cfg.goals, wam_core::model::samples::variant_goal_count());
    // cotrain and lora are trained from the shipped wam-pretrain (results §22, §33): its model,
    // and lora's rank-4 adapters in place of the TTT memory, written at test time as in its
    // meta-training (η 0.1, no KVM term, the L_vg step), and icl's model is wam-pretrain's
    // with two human clips in context (results §34).
    let cotrain = TrainedWam::load(&asset("wam-cotrain.safetensors"), &dev).expect("assets/wam-cotrain.safetensors");
    assert_eq!((cotrain.ae_fingerprint.as_str(), cotrain.stage.as_str(), &cotrain.wam.cfg), (afp.as_str(), "cotrain", &pre.wam.cfg));
    let icl = TrainedWam::load(&asset("wam-icl.safetensors"), &dev).expect("assets/wam-icl.safetensors");
    assert_eq!((icl.ae_fingerprint.as_str(), icl.stage.as_str()), (afp.as_str(), "icl-train"));
    assert_eq!(icl.wam.cfg, wam_core::model::wam::WamConfig { icl_clips: 2, ..pre.wam.cfg.clone() });
    assert!(pre.wam.cfg.motion_history, "wam-pretrain reads the arms' path (results §31, §33)");
    let lora = TrainedWam::load(&asset("wam-lora.safetensors"), &dev).expect("assets/wam-lora.safetensors");
    let mut adapter = pre.wam.cfg.ttt.clone().unwrap();
    (adapter.0.kind, adapter.0.fast_hidden) = (wam_core::model::ttt::FastKind::LowRank, 4);
    assert_eq!((lora.ae_fingerprint.as_str(), &lora.wam.cfg), (afp.as_str(), &wam_core::model::wam::WamConfig { ttt: Some(adapter), ..pre.wam.cfg.clone() }));
    let li = lora.inner.expect("lora records its inner loop");
    assert_eq!((li.eta, li.lambda, li.vg), (0.1, 0.0, wam_core::model::meta::VgGrad::FirstOrder));
    // One policy call on a real frame gives finite actions within the robot's limits.
    let spec = SceneSpec { task: Task::DeliverDrink, setting: Setting::New, embodiment: Embodiment::Robot, seed: 3, resolution: ae.ae.cfg.resolution as u32 };
    let mut world = World::new(spec).unwrap();
    let img = world.render().unwrap();
    let pol = Policy {
        wam: &wam.wam,
        ae: &ae,
        fast: Some(wam.wam.init_fast(1).unwrap()),
        context: None,
        stride: 4,
        ode_steps: 4,
        goal: 2,
        samples: 1,
        combine: Combine::Mean,
        temperature: 1.0,
        guidance: 1.0,
    };
    let hist = vec![pol.encode(&img).unwrap()];
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let (chunk, imagined) = pol.act(&hist, &[world.proprio().to_vec()], world.layout().table_h, &mut rng).unwrap();
    assert_eq!(chunk.len(), wam.wam.cfg.chunk);
    assert!(chunk.iter().flatten().all(|v| v.is_finite() && v.abs() <= 1.0));
    assert_eq!(imagined.len(), wam.wam.cfg.future_frames);
    assert_eq!(imagined[0].width, 64);
}
