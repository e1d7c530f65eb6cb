//! `wam bench model`: what the model costs on this machine, measured on the paths that run —
//! the training step (variables, forward + backward), the meta-training step (first-order and
//! exact second order), and at test time the frozen model: adaptation of a 10-second video,
//! a policy step with its imagined frames decoded, and the 16-frame preview of the Preview
//! screen (sim frame, encode, policy calls, decode). Each figure comes with the FLOPs of its
//! matmuls (counted from the shapes the model runs) and the GFLOP/s reached.
//!
//! `--compare OTHER` runs another build's `wam bench model` in alternation with this one and
//! prints the ratios, so "N× faster than before" is one run on one machine.

use anyhow::{Context, Result};
use rand::SeedableRng;
use serde_json::{json, Map, Value};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use wam_core::model::adapt::{adapt, memory_stats, AdaptConfig};
use wam_core::model::ae::{AeConfig, TrainedAe};
use wam_core::model::candle_core::{Device, Tensor};
use wam_core::model::meta::{meta_loss, second_order_enabled, MetaConfig, VariantTeacher, VgGrad};
use wam_core::model::pipeline::{memory_from_videos, videos_to_clips, weights_digest, DEMO_CLIPS};
use wam_core::model::policy::{imagine, Combine, Policy};
use wam_core::model::samples::{goal_of, variant_goal_count};
use wam_core::model::stages::TrainedWam;
use wam_core::model::wam::{flow_loss, randn, sample, FlowBatch, Mode, WamConfig};
use wam_core::sim::expert::{human_episode, RecordOptions};
use wam_core::sim::{Embodiment, SceneSpec, Setting, Task, DEFAULT_RESOLUTION};

/// Options of `wam bench model`.
pub struct ModelBench {
    pub model: Option<PathBuf>,
    pub ae: PathBuf,
    pub batch: usize,
    pub reps: usize,
    pub json: bool,
    pub compare: Option<PathBuf>,
    /// Alternations of the two builds under `compare`.
    pub rounds: usize,
    /// Internal: only the exact meta step (run in a child with CANDLE_GRAD_DO_NOT_DETACH=1).
    pub only_exact: bool,
}

/// Matmul FLOPs of one WAM forward pass over `b` examples of `lv` video tokens (of which `lf`
/// future ones reach the head) and `la` action tokens (0: video generation), with or without
/// the TTT residuals.
pub fn forward_flops(c: &WamConfig, b: usize, lv: usize, lf: usize, la: usize, ttt: bool) -> f64 {
    let mm = |m: usize, k: usize, n: usize| 2.0 * (m * k * n) as f64;
    let d = c.dim;
    let mut f = mm(b * lv, c.token_dim(), d) + mm(b * lf, d, c.token_dim()) + 2.0 * mm(b, d, d);
    if la > 0 {
        f += mm(b, c.state_dim, d) + mm(b * (la - 1), c.action_dim, d) + mm(b * (la - 1), d, c.action_dim);
    }
    for bi in 0..c.blocks {
        for l in [lv, la].into_iter().filter(|&l| l > 0) {
            // modulation, qkv, output projection, MLP
            f += mm(b, d, 6 * d) + mm(b * l, d, 3 * d) + mm(b * l, d, d) + 2.0 * mm(b * l, d, c.mlp_ratio * d);
        }
        let l = lv + la;
        f += 2.0 * mm(b * c.heads * l, d / c.heads, l); // QKᵀ and AV
        if let (true, Some((t, blocks))) = (ttt, &c.ttt) {
            if blocks.contains(&bi) {
                f += 2.0 * mm(b * lv, d, t.inner()) + 2.0 * mm(b * t.heads * lv, t.head_dim, t.fast_hidden);
            }
        }
    }
    f
}

fn put(out: &mut Map<String, Value>, k: &str, secs: f64, flops: f64) {
    out.insert(format!("{k}_ms"), json!(secs * 1e3));
    if flops > 0.0 {
        out.insert(format!("{k}_gflop"), json!(flops / 1e9));
        out.insert(format!("{k}_gflops"), json!(flops / secs / 1e9));
    }
}

fn time(reps: usize, f: &mut dyn FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm up
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        f()?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    Ok(best)
}

pub fn run(o: ModelBench) -> Result<()> {
    if let Some(other) = &o.compare {
        return compare(&o, other);
    }
    let r = measure(&o)?;
    if o.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print_table(&r);
    }
    Ok(())
}

/// Every figure, as the JSON object `--json` prints.
fn measure(o: &ModelBench) -> Result<Value> {
    let dev = Device::Cpu;
    let m = match &o.model {
        Some(p) => TrainedWam::load(p, &dev).with_context(|| format!("loading {}", p.display()))?,
        None => TrainedWam::new(WamConfig::cpu_small(), &dev, 0, "")?,
    };
    let c = m.wam.cfg.clone();
    let b = o.batch;
    let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let video = randn(&[b, c.video_tokens(), c.token_dim()], &mut r, &dev)?;
    let state = randn(&[b, c.state_input_dim()], &mut r, &dev)?;
    let actions = randn(&[b, c.chunk, c.action_dim], &mut r, &dev)?;
    let goal = Tensor::new(vec![0u32; b].as_slice(), &dev)?;
    let fb = FlowBatch { video: &video, state: Some(&state), actions: Some(&actions), goal: &goal, context: None };
    let lv = c.video_tokens();
    let lf = c.future_frames * c.tokens_per_frame();
    let la = c.chunk + 1;
    let has_ttt = !m.wam.ttt_blocks().is_empty();
    let mut out = Map::new();
    let meta_exact = |out: &mut Map<String, Value>| -> Result<()> {
        if !has_ttt {
            return Ok(());
        }
        let human = randn(&[b, lv, c.token_dim()], &mut rand_chacha::ChaCha8Rng::seed_from_u64(1), &dev)?;
        let cfg = MetaConfig { steps: 1, eta: 0.1, lambda: 0.04, vg: VgGrad::Exact, human_clips: 0, teacher_weight: 0.0 };
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let t = time(o.reps, &mut || {
            meta_loss(&m.wam, &human, &fb, &cfg, None, &mut r)?.outer.backward()?;
            Ok(())
        })?;
        put(out, "meta_step_exact_b16", t, 0.0);
        Ok(())
    };
    if o.only_exact {
        meta_exact(&mut out)?;
        return Ok(Value::Object(out));
    }
    let fwd_flops = forward_flops(&c, b, lv, lf, la, false);
    let t = time(o.reps, &mut || {
        flow_loss(&m.wam, &fb, Mode::Policy, None, &mut r)?;
        Ok(())
    })?;
    put(&mut out, "forward_b16", t, fwd_flops);
    let t = time(o.reps, &mut || {
        let (a, l) = flow_loss(&m.wam, &fb, Mode::Policy, None, &mut r)?;
        (a + l.ok_or_else(|| anyhow::anyhow!("no action loss"))?)?.backward()?;
        Ok(())
    })?;
    // The backward pass runs two matmuls for each of the forward's.
    put(&mut out, "train_step_b16", t, 3.0 * fwd_flops);
    if has_ttt {
        let human = randn(&[b, lv, c.token_dim()], &mut r, &dev)?;
        let cfg = MetaConfig { steps: 1, eta: 0.1, lambda: 0.04, vg: VgGrad::FirstOrder, human_clips: 0, teacher_weight: 0.0 };
        let t = time(o.reps, &mut || {
            meta_loss(&m.wam, &human, &fb, &cfg, None, &mut r)?.outer.backward()?;
            Ok(())
        })?;
        put(&mut out, "meta_step_first_order_b16", t, 0.0);
        // The step this model's own meta-training ran (the inner loop its checkpoint records:
        // clips a demo, the inner objective, the variant teacher with vectors of the right
        // shape), what `wam meta-train` with its recipe spends a step on.
        if let Some(cfg) = m.inner.filter(|c| c.vg != VgGrad::Exact) {
            let n = cfg.human_clips.max(1);
            let human = randn(&[b, n * lv, c.token_dim()], &mut r, &dev)?;
            let rows = variant_goal_count();
            let vectors: Vec<Tensor> = m.wam.ttt_blocks().iter().map(|_| randn(&[rows, c.dim], &mut r, &dev)).collect::<Result<_, _>>()?;
            let teacher_goal = Tensor::new((0..b).map(|i| (i % rows) as u32).collect::<Vec<_>>().as_slice(), &dev)?;
            let teacher = (cfg.teacher_weight > 0.0).then(|| VariantTeacher { vectors: &vectors, goal: &teacher_goal });
            let t = time(o.reps, &mut || {
                meta_loss(&m.wam, &human, &fb, &cfg, teacher.as_ref(), &mut r)?.with_teacher(cfg.teacher_weight)?.backward()?;
                Ok(())
            })?;
            put(&mut out, "meta_step_recipe_b16", t, 0.0);
            out.insert("meta_step_recipe".into(), json!(cfg));
        }
        if second_order_enabled() {
            meta_exact(&mut out)?;
        } else {
            // The exact path needs CANDLE_GRAD_DO_NOT_DETACH=1 from process start: a child.
            let exe = std::env::current_exe()?;
            let mut cmd = std::process::Command::new(exe);
            cmd.args(["bench", "model", "--json", "--only-exact", "--batch", &b.to_string(), "--reps", &o.reps.to_string()]);
            if let Some(p) = &o.model {
                cmd.arg("--model").arg(p);
            }
            let child = cmd.env("CANDLE_GRAD_DO_NOT_DETACH", "1").output()?;
            if !child.status.success() {
                anyhow::bail!("the exact meta-step bench failed: {}", String::from_utf8_lossy(&child.stderr));
            }
            let v: Value = serde_json::from_slice(&child.stdout)?;
            if let Some(x) = v.get("meta_step_exact_b16_ms") {
                out.insert("meta_step_exact_b16_ms".into(), x.clone());
            }
        }
    }
    // Test time: the frozen model, as the workstation loads it.
    let frozen = m.frozen()?;
    let w = &frozen.wam;
    let ae = match TrainedAe::load(&o.ae, &dev) {
        Ok(a) => Some(a.frozen(&dev)?),
        Err(_) => {
            out.insert("ae".into(), json!(format!("{} not found: a fresh autoencoder stands in, and the demo is noise", o.ae.display())));
            None
        }
    };
    // A real human demo when the autoencoder is there: the built-in avatar's deliver-drink /
    // left in the new setting, scene and motion seed 7 (about 10 s), the video the Demos
    // screen's `h` makes for those choices; written into a memory by the test-time pipeline
    // with the model's own inner loop and clip count, exactly as the workstation and `wam eval`
    // do. The inner loop alone (`adapt_10s`) is timed on 16 clips, issue 12's fixed figure.
    let acfg = frozen.adapt_config();
    let own_clips = frozen.clips_per_video();
    let mut mem = w.init_fast(1)?;
    let (vids, g) = match &ae {
        Some(ae) if ae.ae.cfg.resolution == DEFAULT_RESOLUTION as usize && c.latent_channels == ae.ae.cfg.channels => {
            let spec = SceneSpec { task: Task::DeliverDrink, setting: Setting::New, embodiment: Embodiment::Human, seed: 7, resolution: DEFAULT_RESOLUTION };
            let ep = human_episode(spec, 0, 7, RecordOptions::default()).map_err(|e| anyhow::anyhow!("{e}"))?;
            let frames: Vec<_> = ep.steps.into_iter().filter_map(|s| s.image).collect();
            let pol = Policy { wam: w, ae, fast: None, context: None, stride: c.frame_stride, ode_steps: 8, goal: 0, samples: 1, combine: Combine::Mean, temperature: 1.0, guidance: 1.0 };
            let videos = [frames];
            if has_ttt {
                let t = time(o.reps, &mut || {
                    let a = memory_from_videos(&pol, &videos, Task::DeliverDrink, &acfg, own_clips, None, &mut |_| {}, &AtomicBool::new(false))?.context("adaptation stopped")?;
                    mem = a.fast;
                    Ok(())
                })?;
                put(&mut out, "demo_to_memory", t, 0.0);
                out.insert("demo_to_memory_clips".into(), json!(own_clips));
                out.insert("memory_digest".into(), json!(weights_digest(&mem)?));
            }
            let clips = videos_to_clips(&pol, &videos, DEMO_CLIPS, &mut |_| {}, &AtomicBool::new(false))?.context("encoding stopped")?;
            let g = Tensor::new(vec![goal_of(Task::DeliverDrink.name()); clips.dim(0)?].as_slice(), &dev)?;
            (clips, g)
        }
        _ => {
            let clips = DEMO_CLIPS;
            (randn(&[clips, lv, c.token_dim()], &mut r, &dev)?, Tensor::new(vec![2u32; clips].as_slice(), &dev)?)
        }
    };
    let clips = vids.dim(0)?;
    if has_ttt {
        // The inner loop alone on the encoded clips (what the issue-12 target measures), with
        // the paper's objective L_vg + λ L_KVM whatever the model's own, so that the figure
        // stays the same work across models and builds.
        let paper_objective = AdaptConfig { vg_weight: 1.0, ..acfg };
        let t = time(o.reps, &mut || {
            mem = adapt(w, &vids, &g, &paper_objective, None, &mut |_| {}, &AtomicBool::new(false))?.0;
            Ok(())
        })?;
        // KV pass (to the last TTT block) + L_vg at W₀ (forward, backward) + L_vg at W₁.
        let vg = forward_flops(&c, clips, lv, lf, 0, true);
        put(&mut out, "adapt_10s", t, 4.0 * vg);
        out.insert("adapt_clips".into(), json!(clips));
        out.insert("adapt_config".into(), json!(paper_objective));
        let s = memory_stats(w, &vids, &g, &mem)?;
        out.insert("memory_change".into(), json!(s.change));
        out.insert("memory_residual_share".into(), json!(s.residual_share));
    }
    let ae = match ae {
        Some(a) => a,
        None => TrainedAe::new(AeConfig::cpu_small(), &dev, 0)?.frozen(&dev)?,
    };
    let policy = Policy {
        wam: w,
        ae: &ae,
        fast: has_ttt.then(|| mem.clone()),
        context: None,
        stride: c.frame_stride,
        ode_steps: 8,
        goal: 0,
        samples: 1,
        combine: Combine::Mean,
        temperature: 1.0,
        guidance: 1.0,
    };
    let frame = randn(&[c.latent_grid, c.latent_grid, c.latent_channels], &mut r, &dev)?;
    let history = vec![frame; 8];
    let st: Vec<f32> = vec![0.0; c.state_dim];
    let t = time(o.reps, &mut || {
        policy.act(&history, std::slice::from_ref(&st), 0.75, &mut r)?;
        Ok(())
    })?;
    put(&mut out, "policy_step", t, 8.0 * forward_flops(&c, 1, lv, lf, la, has_ttt));
    out.insert("policy_hz_executing_4".into(), json!(4.0 / t));
    let ctx = video.narrow(0, 0, 1)?.narrow(1, 0, c.context_frames * c.tokens_per_frame())?;
    let st1 = state.narrow(0, 0, 1)?;
    let g1 = Tensor::new(&[0u32], &dev)?;
    let t = time(o.reps, &mut || {
        sample(w, &ctx, None, Some(&st1), &g1, Mode::Policy, policy.fast.as_deref(), None, 8, 1.0, &mut r)?;
        Ok(())
    })?;
    put(&mut out, "policy_sample_only", t, 8.0 * forward_flops(&c, 1, lv, lf, la, has_ttt));
    // The Preview screen: 16 frames = the first + 2 chunks of 2 imagined frames 4 steps apart.
    let chunks = 15usize.div_ceil(c.future_frames * policy.stride);
    let spec = SceneSpec { task: Task::DeliverDrink, setting: Setting::New, embodiment: Embodiment::Robot, seed: 7, resolution: DEFAULT_RESOLUTION };
    let t = time(o.reps, &mut || {
        imagine(&policy, spec, chunks, 0, &mut |_, _| {}, &AtomicBool::new(false))?;
        Ok(())
    })?;
    put(&mut out, "preview_16", t, 0.0);
    // Cost as demonstrations accumulate (the paper's argument): a TTT memory stays the same
    // size and only adaptation grows; an in-context model's context, and every policy step,
    // grows with the videos.
    let mut curve = Vec::new();
    for n in [1usize, 2, 4, 8] {
        if c.icl_clips > 0 {
            let human = randn(&[1, n * c.icl_clips * lv, c.token_dim()], &mut r, &dev)?;
            let p = time(o.reps, &mut || {
                sample(w, &ctx, Some(&human), Some(&st1), &g1, Mode::Policy, None, None, 8, 1.0, &mut r)?;
                Ok(())
            })?;
            curve.push(json!({"demos": n, "memory_kib": c.context_bytes(n * c.icl_clips * lv) as f64 / 1024.0, "policy_step_ms": p * 1e3}));
        } else if has_ttt {
            let vids = randn(&[16 * n, lv, c.token_dim()], &mut r, &dev)?;
            let g = Tensor::new(vec![0u32; 16 * n].as_slice(), &dev)?;
            let mut m = Vec::new();
            let a = time(o.reps, &mut || {
                m = adapt(w, &vids, &g, &acfg, None, &mut |_| {}, &AtomicBool::new(false))?.0;
                Ok(())
            })?;
            let p = time(o.reps, &mut || {
                sample(w, &ctx, None, Some(&st1), &g1, Mode::Policy, Some(&m), None, 8, 1.0, &mut r)?;
                Ok(())
            })?;
            curve.push(json!({"demos": n, "adapt_ms": a * 1e3, "memory_kib": m.iter().map(|f| f.bytes()).sum::<usize>() as f64 / 1024.0, "policy_step_ms": p * 1e3}));
        }
    }
    out.insert("demos_curve".into(), json!(curve));
    let params: usize = frozen.varmap.all_vars().iter().map(|v| v.elem_count()).sum();
    out.insert("parameters".into(), json!(params));
    out.insert("batch".into(), json!(b));
    Ok(Value::Object(out))
}

fn print_table(r: &Value) {
    let f = |k: &str| r.get(k).and_then(|v| v.as_f64());
    let row = |name: &str, k: &str| {
        if let Some(ms) = f(&format!("{k}_ms")) {
            match f(&format!("{k}_gflops")) {
                Some(g) => println!("  {name:<44} {ms:>9.1} ms  {:>6.2} GFLOP  {g:>5.1} GFLOP/s", f(&format!("{k}_gflop")).unwrap_or(0.0)),
                None => println!("  {name:<44} {ms:>9.1} ms"),
            }
        }
    };
    println!("model: {} parameters, batch {}", r["parameters"], r["batch"]);
    row("forward, batch 16", "forward_b16");
    row("training step (forward + backward), batch 16", "train_step_b16");
    row("meta-training step, first order, batch 16", "meta_step_first_order_b16");
    row("meta-training step, exact, batch 16", "meta_step_exact_b16");
    row("meta-training step, the model's own recipe, batch 16", "meta_step_recipe_b16");
    row("adaptation, 10 s video (16 clips), N = 1", "adapt_10s");
    if let Some(n) = f("demo_to_memory_clips") {
        row(&format!("demo to memory (encode + inner loop, {n} clips)"), "demo_to_memory");
    }
    row("policy step (8 Euler steps + decode)", "policy_step");
    row("  of which sampling", "policy_sample_only");
    row("preview, 16 frames (sim, encode, decode)", "preview_16");
    if let Some(curve) = r.get("demos_curve").and_then(|v| v.as_array()).filter(|c| !c.is_empty()) {
        println!("  demos | adaptation ms | memory KiB | policy step ms   (10 s videos: 16 clips each adapted on, or an icl model's clips in context)");
        for p in curve {
            let g = |k: &str| p.get(k).and_then(|v| v.as_f64()).map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
            println!("  {:>5} | {:>13} | {:>10} | {:>14}", g("demos").trim_end_matches(".0"), g("adapt_ms"), g("memory_kib"), g("policy_step_ms"));
        }
    }
    if let Some(hz) = f("policy_hz_executing_4") {
        println!("  control rate executing 4 actions a chunk: {hz:.0} Hz");
    }
    if let (Some(ch), Some(sh)) = (r.get("memory_change"), r.get("memory_residual_share")) {
        println!("  memory after adaptation on the demo: ‖W_N − W_init‖ / ‖W_init‖ {ch}, TTT residual / block output {sh} (per TTT block)");
    }
    if let Some(a) = r.get("ae").and_then(|v| v.as_str()) {
        println!("  note: {a}");
    }
    println!("  (CPU f32 peak here ≈ 128 GFLOP/s: 2 cores × AVX2 FMA)");
}

/// The figures of another build's bench: `--json` if it has it, else its older text table.
fn other_figures(exe: &Path, o: &ModelBench) -> Result<Value> {
    let mut args: Vec<String> = vec!["bench".into(), "model".into(), "--batch".into(), o.batch.to_string(), "--reps".into(), o.reps.to_string(), "--ae".into(), o.ae.display().to_string()];
    if let Some(p) = &o.model {
        args.push("--model".into());
        args.push(p.display().to_string());
    }
    let mut with_json = args.clone();
    with_json.push("--json".into());
    // The other build runs in the environment the user gave, not with what this build set.
    let command = || {
        let mut c = std::process::Command::new(exe);
        for var in wam_core::model::candle_env_set_here() {
            c.env_remove(var);
        }
        c
    };
    let out = command().args(&with_json).output().with_context(|| format!("running {}", exe.display()))?;
    if out.status.success() {
        if let Ok(v) = serde_json::from_slice::<Value>(&out.stdout) {
            return Ok(v);
        }
    }
    let out = command().args(&args).output().with_context(|| format!("running {}", exe.display()))?;
    if !out.status.success() {
        anyhow::bail!("{} bench model failed: {}", exe.display(), String::from_utf8_lossy(&out.stderr));
    }
    // The table of builds before --json: "  <label>: <ms> ms".
    let text = String::from_utf8_lossy(&out.stdout);
    let mut m = Map::new();
    for (label, key) in
        [("forward, batch", "forward_b16_ms"), ("forward + backward, batch", "train_step_b16_ms"), ("adaptation, 10 s video", "adapt_10s_ms"), ("policy step (8 Euler steps)", "policy_sample_only_ms")]
    {
        if let Some(line) = text.lines().find(|l| l.trim_start().starts_with(label)) {
            if let Some(ms) = line.split(':').nth(1).and_then(|s| s.split_whitespace().next()).and_then(|s| s.parse::<f64>().ok()) {
                m.insert(key.into(), json!(ms));
            }
        }
    }
    Ok(Value::Object(m))
}

fn compare(o: &ModelBench, other: &Path) -> Result<()> {
    // Alternate the two builds and keep each one's best figure, so drift in the machine's load
    // hits both alike.
    let me = std::env::current_exe()?;
    let mut ours: Vec<Value> = Vec::new();
    let mut theirs: Vec<Value> = Vec::new();
    for round in 0..o.rounds {
        eprintln!("compare: round {} of {} …", round + 1, o.rounds);
        ours.push(other_figures(&me, o)?);
        theirs.push(other_figures(other, o)?);
    }
    let best = |vs: &[Value], k: &str| vs.iter().filter_map(|v| v.get(k).and_then(|x| x.as_f64())).fold(None, |a: Option<f64>, x| Some(a.map_or(x, |a| a.min(x))));
    let keys = [
        "policy_step_ms",
        "policy_sample_only_ms",
        "adapt_10s_ms",
        "preview_16_ms",
        "forward_b16_ms",
        "train_step_b16_ms",
        "meta_step_first_order_b16_ms",
        "meta_step_exact_b16_ms",
        "meta_step_recipe_b16_ms",
    ];
    let mut table = Map::new();
    // With --json, stdout holds the JSON alone (the table goes to stderr), so it parses.
    let mut text = format!("{:<32} {:>12} {:>12} {:>8}\n", format!("figure (best of {}, ms)", o.rounds), "this build", "other", "speed-up");
    for k in keys {
        let (a, b) = (best(&ours, k), best(&theirs, k));
        let fmt = |x: Option<f64>| x.map(|v| format!("{v:.1}")).unwrap_or_else(|| "-".into());
        let ratio = match (a, b) {
            (Some(a), Some(b)) if a > 0.0 => Some(b / a),
            _ => None,
        };
        text += &format!("{k:<32} {:>12} {:>12} {:>8}\n", fmt(a), fmt(b), ratio.map(|r| format!("{r:.2}×")).unwrap_or_else(|| "-".into()));
        table.insert(k.into(), json!({"this": a, "other": b, "speedup": ratio}));
    }
    if let Some(g) = best(&ours, "train_step_b16_gflops") {
        text += &format!("training step: {g:.1} GFLOP/s = {:.0} % of the 2-core AVX2 f32 peak (≈ 128 GFLOP/s)\n", g / 128.0 * 100.0);
        table.insert("train_step_b16_gflops".into(), json!(g));
    }
    if o.json {
        eprint!("{text}");
        println!("{}", serde_json::to_string_pretty(&Value::Object(table))?);
    } else {
        print!("{text}");
    }
    Ok(())
}
