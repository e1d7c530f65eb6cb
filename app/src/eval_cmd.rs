//! `wam eval`: the paper's experiments in simulation — trials in parallel, resumable, and a
//! report (JSON of every trial, markdown tables with 95 % bootstrap intervals, a bar chart).

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::{BTreeMap, HashSet};
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use wam_core::eval::{bar_chart, load_method, mean_ci, run_trial, EvalConfig, Loaded, Method, MethodRecord, RunRecord, TrialKey, TrialResult};
use wam_core::model::policy::Combine;
use wam_core::sim::{Setting, Task};
use wam_core::workstation::asset_path;

/// Evaluate methods on the simulated benchmark: progress, steering accuracy, a report.
///
/// Each trial is a new scene seed and a shown variant (identical across methods), human videos
/// of that variant in the deployment setting, adaptation (for the methods that adapt), a
/// closed-loop rollout scored by the rubric, and the variant actually performed. Trials are
/// appended to OUT/trials.jsonl as they finish, so an interrupted run resumes.
///
/// Example: `wam eval --methods all --tasks all --settings orig,new --trials 25 --out out/eval`
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Methods (comma-separated) or `all`.
    #[arg(long, default_value = "all")]
    methods: String,
    /// Tasks (comma-separated) or `all`.
    #[arg(long, default_value = "all")]
    tasks: String,
    /// Settings (comma-separated).
    #[arg(long, default_value = "orig,new")]
    settings: String,
    /// Trials per (method, task, setting).
    #[arg(long, default_value_t = 25)]
    trials: usize,
    /// First scene seed of the test range (tune on another range).
    #[arg(long, default_value_t = 100_000)]
    seed: u64,
    /// Human videos per trial; a list (e.g. 1,2,4,8) runs every count and adds the
    /// demo-count scaling table (demo d is the same video at every count).
    #[arg(long, default_value = "1")]
    demos: String,
    /// Control steps per rollout (default: each task's horizon, about twice the expert's:
    /// 400 for swap-place, 200 for the others).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Actions of each sampled chunk (of 8) executed before the policy samples again.
    #[arg(long, default_value_t = 4)]
    execute: usize,
    /// Action chunks sampled per policy call (one batched pass), made one by --combine.
    #[arg(long, default_value_t = 1)]
    samples: usize,
    /// How the --samples draws become the chunk executed: `mean` (their average) or `medoid`
    /// (the draw nearest their average: one real draw, its timing its own).
    #[arg(long, default_value = "mean")]
    combine: Combine,
    /// Euler steps of the sampler per policy call.
    #[arg(long, default_value_t = 8)]
    ode_steps: usize,
    /// Scale of the sampler's starting noise (1: a draw from the learned distribution; 0: the
    /// flow from the noise's centre, one deterministic chunk per call).
    #[arg(long, default_value_t = 1.0)]
    temperature: f64,
    /// Memory guidance weight w: every Euler step also runs the model with the unwritten
    /// memory W_init and follows v_init + w·(v_memory − v_init), so w > 1 pushes the actions
    /// further the way the human video's memory pushes them (classifier-free guidance with the
    /// memory as the condition; twice the model passes). 1: the paper's sampler. Methods
    /// without a memory ignore it.
    #[arg(long, default_value_t = 1.0)]
    guidance: f64,
    /// Inner TTT steps N.
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Inner step size η (default: each model's meta-training η, else the paper's 0.01).
    #[arg(long)]
    eta: Option<f64>,
    /// KVM weight λ of the memory methods that use it (default: each model's meta-training λ,
    /// else the paper's 0.04).
    #[arg(long)]
    lambda: Option<f64>,
    /// Clips each human video writes into a memory, evenly spread over it (the memory methods
    /// only; default: as many as the model's meta-training wrote from each paired video, 4 for
    /// the shipped wam, else 16, what a 10 s video holds).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    clips: Option<u64>,
    /// Weight of L_vg in the test-time inner objective w L_vg + λ L_KVM (default 1, the
    /// paper's; 0: the KVM write alone, as `meta-train --vg off` writes).
    #[arg(long)]
    vg_weight: Option<f64>,
    /// Folder with the checkpoints (wam.safetensors, wam-pretrain.safetensors, ae.safetensors, …).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Parallel trials.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Also run each trial's memory-swap partner: the same scene shown the next variant, so
    /// every pair tells whether the performed variant follows the human video.
    #[arg(long)]
    swap: bool,
    /// A diagnostic, not the benchmark: the scripted expert of the shown variant acts for the
    /// first this many control steps before the policy takes over. A rollout that does the task
    /// from there but not from the start fails by compounding error before that step; one that
    /// still performs the wrong variant fails at the decision itself.
    #[arg(long)]
    expert_prefix: Option<usize>,
    /// A reduced run fit for CI: every task, `new` only, 1 trial, 12-step rollouts.
    #[arg(long)]
    quick: bool,
    /// Output folder.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
}

fn list<T>(s: &str, all: &[T]) -> Result<Vec<T>>
where
    T: Clone + std::str::FromStr,
    T::Err: std::fmt::Display,
{
    if s == "all" {
        return Ok(all.to_vec());
    }
    s.split(',').map(|x| x.trim().parse::<T>().map_err(|e| anyhow::anyhow!("{e}"))).collect()
}

/// The sampler's noise scale, as `eval` and `open-loop` take it: 0 (deterministic) to 2.
pub fn check_temperature(t: f64) -> Result<()> {
    if !(t.is_finite() && (0.0..=2.0).contains(&t)) {
        anyhow::bail!("--temperature wants a noise scale between 0 and 2, got {t}");
    }
    Ok(())
}

/// The memory guidance weight, as `eval` and `rollout` take it: 0 to 10.
pub fn check_guidance(w: f64) -> Result<()> {
    if !(w.is_finite() && (0.0..=10.0).contains(&w)) {
        anyhow::bail!("--guidance wants a weight between 0 and 10 (1: no guidance), got {w}");
    }
    Ok(())
}

pub fn eval(mut a: EvalArgs) -> Result<()> {
    if a.quick {
        a.settings = "new".into();
        a.trials = 1;
        a.max_steps = Some(12);
    }
    let methods: Vec<Method> = list(&a.methods, &Method::ALL)?;
    let tasks: Vec<Task> = list(&a.tasks, &Task::ALL)?;
    let settings: Vec<Setting> = a.settings.split(',').map(|s| s.trim().parse::<Setting>()).collect::<Result<_, _>>()?;
    let dir = a.models.clone().unwrap_or_else(|| asset_path("wam.safetensors").parent().map(PathBuf::from).unwrap_or_default());
    let demos: Vec<usize> = a
        .demos
        .split(',')
        .map(|d| d.trim().parse::<usize>().ok().filter(|n| *n > 0).ok_or_else(|| anyhow::anyhow!("--demos wants counts ≥ 1 separated by commas, got {:?}", a.demos)))
        .collect::<Result<_>>()?;
    check_temperature(a.temperature)?;
    check_guidance(a.guidance)?;
    if a.execute == 0 || a.execute > 8 || a.samples == 0 || a.ode_steps == 0 {
        anyhow::bail!("--execute wants 1 to 8 actions of each chunk, --samples and --ode-steps at least 1 (got {}, {} and {})", a.execute, a.samples, a.ode_steps);
    }
    let cfg = EvalConfig {
        seed: a.seed,
        max_steps: a.max_steps,
        execute: a.execute,
        ode_steps: a.ode_steps,
        samples: a.samples,
        combine: a.combine,
        temperature: a.temperature,
        guidance: a.guidance,
        steps: a.steps,
        eta: a.eta,
        lambda: a.lambda,
        clips: a.clips.map(|c| c as usize),
        vg_weight: a.vg_weight,
        expert_prefix: a.expert_prefix,
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    // Which methods can run here; the others are reported as missing, with why.
    let mut loaded: Vec<(Method, Arc<Loaded>, String)> = Vec::new();
    let mut missing: Vec<(Method, String)> = Vec::new();
    for m in &methods {
        match load_method(&dir, *m) {
            Ok(l) => {
                let fp = l.wam.fingerprint.clone().unwrap_or_default();
                loaded.push((*m, Arc::new(l), fp));
            }
            Err(why) => missing.push((*m, why.to_string())),
        }
    }
    if loaded.is_empty() {
        bail!("none of the methods can run: {}", missing.iter().map(|(_, w)| w.as_str()).collect::<Vec<_>>().join("; "));
    }

    // Resume: every trial already in trials.jsonl is kept when it was run with the same
    // settings, checkpoints and memory inner loops (config.json records them).
    let jsonl = a.out.join("trials.jsonl");
    let cfg_path = a.out.join("config.json");
    let mut record = RunRecord { config: cfg.clone(), methods: loaded.iter().map(|(m, l, _)| (*m, MethodRecord::of(*m, &l.wam, &cfg))).collect() };
    let mut done: Vec<TrialResult> = Vec::new();
    if jsonl.exists() {
        let old: Option<RunRecord> = std::fs::read_to_string(&cfg_path).ok().and_then(|c| serde_json::from_str(&c).ok());
        let Some(old) = old else {
            bail!("{} holds trials without a readable config.json (or from before runs recorded their checkpoints); choose another --out or remove it", a.out.display());
        };
        record = old.resume_with(&record).map_err(|why| anyhow::anyhow!("{} holds trials that cannot be resumed by this run: {why}; choose another --out or remove it", a.out.display()))?;
        for (i, line) in std::fs::read_to_string(&jsonl)?.lines().enumerate() {
            // A line cut by a kill is dropped (and rerun), never misread.
            match serde_json::from_str::<TrialResult>(line) {
                Ok(t) => done.push(t),
                Err(_) => eprintln!("ignoring line {} of {} (incomplete)", i + 1, jsonl.display()),
            }
        }
    }
    std::fs::write(&cfg_path, serde_json::to_string_pretty(&record)?)?;
    let have: HashSet<TrialKey> = done.iter().map(|t| t.key).collect();
    let mut todo = Vec::new();
    for (m, _, _) in &loaded {
        for t in &tasks {
            for s in &settings {
                for n in &demos {
                    for i in 0..a.trials {
                        for swap in [false, true].into_iter().take(1 + a.swap as usize) {
                            let key = TrialKey { method: *m, task: *t, setting: *s, index: i, demos: *n, swap };
                            if !have.contains(&key) {
                                todo.push(key);
                            }
                        }
                    }
                }
            }
        }
    }
    println!("{} trials to run ({} already done), {} workers; methods: {}", todo.len(), done.len(), a.workers, loaded.iter().map(|l| l.0.name()).collect::<Vec<_>>().join(", "));
    for (m, why) in &missing {
        println!("  skipping {}: {why}", m.name());
    }
    let t0 = Instant::now();
    let bar = ProgressBar::new(todo.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} trials  {elapsed} elapsed, ETA {eta}  {msg}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    let queue = Mutex::new(todo);
    let file = Mutex::new(std::fs::OpenOptions::new().create(true).append(true).open(&jsonl)?);
    let results = Mutex::new(done);
    let failures = Mutex::new(Vec::<String>::new());
    std::thread::scope(|s| {
        for _ in 0..a.workers.max(1) {
            s.spawn(|| {
                wam_core::model::on_compute_pool(|| {
                    while let Some(key) = queue.lock().ok().and_then(|mut q| q.pop()) {
                        let model = &loaded.iter().find(|l| l.0 == key.method).expect("loaded").1;
                        match run_trial(model, &cfg, key) {
                            Ok(r) => {
                                if let Ok(mut f) = file.lock() {
                                    let _ = writeln!(f, "{}", serde_json::to_string(&r).unwrap_or_default());
                                    let _ = f.flush();
                                }
                                bar.set_message(format!("{} {} {}: {:.2}", key.method.name(), key.task, key.setting, r.progress));
                                if let Ok(mut v) = results.lock() {
                                    v.push(r);
                                }
                            }
                            Err(e) => {
                                if let Ok(mut v) = failures.lock() {
                                    v.push(format!("{key:?}: {e}"));
                                }
                            }
                        }
                        bar.inc(1);
                    }
                })
            });
        }
    });
    bar.finish();
    let failures = failures.into_inner().unwrap_or_default();
    for f in &failures {
        eprintln!("trial failed: {f}");
    }
    let results = results.into_inner().unwrap_or_default();
    let fps: Vec<(String, String)> = loaded.iter().map(|(m, _, fp)| (m.name().to_string(), format!("{} ({fp})", m.recipe().0))).collect();
    report(&a, &cfg, &results, &missing, &fps, &tasks, &settings, &demos, t0.elapsed().as_secs_f64())?;
    if !failures.is_empty() {
        bail!("{} trials failed (see above); rerun the same command to retry them", failures.len());
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn report(a: &EvalArgs, cfg: &EvalConfig, all: &[TrialResult], missing: &[(Method, String)], fps: &[(String, String)], tasks: &[Task], settings: &[Setting], demos: &[usize], wall: f64) -> Result<()> {
    // The main tables are over the first demo count; the scaling table over all of them.
    let results: Vec<TrialResult> = all.iter().filter(|r| r.key.demos == demos[0] && !r.key.swap).cloned().collect();
    let results = &results[..];
    let methods: Vec<Method> = {
        let mut m: Vec<Method> = results.iter().map(|r| r.key.method).collect();
        m.sort();
        m.dedup();
        m
    };
    let sel = |m: Method, t: Option<Task>, s: Setting| -> Vec<&TrialResult> { results.iter().filter(|r| r.key.method == m && r.key.setting == s && t.is_none_or(|t| r.key.task == t)).collect() };
    let pct = |v: f64| if v.is_finite() { format!("{:.1}", 100.0 * v) } else { "-".into() };
    let mut md = String::new();
    md += "# Evaluation report\n\n";
    md += &format!(
        "Command: `wam eval --methods {} --tasks {} --settings {} --trials {} --seed {} --demos {} --steps {}{}{}{}{}{}{}{}{}{}{}{}{}{}`  \n",
        a.methods,
        a.tasks,
        a.settings,
        a.trials,
        a.seed,
        a.demos,
        a.steps,
        a.max_steps.map(|m| format!(" --max-steps {m}")).unwrap_or_default(),
        a.eta.map(|e| format!(" --eta {e}")).unwrap_or_default(),
        a.lambda.map(|l| format!(" --lambda {l}")).unwrap_or_default(),
        a.clips.map(|c| format!(" --clips {c}")).unwrap_or_default(),
        a.vg_weight.map(|w| format!(" --vg-weight {w}")).unwrap_or_default(),
        if a.swap { " --swap" } else { "" },
        a.expert_prefix.map(|n| format!(" --expert-prefix {n}")).unwrap_or_default(),
        if a.samples != 1 { format!(" --samples {}", a.samples) } else { String::new() },
        if a.combine != Combine::Mean { format!(" --combine {}", a.combine.name()) } else { String::new() },
        if a.ode_steps != 8 { format!(" --ode-steps {}", a.ode_steps) } else { String::new() },
        if a.temperature != 1.0 { format!(" --temperature {}", a.temperature) } else { String::new() },
        if a.guidance != 1.0 { format!(" --guidance {}", a.guidance) } else { String::new() },
        if a.quick { " --quick" } else { "" }
    );
    if let Some(n) = a.expert_prefix {
        md += &format!("**A diagnostic run, not the benchmark:** the scripted expert of the shown variant acted for the first {n} control steps of every rollout.\n\n");
    }
    md += &format!(
        "{} trials ({} with {} human video(s) per trial in the tables below), wall time of this invocation {:.0} s on this machine ({} workers). Scene seeds {}…{}.\n\n",
        all.len(),
        results.len(),
        demos[0],
        wall,
        a.workers,
        cfg.seed,
        cfg.seed + a.trials as u64 - 1
    );
    md += "Checkpoints: ";
    md += &fps.iter().map(|(m, f)| format!("{m} = {f}")).collect::<Vec<_>>().join("; ");
    md += "\n\n";
    for (m, why) in missing {
        md += &format!("- **{}** not run: {why}\n", m.name());
    }
    md += "\n## Progress (%) per task, mean over trials (paper Table 1 layout)\n\n| task |";
    for m in &methods {
        for s in settings {
            md += &format!(" {} {} |", m.name(), s);
        }
    }
    md += "\n|---|";
    md += &"---|".repeat(methods.len() * settings.len());
    md += "\n";
    for t in tasks {
        md += &format!("| {t} |");
        for m in &methods {
            for s in settings {
                let v: Vec<f64> = sel(*m, Some(*t), *s).iter().map(|r| r.progress).collect();
                md += &format!(" {} |", pct(mean_ci(&v, 1).0));
            }
        }
        md += "\n";
    }
    md += "| **average** [95 % CI] |";
    let mut chart = Vec::new();
    for m in &methods {
        let mut bars = Vec::new();
        for s in settings {
            let v: Vec<f64> = sel(*m, None, *s).iter().map(|r| r.progress).collect();
            let (mu, lo, hi) = mean_ci(&v, 2);
            md += &format!(" **{}** [{}, {}] |", pct(mu), pct(lo), pct(hi));
            bars.push(mu);
        }
        chart.push((m.name().to_string(), bars));
    }
    md += "\n\n## Steering accuracy: rollouts that performed the shown variant\n\n| method | setting | accuracy [95 % CI] | chance | trials |\n|---|---|---|---|---|\n";
    for m in &methods {
        for s in settings {
            let rs = sel(*m, None, *s);
            let v: Vec<f64> = rs.iter().map(|r| if r.steered() { 1.0 } else { 0.0 }).collect();
            let chance = rs.iter().map(|r| 1.0 / r.key.task.variants().len() as f64).sum::<f64>() / rs.len().max(1) as f64;
            let (mu, lo, hi) = mean_ci(&v, 3);
            md += &format!("| {} | {s} | {} [{}, {}] | {} | {} |\n", m.name(), pct(mu), pct(lo), pct(hi), pct(chance), rs.len());
        }
    }
    md += "\n## Protocol ablation (paper Table 2), average progress %\n\n| method |";
    for s in settings {
        md += &format!(" {s} |");
    }
    md += "\n|---|";
    md += &"---|".repeat(settings.len());
    md += "\n";
    for m in [Method::WamTtt, Method::Lora, Method::NoMeta, Method::NoKvm, Method::NoTtt] {
        md += &format!("| {} |", m.name());
        for s in settings {
            let v: Vec<f64> = sel(m, None, *s).iter().map(|r| r.progress).collect();
            md += &format!(" {} |", if v.is_empty() { "not run".into() } else { pct(mean_ci(&v, 4).0) });
        }
        md += "\n";
    }
    md += "\n## Cost of adaptation\n\n| method | human video + adaptation s (mean) | memory bytes | rollout s (mean) |\n|---|---|---|---|\n";
    for m in &methods {
        let rs: Vec<&TrialResult> = results.iter().filter(|r| r.key.method == *m).collect();
        let n = rs.len().max(1) as f64;
        md += &format!(
            "| {} | {:.2} | {} | {:.2} |\n",
            m.name(),
            rs.iter().map(|r| r.adapt_s).sum::<f64>() / n,
            rs.first().map(|r| r.memory_bytes).unwrap_or(0),
            rs.iter().map(|r| r.rollout_s).sum::<f64>() / n
        );
    }
    // The paper's main target, checked as stated.
    if let Some(new) = settings.iter().find(|s| **s == Setting::New) {
        let avg = |m: Method| {
            let v: Vec<f64> = sel(m, None, *new).iter().map(|r| r.progress).collect();
            mean_ci(&v, 5)
        };
        let (w, wl, _) = avg(Method::WamTtt);
        let (n, _, nh) = avg(Method::NoTtt);
        if w.is_finite() && n.is_finite() {
            let met = 100.0 * (w - n) >= 13.7 && wl > nh;
            md += &format!("\n## Target\n\nwam-ttt − no-ttt on `new`: {:+.1} points (paper: ≥ +13.7 with non-overlapping intervals): **{}**.\n", 100.0 * (w - n), if met { "met" } else { "not met" });
        }
    }
    if a.swap {
        md += &swap_table(all, &methods, settings, demos[0]);
    }
    if demos.len() > 1 {
        md += "\n## Demo-count scaling\n\nThe same trials with more human videos of the shown variant (all settings run). Cost: human video recording + adaptation (or encoding, for icl) time, what the method keeps (fast weights, or the context's keys and values at every block), and the rollout's wall time (the task horizon, dominated by the policy calls).\n\n| method | videos | progress % [95 % CI] | steering % | trials | video + adaptation s | memory KiB | rollout s |\n|---|---|---|---|---|---|---|---|\n";
        let mut ms: Vec<Method> = all.iter().map(|r| r.key.method).collect();
        ms.sort();
        ms.dedup();
        for m in ms {
            for n in demos {
                let rs: Vec<&TrialResult> = all.iter().filter(|r| r.key.method == m && r.key.demos == *n).collect();
                if rs.is_empty() {
                    continue;
                }
                let k = rs.len() as f64;
                let (mu, lo, hi) = mean_ci(&rs.iter().map(|r| r.progress).collect::<Vec<_>>(), 6);
                let steer = rs.iter().filter(|r| r.steered()).count() as f64 / k;
                md += &format!(
                    "| {} | {n} | {} [{}, {}] | {} | {} | {:.2} | {:.0} | {:.2} |\n",
                    m.name(),
                    pct(mu),
                    pct(lo),
                    pct(hi),
                    pct(steer),
                    rs.len(),
                    rs.iter().map(|r| r.adapt_s).sum::<f64>() / k,
                    rs.iter().map(|r| r.memory_bytes).max().unwrap_or(0) as f64 / 1024.0,
                    rs.iter().map(|r| r.rollout_s).sum::<f64>() / k
                );
            }
        }
    }
    md += "\n![progress by method](chart.png)\n";
    std::fs::write(a.out.join("report.md"), &md)?;
    let by_key: BTreeMap<String, &TrialResult> =
        all.iter().map(|r| (format!("{}/{}/{}/d{}/{:04}{}", r.key.method.name(), r.key.task, r.key.setting, r.key.demos, r.key.index, if r.key.swap { "/swap" } else { "" }), r)).collect();
    std::fs::write(a.out.join("results.json"), serde_json::to_string_pretty(&serde_json::json!({ "config": cfg, "wall_s": wall, "trials": by_key }))?)?;
    let series: Vec<&str> = settings.iter().map(|s| s.name()).collect();
    let img = bar_chart("mean rubric progress by method", &chart, &series)?;
    wam_core::video::write_png(&a.out.join("chart.png"), &img)?;
    println!("wrote {}/report.md, results.json, trials.jsonl, chart.png", a.out.display());
    Ok(())
}

/// The memory-swap table: for each trial and its swap partner (same scene, the next variant
/// shown), how often the performed variant follows what was shown, and how often both do.
fn swap_table(all: &[TrialResult], methods: &[Method], settings: &[Setting], demos: usize) -> String {
    let pct = |v: f64| if v.is_finite() { format!("{:.1}", 100.0 * v) } else { "-".into() };
    let mut md = String::from("\n## Memory swap: the same scene shown two different variants\n\nEach pair is one scene (seed) with human videos of variant A, then of variant B (the next one). *Follows*: rollouts whose performed variant is the one shown; *both*: pairs where both rollouts follow; *differ*: pairs whose two rollouts performed different variants.\n\n| method | setting | follows % [95 % CI] | both % | differ % | pairs |\n|---|---|---|---|---|---|\n");
    for m in methods {
        for s in settings {
            let pairs: Vec<(&TrialResult, &TrialResult)> = all
                .iter()
                .filter(|r| r.key.method == *m && r.key.setting == *s && r.key.demos == demos && !r.key.swap)
                .filter_map(|a| all.iter().find(|b| b.key == TrialKey { swap: true, ..a.key }).map(|b| (a, b)))
                .collect();
            if pairs.is_empty() {
                continue;
            }
            let follows: Vec<f64> = pairs.iter().flat_map(|(a, b)| [a.steered() as u8 as f64, b.steered() as u8 as f64]).collect();
            let (mu, lo, hi) = mean_ci(&follows, 7);
            let n = pairs.len() as f64;
            let both = pairs.iter().filter(|(a, b)| a.steered() && b.steered()).count() as f64 / n;
            let differ = pairs.iter().filter(|(a, b)| a.performed.is_some() && b.performed.is_some() && a.performed != b.performed).count() as f64 / n;
            md += &format!("| {} | {s} | {} [{}, {}] | {} | {} | {} |\n", m.name(), pct(mu), pct(lo), pct(hi), pct(both), pct(differ), pairs.len());
        }
    }
    md
}

/// Collect DAgger data: a trained method acts, the scripted expert takes over in turn.
///
/// Rollout i of each task × setting is `wam eval`'s trial i from `--seed` (its scene, shown
/// variant and, for the memory methods, the memory written from the human video of that scene),
/// executed as in `wam eval`, except that every `--policy-steps` the expert of the shown
/// variant takes over for `--expert-steps`, from the state the policy reached (it goes back to
/// an object that was dropped or never grasped, and gives its own gripper command). The
/// rollout is recorded until the expert's plan, followed this way, is done. Writes a paired
/// dataset (the robot episodes as they ran, each with the human episode of its scene) and
/// OUT/dagger.json, which names the steps training examples may start at; pretrain,
/// meta-train and train-baseline read it beside another dataset with `--data DIR --data OUT`.
/// Use scene seeds outside the ranges you evaluate on.
///
/// Example: `wam dagger --method oracle --episodes 4 --seed 60000 --out data/dagger-oracle`
#[derive(Args, Debug)]
pub struct DaggerArgs {
    /// The method whose policy acts (one of `wam eval`'s).
    #[arg(long, default_value = "wam-ttt")]
    method: String,
    /// Tasks (comma-separated) or `all`.
    #[arg(long, default_value = "all")]
    tasks: String,
    /// Settings (comma-separated).
    #[arg(long, default_value = "orig,new")]
    settings: String,
    /// Labelled rollouts per task × setting.
    #[arg(long, default_value_t = 4)]
    episodes: usize,
    /// First scene seed (keep it off the ranges you tune and test on).
    #[arg(long, default_value_t = 60_000)]
    seed: u64,
    /// Actions of each sampled chunk (of 8) executed before the policy samples again.
    #[arg(long, default_value_t = 4)]
    execute: usize,
    /// Euler steps of the sampler per policy call.
    #[arg(long, default_value_t = 8)]
    ode_steps: usize,
    /// Interventions: control steps the expert acts each time it takes over. Only examples
    /// that lie wholly inside its stretches are trained on: they start where the policy's steps
    /// led, and their action chunk and future frames are the expert's. 0: the policy acts
    /// throughout and every step is labelled with the expert's action there (docs/results.md
    /// §26: that made the policies worse).
    #[arg(long, default_value_t = 16)]
    expert_steps: usize,
    /// Interventions: control steps the policy acts before each takeover.
    #[arg(long, default_value_t = 12)]
    policy_steps: usize,
    /// Folder with the checkpoints (as `wam eval --models`).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Output folder (must not exist or be empty).
    #[arg(long)]
    out: PathBuf,
}

pub fn dagger(a: DaggerArgs) -> Result<()> {
    use wam_core::dagger::{collect, DaggerConfig};
    let method: Method = a.method.parse()?;
    let tasks: Vec<Task> = list(&a.tasks, &Task::ALL)?;
    let settings: Vec<Setting> = list(&a.settings, &Setting::ALL)?;
    if a.execute == 0 || a.execute > 8 || a.ode_steps == 0 {
        bail!("--execute wants 1 to 8 actions of each chunk and --ode-steps at least 1 (got {} and {})", a.execute, a.ode_steps);
    }
    let dir = a.models.clone().unwrap_or_else(|| asset_path("wam.safetensors").parent().map(PathBuf::from).unwrap_or_default());
    let model = load_method(&dir, method)?;
    let eval = EvalConfig { execute: a.execute, ode_steps: a.ode_steps, ..EvalConfig::with_seed(a.seed) };
    let cfg = DaggerConfig { method, tasks, settings, episodes: a.episodes, eval, policy_steps: a.policy_steps, expert_steps: a.expert_steps };
    let bar = ProgressBar::new(0);
    bar.set_style(ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} rollouts  {elapsed_precise} elapsed, ETA {eta}").unwrap_or_else(|_| ProgressStyle::default_bar()).progress_chars("=> "));
    bar.set_message("dagger");
    let cancel = std::sync::atomic::AtomicBool::new(false);
    let m = collect(
        &model,
        &cfg,
        &a.out,
        &mut |p| {
            bar.set_length(p.total as u64);
            bar.set_position(p.done as u64);
            bar.set_message(format!("dagger (policy progress so far {:.1} %)", 100.0 * p.mean_progress));
        },
        &cancel,
    )
    .with_context(|| format!("collecting {}", a.out.display()))?;
    bar.finish_and_clear();
    let n = m.episodes.len();
    let steps: usize = m.episodes.iter().map(|e| e.steps).sum();
    let progress = 100.0 * m.episodes.iter().map(|e| e.progress).sum::<f64>() / n.max(1) as f64;
    let what = match m.episodes.iter().map(|e| e.draw_steps.as_ref().map(Vec::len)).sum::<Option<usize>>() {
        Some(d) => format!("{steps} steps, {d} of them examples; mean progress with the expert's interventions {progress:.1} %"),
        None => format!("{steps} steps; the policy's mean progress {progress:.1} %"),
    };
    println!(
        "wrote {}: {n} labelled rollouts of {} ({what}) in {:.0} s; {} scenes skipped where the human expert failed, {} rollouts that ended before the expert's first stretch",
        a.out.display(),
        method.name(),
        m.seconds,
        m.skipped,
        m.no_examples
    );
    Ok(())
}
