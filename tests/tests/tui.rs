//! The terminal workstation: every screen rendered headless (ratatui's TestBackend) in its main
//! states, the whole loop driven by keys through the real Workstation, and `wam` itself in tmux.
use ratatui::backend::TestBackend;
use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use ratatui::Terminal;
use std::path::Path;
use std::time::{Duration, Instant};
use wam_core::sim::rubric::Milestone;
use wam_core::sim::Task;
use wam_core::workstation::{Options, Workstation};
use wam_tests::{human_video, shipped_model, wam_bin};
use wam_ui::{view, App};

fn app(dir: &Path) -> App {
    let lib = dir.join("library");
    App::new(std::sync::Arc::new(Workstation::new(shipped_model(), &lib, Options::for_library(&lib)).unwrap()))
}

fn key(app: &mut App, c: KeyCode) {
    app.on_key(KeyEvent::new(c, KeyModifiers::NONE));
}

fn typ(app: &mut App, s: &str) {
    for c in s.chars() {
        key(app, KeyCode::Char(c));
    }
}

fn screen(app: &App) -> String {
    let mut t = Terminal::new(TestBackend::new(130, 40)).unwrap();
    t.draw(|f| view::draw(f, app)).unwrap();
    view::buffer_text(t.backend().buffer())
}

fn has(s: &str, what: &str) {
    assert!(s.contains(what), "{what:?} is not on the screen:\n{s}");
}

/// Pumps events until `cond` holds (the workstation streams them from its worker).
fn pump_until(app: &mut App, cond: impl Fn(&App) -> bool) {
    let t0 = Instant::now();
    while !cond(app) {
        assert!(t0.elapsed() < Duration::from_secs(120), "timed out");
        app.pump();
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn every_screen_renders_in_its_main_states() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = app(dir.path());
    // Empty states.
    let s = screen(&a);
    has(&s, "1 Demos");
    has(&s, "No demos yet");
    has(&s, &format!("model {}", wam_core::model::checkpoint::read_header(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/wam.safetensors")).unwrap().fingerprint));
    has(&s, "memory none");
    for (k, what) in [('2', "Adapt a skill memory"), ('3', "Enter imagines what the robot will do"), ('4', "Enter starts a rollout"), ('5', "No memories yet")] {
        key(&mut a, KeyCode::Char(k));
        has(&screen(&a), what);
    }
    // Help overlay, closed by any key.
    key(&mut a, KeyCode::Char('?'));
    let s = screen(&a);
    has(&s, "Keys");
    has(&s, "The loop: load a demo (1), adapt (2), preview (3), roll out (4)");
    key(&mut a, KeyCode::Char('x'));
    assert!(!screen(&a).contains("The loop:"));

    // An error a person can act on: a corrupt video, through the path prompt.
    std::fs::write(dir.path().join("broken.mp4"), b"not a video").unwrap();
    key(&mut a, KeyCode::Char('1'));
    key(&mut a, KeyCode::Char('o'));
    has(&screen(&a), "load a video file or image folder (Tab completes)");
    typ(&mut a, dir.path().join("broken.mp4").to_str().unwrap());
    key(&mut a, KeyCode::Enter);
    a.settle();
    let s = screen(&a);
    has(&s, "broken.mp4: not a readable video");
    has(&s, "No demos yet");

    // Loaded: the demo with its length, and its thumbnail drawn in half blocks.
    let v = human_video(dir.path(), Task::DeliverDrink, 2, 1);
    key(&mut a, KeyCode::Char('o'));
    typ(&mut a, v.to_str().unwrap());
    key(&mut a, KeyCode::Enter);
    // Decoded as a job: the screen stays live, then the demo is there and selected.
    has(&screen(&a), "loading");
    a.settle();
    let s = screen(&a);
    has(&s, "loaded ");
    has(&s, "[x] human-deliver-drink-2-1.mp4");
    has(&s, "frames ·");
    // Left out of adaptation, then back in.
    key(&mut a, KeyCode::Char('u'));
    has(&screen(&a), "[ ] human-deliver-drink-2-1.mp4");
    key(&mut a, KeyCode::Char('2'));
    key(&mut a, KeyCode::Enter);
    has(&screen(&a), "no demo is selected for adaptation");
    key(&mut a, KeyCode::Char('1'));
    key(&mut a, KeyCode::Char('u'));
    assert!(s.matches('▀').count() > 500, "the thumbnail is drawn");

    // Adapting, with a partial loss chart.
    key(&mut a, KeyCode::Char('2'));
    a.adapt.cfg.steps = 40;
    key(&mut a, KeyCode::Enter);
    pump_until(&mut a, |a| a.adapt.trace.len() >= 3);
    let s = screen(&a);
    has(&s, "L_TTT = L_vg + λ·L_KVM per inner step");
    has(&s, "/40");
    has(&s, "adapting");
    assert!(s.contains('⠉') || s.contains('⠒') || s.contains('⣀'), "the curves are drawn:\n{s}");
    key(&mut a, KeyCode::Char('c'));
    a.settle();
    has(&screen(&a), "adaptation cancelled");

    // Rollout with milestones ticked (set as the events would; the shipped policy reaches none).
    key(&mut a, KeyCode::Char('4'));
    a.rollout.checklist =
        vec![Milestone { name: "drink grasped".into(), weight: 0.3, reached_at: Some(12) }, Milestone { name: "drink transported toward the recipient".into(), weight: 0.3, reached_at: None }];
    a.rollout.live_progress = 0.3;
    let s = screen(&a);
    has(&s, "[x] 0.30  drink grasped  step 12");
    has(&s, "[ ] 0.30  drink transported toward the recipient");
    has(&s, "0.30");
    has(&s, "as shown (unknown: press v)");
}

#[test]
fn the_whole_loop_by_keyboard_load_adapt_preview_rollout_save() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = app(dir.path());
    let v = human_video(dir.path(), Task::DeliverDrink, 2, 5);
    // Load with Tab completion of the path.
    key(&mut a, KeyCode::Char('o'));
    let full = v.to_str().unwrap();
    typ(&mut a, &full[..full.len() - 8]);
    key(&mut a, KeyCode::Tab);
    assert_eq!(a.prompt.as_ref().unwrap().input, full, "Tab completed the one match");
    key(&mut a, KeyCode::Enter);
    a.settle();
    has(&screen(&a), "loaded");

    // Adapt: the variant the demo shows, with the model's own inner loop (the shipped model's
    // N = 1: more steps of its η λ = 10 write ever larger weights).
    key(&mut a, KeyCode::Char('2'));
    for _ in 0..3 {
        key(&mut a, KeyCode::Char('v')); // not said → left → center → right
    }
    has(&screen(&a), "shown     right");
    key(&mut a, KeyCode::Enter);
    a.settle();
    let s = screen(&a);
    has(&s, "adapted: the memory is current");
    has(&s, "step 1/1");
    has(&s, "memory unsaved*");
    assert_eq!(a.adapt.trace.len(), 2);

    // Preview beside the demo.
    key(&mut a, KeyCode::Char('3'));
    key(&mut a, KeyCode::Enter);
    a.settle();
    let s = screen(&a);
    has(&s, "preview ready");
    has(&s, "Imagined robot video — unsaved memory");
    key(&mut a, KeyCode::Right);
    has(&screen(&a), "frame 2/");

    // Roll out as shown.
    key(&mut a, KeyCode::Char('4'));
    a.rollout.max_steps = Some(20);
    has(&screen(&a), "as shown (right)");
    key(&mut a, KeyCode::Enter);
    a.settle();
    let s = screen(&a);
    has(&s, "rollout done: progress");
    has(&s, "drink grasped");
    has(&s, "last: deliver-drink — shown right, performed");
    key(&mut a, KeyCode::Left);
    has(&screen(&a), "Replay step 15/20");

    // Save it in the library, then it is listed and current.
    key(&mut a, KeyCode::Char('5'));
    key(&mut a, KeyCode::Char('S'));
    typ(&mut a, "drink-right");
    key(&mut a, KeyCode::Enter);
    a.pump();
    let s = screen(&a);
    has(&s, "saved drink-right");
    has(&s, "memory drink-right");
    has(&s, "(this model)");
    assert_eq!(a.ws.library().read("drink-right").unwrap().meta.variant.as_deref(), Some("right"));
    // Tag, and a bad name is refused on screen.
    key(&mut a, KeyCode::Char('T'));
    typ(&mut a, "good");
    key(&mut a, KeyCode::Enter);
    a.pump();
    has(&screen(&a), "drink-right: tags good");
    key(&mut a, KeyCode::Char('R'));
    for _ in 0..20 {
        key(&mut a, KeyCode::Backspace);
    }
    typ(&mut a, "../x");
    key(&mut a, KeyCode::Enter);
    has(&screen(&a), "is not a valid memory name");
}

/// `wam` in a detached tmux session of its own.
struct Tmux {
    sock: String,
}

impl Tmux {
    /// Starts `cmd` in a `w`×`h` terminal; `None` when tmux is not installed.
    fn start(name: &str, cmd: &str, w: u16, h: u16) -> Option<Tmux> {
        if std::process::Command::new("tmux").arg("-V").output().is_err() {
            eprintln!("SKIPPED: tmux is not installed (scripts/setup.sh installs it)");
            return None;
        }
        let t = Tmux { sock: format!("wam-test-{name}-{}", std::process::id()) };
        assert!(t.run(&["new-session", "-d", "-x", &w.to_string(), "-y", &h.to_string(), cmd]).status.success());
        Some(t)
    }
    fn run(&self, args: &[&str]) -> std::process::Output {
        std::process::Command::new("tmux").arg("-L").arg(&self.sock).args(args).output().unwrap()
    }
    fn keys(&self, keys: &[&str]) {
        self.run(&[&["send-keys"], keys].concat());
    }
    fn text(&self, s: &str) {
        self.run(&["send-keys", "-l", s]);
    }
    /// The screen once it shows `what` (within `secs`).
    fn wait_for(&self, what: &str, secs: u64) -> String {
        let t0 = Instant::now();
        loop {
            let s = String::from_utf8_lossy(&self.run(&["capture-pane", "-p"]).stdout).to_string();
            if s.contains(what) {
                return s;
            }
            assert!(t0.elapsed() < Duration::from_secs(secs), "{what:?} never appeared:\n{s}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    /// Quits with q; the program exits and its session ends with it.
    fn quit(&self) {
        self.keys(&["q"]);
        let t0 = Instant::now();
        while self.run(&["has-session"]).status.success() {
            assert!(t0.elapsed() < Duration::from_secs(20), "wam did not quit");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

#[test]
fn wam_opens_the_workstation_in_a_real_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let v = human_video(dir.path(), Task::StampPaper, 0, 2);
    let cmd = format!("WAM_LIBRARY={} {}", dir.path().join("lib").display(), wam_bin().display());
    let Some(t) = Tmux::start("main", &cmd, 130, 40) else { return };
    t.wait_for("No demos yet", 90);
    t.keys(&["o"]);
    t.text(v.to_str().unwrap());
    t.keys(&["Enter"]);
    t.wait_for("loaded", 90);
    t.keys(&["2", "Enter"]);
    t.wait_for("adapted: the memory is current", 90);
    t.keys(&["5", "S"]);
    t.text("from-tmux");
    t.keys(&["Enter"]);
    let s = t.wait_for("saved from-tmux", 90);
    assert!(s.contains("memory from-tmux"), "{s}");
    t.quit();
    assert!(dir.path().join("lib/from-tmux.safetensors").exists());
}

#[test]
fn a_newcomer_shows_an_avatar_demo_adapts_and_rolls_out_without_naming_the_variant() {
    let dir = tempfile::tempdir().unwrap();
    let cmd = format!("WAM_LIBRARY={} {} ui --no-viewer", dir.path().join("lib").display(), wam_bin().display());
    let Some(t) = Tmux::start("avatar", &cmd, 140, 42) else { return };
    t.wait_for("No demos yet", 120);
    // h: the built-in human avatar performs one variant (the prompt's default: deliver-drink,
    // its first variant, the new setting, seed 0).
    t.keys(&["h"]);
    t.wait_for("human avatar demo", 120);
    t.keys(&["Enter"]);
    t.wait_for("made a human demo of deliver-drink", 120);
    // Adapt without saying which variant the demo shows.
    t.keys(&["2", "Enter"]);
    t.wait_for("adapted: the memory is current", 120);
    // Roll out "as shown": the memory does not record the variant, so the rollout runs and
    // reports what the robot performed, un-gated.
    t.keys(&["4"]);
    t.wait_for("judged by what the robot does", 120);
    t.keys(&["Enter"]);
    let s = t.wait_for("shown unknown, performed", 120);
    assert!(!s.contains("does not record which variant"), "{s}");
    t.quit();
}

/// The key bindings are data (`wam_ui::keys`): the help overlay and every footer are generated
/// from the table, every listed key dispatches to its action, and no key is bound twice where
/// one would hide the other.
#[test]
fn the_help_overlay_and_footers_list_exactly_the_bound_keys() {
    use wam_ui::app::Screen;
    use wam_ui::keys::{footer, keys_label, lookup, BINDINGS};
    let dir = tempfile::tempdir().unwrap();
    let mut a = app(dir.path());
    key(&mut a, KeyCode::Char('?'));
    // As wide as the overlay, so that no screen shows beside it.
    let mut t = Terminal::new(TestBackend::new(112, 60)).unwrap();
    t.draw(|f| view::draw(f, &a)).unwrap();
    // The overlay's text with its border and wrapping undone.
    let text = view::buffer_text(t.backend().buffer());
    let flat = text.lines().map(|l| l.trim().trim_start_matches('│').trim_end_matches('│').trim()).collect::<Vec<_>>().join(" ");
    let flat = flat.split_whitespace().collect::<Vec<_>>().join(" ");
    for b in BINDINGS {
        let entry = format!("{} {}", keys_label(b), b.help).split_whitespace().collect::<Vec<_>>().join(" ");
        assert!(flat.contains(&entry), "the help overlay lacks {entry:?}:\n{text}");
        let screens: Vec<Screen> = b.screen.map(|s| vec![s]).unwrap_or(Screen::ALL.to_vec());
        for s in screens {
            for k in b.keys {
                assert_eq!(lookup(s, *k), Some(b.action), "{k:?} on {s:?} does not do what the table lists ({})", b.help);
            }
            if b.screen.is_some() {
                assert!(footer(s).contains(&format!("{} {}", keys_label(b), b.short)), "the {s:?} footer lacks {}", keys_label(b));
            }
        }
    }
    // A key bound twice in one scope, or on a screen and everywhere, would shadow a binding.
    for (i, x) in BINDINGS.iter().enumerate() {
        for y in &BINDINGS[i + 1..] {
            let overlap = x.screen.is_none() || y.screen.is_none() || x.screen == y.screen;
            assert!(!overlap || !x.keys.iter().any(|k| y.keys.contains(k)), "{:?} is bound to both {:?} and {:?}", x.keys, x.action, y.action);
        }
    }
}
