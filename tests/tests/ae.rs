//! The frame autoencoder and checkpoints: shapes, the convolution against a naive one, pixel
//! shuffles, gradients reach every parameter, a tiny model overfits, checkpoints round-trip and
//! refuse corrupt or foreign files, and training is reproducible from its seed.
use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use wam_core::model::ae::{self, depth_to_space, space_to_depth, AeConfig, Conv3, TrainedAe};
use wam_core::model::candle_core::{DType, Device, Tensor};
use wam_core::model::candle_nn::{VarBuilder, VarMap};
use wam_core::model::checkpoint::CheckpointError;
use wam_core::model::train::{self, TrainOptions};
use wam_core::sim::world::Image;

fn tiny() -> AeConfig {
    AeConfig { resolution: 16, latent: 4, channels: 4, width: 8 }
}

fn frames(n: usize, r: u32) -> Vec<Image> {
    (0..n).map(|k| Image { width: r, height: r, rgb: (0..r * r * 3).map(|i| (((i / 3) % r * 16 + (i / 3) / r * 8 + (i % 3) * 50 + k as u32 * 40) % 256) as u8).collect() }).collect()
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn shapes_and_pixel_shuffles() {
    let dev = Device::Cpu;
    let m = TrainedAe::new(tiny(), &dev, 1).unwrap();
    let x = ae::images_to_tensor(&frames(3, 16).iter().collect::<Vec<_>>(), 16, &dev).unwrap();
    let z = m.ae.encode(&x).unwrap();
    assert_eq!(z.dims(), &[3, 4, 4, 4]);
    assert_eq!(m.ae.decode(&z).unwrap().dims(), &[3, 16, 16, 3]);
    let s = space_to_depth(&x, 4).unwrap();
    assert_eq!(s.dims(), &[3, 4, 4, 48]);
    assert_eq!(flat(&depth_to_space(&s, 4).unwrap()), flat(&x));
    // Position (0, 0) of the shuffled tensor holds the top-left 4×4 block, row by row.
    let xv = flat(&x);
    let sv = flat(&s);
    assert_eq!(sv[3], xv[3]); // pixel (0, 1), channel 0
    assert_eq!(sv[12], xv[16 * 3]); // pixel (1, 0), channel 0

    // Image ↔ tensor is exact on the pixel grid.
    let imgs = frames(2, 16);
    let back = ae::tensor_to_images(&ae::images_to_tensor(&imgs.iter().collect::<Vec<_>>(), 16, &dev).unwrap()).unwrap();
    assert_eq!(back, imgs);
    assert!(ae::images_to_tensor(&[&frames(1, 8)[0]], 16, &dev).is_err(), "wrong frame size is refused");
}

#[test]
fn conv3_matches_a_naive_convolution() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let conv = Conv3::new(2, 3, VarBuilder::from_varmap(&vm, DType::F32, &dev).pp("c")).unwrap();
    wam_core::model::seeded_init(&vm, 5, |_, _| 0.5).unwrap();
    let data = vm.data().lock().unwrap();
    let w = flat(data["c.weight"].as_tensor());
    let b = flat(data["c.bias"].as_tensor());
    drop(data);
    let (h, wd, cin, cout) = (5, 4, 2, 3);
    let xv: Vec<f32> = (0..h * wd * cin).map(|i| ((i * 7) % 11) as f32 / 5.0 - 1.0).collect();
    let x = Tensor::from_vec(xv.clone(), (1, h, wd, cin), &dev).unwrap();
    let y = flat(&conv.forward(&x).unwrap());
    for yy in 0..h {
        for xx in 0..wd {
            for o in 0..cout {
                let mut s = b[o];
                for dy in 0..3 {
                    for dx in 0..3 {
                        let (sy, sx) = (yy as i64 + dy as i64 - 1, xx as i64 + dx as i64 - 1);
                        if sy < 0 || sx < 0 || sy >= h as i64 || sx >= wd as i64 {
                            continue;
                        }
                        for c in 0..cin {
                            let inp = xv[(sy as usize * wd + sx as usize) * cin + c];
                            s += inp * w[((dy * 3 + dx) * cin + c) * cout + o];
                        }
                    }
                }
                let got = y[(yy * wd + xx) * cout + o];
                assert!((got - s).abs() < 1e-5, "({yy},{xx},{o}): {got} vs {s}");
            }
        }
    }
}

#[test]
fn every_parameter_of_every_preset_gets_a_finite_nonzero_gradient() {
    let dev = Device::Cpu;
    for cfg in [tiny(), AeConfig::cpu_small()] {
        let m = TrainedAe::new(cfg, &dev, 2).unwrap();
        let r = cfg.resolution;
        let x = ae::images_to_tensor(&frames(2, r as u32).iter().collect::<Vec<_>>(), r, &dev).unwrap();
        let grads = m.ae.loss(&x).unwrap().backward().unwrap();
        let data = m.varmap.data().lock().unwrap();
        assert!(data.len() >= 14);
        for (name, var) in data.iter() {
            let g = flat(grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{name}: no gradient")));
            assert!(g.iter().all(|v| v.is_finite()), "{name}: non-finite gradient");
            assert!(g.iter().any(|v| *v != 0.0), "{name}: zero gradient");
        }
    }
}

fn opts(steps: usize, seed: u64) -> TrainOptions {
    TrainOptions { steps, batch: 4, lr: 5e-3, min_lr: 1e-4, warmup: 5, weight_decay: 0.0, clip: 1.0, seed, action_weight: 1.0 }
}

#[test]
fn a_tiny_autoencoder_overfits_and_training_is_reproducible() {
    let dev = Device::Cpu;
    let fr = frames(4, 16);
    let mut losses = Vec::new();
    let m = train::train_ae(tiny(), &fr, &opts(150, 3), 0.0, &dev, &mut |s| losses.push(s.loss), &AtomicBool::new(false)).unwrap();
    let first: f64 = losses[..5].iter().sum::<f64>() / 5.0;
    let last = train::ae_error(&m, &fr, &dev).unwrap();
    assert!(last < first / 5.0, "loss should fall by a large factor: {first} → {last}");
    let mut again = Vec::new();
    train::train_ae(tiny(), &fr, &opts(150, 3), 0.0, &dev, &mut |s| again.push(s.loss), &AtomicBool::new(false)).unwrap();
    assert_eq!(losses, again, "same seed, same run");
    let mut other = Vec::new();
    train::train_ae(tiny(), &fr, &opts(150, 4), 0.0, &dev, &mut |s| other.push(s.loss), &AtomicBool::new(false)).unwrap();
    assert_ne!(losses, other);
}

#[test]
fn checkpoints_round_trip_and_refuse_bad_files() {
    let dev = Device::Cpu;
    let dir = tempfile::tempdir().unwrap();
    let fr = frames(4, 16);
    let mut m = train::train_ae(tiny(), &fr, &opts(10, 1), 0.0, &dev, &mut |_| {}, &AtomicBool::new(false)).unwrap();
    let p = dir.path().join("ae.safetensors");
    let fp = m.save(&p, &BTreeMap::new()).unwrap();
    let back = TrainedAe::load(&p, &dev).unwrap();
    assert_eq!(back.fingerprint.as_deref(), Some(fp.as_str()));
    assert_eq!(back.latent_mean, m.latent_mean);
    let x = ae::images_to_tensor(&fr.iter().collect::<Vec<_>>(), 16, &dev).unwrap();
    assert_eq!(flat(&back.ae.encode(&x).unwrap()), flat(&m.ae.encode(&x).unwrap()), "identical outputs");
    // Truncated, garbage, missing, foreign.
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(TrainedAe::load(&cut, &dev), Err(CheckpointError::Corrupt(..))));
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"definitely not safetensors").unwrap();
    assert!(matches!(TrainedAe::load(&junk, &dev), Err(CheckpointError::Corrupt(..))));
    assert!(matches!(TrainedAe::load(&dir.path().join("none"), &dev), Err(CheckpointError::Io(..))));
    let other = dir.path().join("other.safetensors");
    let t: std::collections::HashMap<String, Tensor> = [("w".to_string(), Tensor::zeros(3, DType::F32, &dev).unwrap())].into();
    wam_core::model::checkpoint::save(&other, "wam-memory", "{}", &t, &BTreeMap::new()).unwrap();
    let e = TrainedAe::load(&other, &dev).err().unwrap();
    assert!(matches!(e, CheckpointError::WrongKind(..)) && e.to_string().contains("wam-memory"), "{e}");
    // A flipped byte in the weights no longer matches the fingerprint.
    let mut bad = bytes.clone();
    let n = bad.len();
    bad[n - 3] ^= 0x40;
    let tampered = dir.path().join("tampered.safetensors");
    std::fs::write(&tampered, &bad).unwrap();
    let e = TrainedAe::load(&tampered, &dev).err().unwrap();
    assert!(e.to_string().contains("fingerprint"), "{e}");
}

#[test]
fn detail_weights_raise_a_small_object_above_the_flat_table_and_ones_give_the_plain_loss() {
    let (w, h) = (16u32, 16u32);
    let mut img = Image { width: w, height: h, rgb: vec![180; (w * h * 3) as usize] };
    assert!(ae::detail_weights(&img, 8.0).iter().all(|&v| v == 1.0), "a flat frame: all ones");
    // A 2×2 red cube at (5, 9).
    for (x, y) in [(5, 9), (6, 9), (5, 10), (6, 10)] {
        let i = ((y * w + x) * 3) as usize;
        img.rgb[i..i + 3].copy_from_slice(&[220, 40, 40]);
    }
    let wt = ae::detail_weights(&img, 8.0);
    let at = |x: u32, y: u32| wt[(y * w + x) as usize];
    assert!(at(5, 9) > 20.0 * at(0, 0) && at(0, 0) == 1.0, "cube {} against far table {}", at(5, 9), at(0, 0));
    assert!(ae::detail_weights(&img, 0.0).iter().all(|&v| v == 1.0), "alpha 0: plain MSE");
    // The weighted loss with all-ones weights is the plain loss; weights move it.
    let dev = Device::Cpu;
    let m = train::train_ae(tiny(), &frames(2, 16), &opts(3, 1), 0.0, &dev, &mut |_| {}, &AtomicBool::new(false)).unwrap();
    let x = ae::images_to_tensor(&[&img], 16, &dev).unwrap();
    let plain = m.ae.loss(&x).unwrap().to_scalar::<f32>().unwrap();
    let ones = m.ae.weighted_loss(&x, &Tensor::ones((1, 16, 16, 1), DType::F32, &dev).unwrap()).unwrap().to_scalar::<f32>().unwrap();
    assert!((plain - ones).abs() < 1e-6 * plain.max(1.0), "{plain} vs {ones}");
    let wts = Tensor::from_vec(wt, (1, 16, 16, 1), &dev).unwrap();
    let weighted = m.ae.weighted_loss(&x, &wts).unwrap().to_scalar::<f32>().unwrap();
    assert!((weighted - plain).abs() > 1e-4 * plain, "the weights change the loss: {plain} vs {weighted}");
    // Training with them runs and is reproducible.
    let run = |seed| {
        let mut l = Vec::new();
        train::train_ae(tiny(), &frames(2, 16), &opts(5, seed), 8.0, &dev, &mut |s| l.push(s.loss), &AtomicBool::new(false)).unwrap();
        l
    };
    assert_eq!(run(1), run(1));
}
