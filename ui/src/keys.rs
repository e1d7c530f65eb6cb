//! Every key binding of the terminal workstation, as data. The screens look their keys up
//! here ([`lookup`]), and the footers ([`footer`]) and the help overlay ([`help_lines`]) are
//! generated from the same table, so what is listed is exactly what is bound.

use crate::screens::Screen;
use ratatui::crossterm::event::KeyCode;

/// What a key does. Some actions mean the same on several screens (`Up`, `CycleTask`); the
/// screen's handler says what.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Show the help overlay.
    Help,
    /// Quit.
    Quit,
    /// The next screen.
    NextScreen,
    /// The previous screen.
    PrevScreen,
    /// Screen 1–5 (the digit pressed).
    GoTo,
    /// Cancel the running job or the recording countdown.
    Cancel,
    /// Move the selection up.
    Up,
    /// Move the selection down.
    Down,
    /// Step back (a frame, or five of a rollout).
    Back,
    /// Step forward.
    Forward,
    /// The next task.
    CycleTask,
    /// Toggle the setting (new / orig).
    ToggleSetting,
    /// Demos: load a video file or image folder.
    Load,
    /// Demos: a demo by the built-in human avatar.
    Avatar,
    /// Demos: record from the camera.
    Record,
    /// Demos: play or stop the selected demo.
    PlayDemo,
    /// Demos: remove the selected demo.
    RemoveDemo,
    /// Demos: trim the selected demo.
    Trim,
    /// Demos: keep every k-th frame.
    Subsample,
    /// Demos: use the selected demo for adaptation, or not.
    ToggleUse,
    /// Adapt: run adaptation.
    Adapt,
    /// Adapt: the variant the demos show.
    CycleShown,
    /// Adapt: one more inner step.
    StepsUp,
    /// Adapt: one inner step fewer.
    StepsDown,
    /// Adapt: double η.
    EtaUp,
    /// Adapt: halve η.
    EtaDown,
    /// Adapt: double λ.
    LambdaUp,
    /// Adapt: halve λ.
    LambdaDown,
    /// Adapt: continue from the current memory, or start from W_init.
    ToggleContinue,
    /// Preview: imagine the robot video.
    Imagine,
    /// Preview: play or pause.
    PlayPause,
    /// Preview: play again from the start.
    Restart,
    /// Rollout: roll out.
    Rollout,
    /// Rollout: the variant to judge against.
    CycleVariant,
    /// Rollout: the next scene seed.
    SeedUp,
    /// Rollout: the previous scene seed.
    SeedDown,
    /// Rollout: save the last rollout's video.
    SaveVideo,
    /// Library: apply the selected memory.
    Apply,
    /// Library: save the current memory.
    SaveMemory,
    /// Library: use no memory.
    NoMemory,
    /// Library: rename.
    Rename,
    /// Library: edit tags.
    Tag,
    /// Library: blend with another memory.
    Blend,
    /// Library: export to a file.
    Export,
    /// Library: delete (to the trash).
    Delete,
    /// Library: restore from the trash.
    Restore,
    /// Library: filter by text.
    Filter,
    /// Library: the next sort order.
    Sort,
}

/// One binding: on a screen (or everywhere), these keys do this.
pub struct Binding {
    /// `None`: on every screen, before the screen's own keys.
    pub screen: Option<Screen>,
    /// The keys.
    pub keys: &'static [KeyCode],
    /// What it does.
    pub action: Action,
    /// In the footer (a few words).
    pub short: &'static str,
    /// In the help overlay.
    pub help: &'static str,
}

const fn b(screen: Option<Screen>, keys: &'static [KeyCode], action: Action, short: &'static str, help: &'static str) -> Binding {
    Binding { screen, keys, action, short, help }
}

use KeyCode::{BackTab, Char, Delete, Down, Enter, Esc, Left, Right, Tab, Up};
const ALL: Option<Screen> = None;
const DEMOS: Option<Screen> = Some(Screen::Demos);
const ADAPT: Option<Screen> = Some(Screen::Adapt);
const PREVIEW: Option<Screen> = Some(Screen::Preview);
const ROLLOUT: Option<Screen> = Some(Screen::Rollout);
const LIBRARY: Option<Screen> = Some(Screen::Library);

/// The table.
pub const BINDINGS: &[Binding] = &[
    b(ALL, &[Char('1'), Char('2'), Char('3'), Char('4'), Char('5')], Action::GoTo, "screens", "switch screens"),
    b(ALL, &[Tab], Action::NextScreen, "next screen", "the next screen"),
    b(ALL, &[BackTab], Action::PrevScreen, "previous screen", "the previous screen"),
    b(ALL, &[Char('?')], Action::Help, "keys", "this help"),
    b(ALL, &[Char('c'), Esc], Action::Cancel, "cancel", "cancel the running job (a rollout stops where it is)"),
    b(ALL, &[Char('q')], Action::Quit, "quit", "quit (also Ctrl-C)"),
    b(DEMOS, &[Char('o')], Action::Load, "load", "load a video file or image folder (Tab completes paths)"),
    b(DEMOS, &[Char('h')], Action::Avatar, "avatar demo", "a human demo by the built-in avatar (task, variant, setting, seed)"),
    b(DEMOS, &[Char('r')], Action::Record, "record", "record 5 s from camera 0"),
    b(DEMOS, &[Up, Char('k')], Action::Up, "up", "select the demo above"),
    b(DEMOS, &[Down, Char('j')], Action::Down, "down", "select the demo below"),
    b(DEMOS, &[Char(' '), Char('p')], Action::PlayDemo, "play", "play or stop the selected demo"),
    b(DEMOS, &[Char('u')], Action::ToggleUse, "use [x] or not", "use the selected demo for adaptation or not"),
    b(DEMOS, &[Char('t')], Action::Trim, "trim", "trim it (START END)"),
    b(DEMOS, &[Char('s')], Action::Subsample, "subsample", "keep every k-th frame"),
    b(DEMOS, &[Char('d'), Delete], Action::RemoveDemo, "remove", "remove it"),
    b(ADAPT, &[Enter, Char('a')], Action::Adapt, "adapt", "adapt on the demos marked [x]"),
    b(ADAPT, &[Char('t')], Action::CycleTask, "task", "the next task"),
    b(ADAPT, &[Char('v')], Action::CycleShown, "shown variant", "the variant the demos show (or not said)"),
    b(ADAPT, &[Char('n')], Action::StepsUp, "steps +1", "one more inner step"),
    b(ADAPT, &[Char('N')], Action::StepsDown, "steps −1", "one inner step fewer"),
    b(ADAPT, &[Char('e')], Action::EtaUp, "η ×2", "step size η ×2"),
    b(ADAPT, &[Char('E')], Action::EtaDown, "η ÷2", "step size η ÷2"),
    b(ADAPT, &[Char('l')], Action::LambdaUp, "λ ×2", "KVM weight λ ×2"),
    b(ADAPT, &[Char('L')], Action::LambdaDown, "λ ÷2", "KVM weight λ ÷2"),
    b(ADAPT, &[Char('m')], Action::ToggleContinue, "continue memory", "continue from the current memory (or start from W_init)"),
    b(PREVIEW, &[Enter, Char('i')], Action::Imagine, "imagine", "imagine the robot video with the current memory (the demo is shown phase-aligned beside it)"),
    b(PREVIEW, &[Char(' ')], Action::PlayPause, "play/pause", "play or pause"),
    b(PREVIEW, &[Left], Action::Back, "frame back", "a frame back"),
    b(PREVIEW, &[Right], Action::Forward, "frame on", "a frame on"),
    b(PREVIEW, &[Char('r')], Action::Restart, "replay", "play again from the start"),
    b(PREVIEW, &[Char('t')], Action::CycleTask, "task", "the next task"),
    b(PREVIEW, &[Char('s')], Action::ToggleSetting, "setting", "the setting (new / orig)"),
    b(ROLLOUT, &[Enter, Char('g')], Action::Rollout, "roll out", "roll out in the simulator (c stops)"),
    b(ROLLOUT, &[Char('t')], Action::CycleTask, "task", "the next task"),
    b(ROLLOUT, &[Char('v')], Action::CycleVariant, "variant", "the variant to judge against (as shown / each)"),
    b(ROLLOUT, &[Char('s')], Action::ToggleSetting, "setting", "the setting (new / orig)"),
    b(ROLLOUT, &[Char('+')], Action::SeedUp, "seed +1", "the next scene seed"),
    b(ROLLOUT, &[Char('-')], Action::SeedDown, "seed −1", "the previous scene seed"),
    b(ROLLOUT, &[Left], Action::Back, "replay back", "replay the last rollout, 5 steps back"),
    b(ROLLOUT, &[Right], Action::Forward, "replay on", "replay the last rollout, 5 steps on"),
    b(ROLLOUT, &[Char('w')], Action::SaveVideo, "save video", "save the last rollout's video"),
    b(LIBRARY, &[Up, Char('k')], Action::Up, "up", "select the memory above"),
    b(LIBRARY, &[Down, Char('j')], Action::Down, "down", "select the memory below"),
    b(LIBRARY, &[Enter, Char('a')], Action::Apply, "apply", "apply it: rollouts and previews read it"),
    b(LIBRARY, &[Char('S')], Action::SaveMemory, "save current", "save the current memory"),
    b(LIBRARY, &[Char('x')], Action::NoMemory, "no memory", "use no memory"),
    b(LIBRARY, &[Char('R')], Action::Rename, "rename", "rename it"),
    b(LIBRARY, &[Char('T')], Action::Tag, "tag", "edit its tags (+a -b)"),
    b(LIBRARY, &[Char('b')], Action::Blend, "blend", "blend it with another (OTHER WEIGHT NAME)"),
    b(LIBRARY, &[Char('e')], Action::Export, "export", "export it to a file"),
    b(LIBRARY, &[Char('d'), Delete], Action::Delete, "delete", "delete it (to the trash)"),
    b(LIBRARY, &[Char('u')], Action::Restore, "restore", "restore a deleted memory"),
    b(LIBRARY, &[Char('/')], Action::Filter, "filter", "show memories containing a text"),
    b(LIBRARY, &[Char('o')], Action::Sort, "sort", "the next sort order"),
];

/// The action of `key` on `screen`: a binding for every screen first, then the screen's own.
pub fn lookup(screen: Screen, key: KeyCode) -> Option<Action> {
    let hit = |s: Option<Screen>| BINDINGS.iter().find(|b| b.screen == s && b.keys.contains(&key)).map(|b| b.action);
    hit(None).or_else(|| hit(Some(screen)))
}

/// How a key is written.
pub fn key_name(k: KeyCode) -> String {
    match k {
        Char(' ') => "space".into(),
        Char(c) => c.to_string(),
        Enter => "Enter".into(),
        Tab => "Tab".into(),
        BackTab => "Shift-Tab".into(),
        Esc => "Esc".into(),
        Delete => "Del".into(),
        Up => "↑".into(),
        Down => "↓".into(),
        Left => "←".into(),
        Right => "→".into(),
        other => format!("{other:?}"),
    }
}

/// A binding's keys as written (`1-5` for the digits).
pub fn keys_label(b: &Binding) -> String {
    if b.action == Action::GoTo {
        return "1-5".into();
    }
    b.keys.iter().map(|k| key_name(*k)).collect::<Vec<_>>().join("/")
}

/// A screen's footer: its keys and what they do, in a few words.
pub fn footer(screen: Screen) -> String {
    BINDINGS.iter().filter(|b| b.screen == Some(screen)).map(|b| format!("{} {}", keys_label(b), b.short)).collect::<Vec<_>>().join(" · ")
}

/// The help overlay's lines: every binding, everywhere first, then screen by screen.
pub fn help_lines() -> Vec<String> {
    let section = |title: &str, s: Option<Screen>| -> String {
        let items: Vec<String> = BINDINGS.iter().filter(|b| b.screen == s).map(|b| format!("{} {}", keys_label(b), b.help)).collect();
        format!("{title:<12} {}", items.join(" · "))
    };
    let mut lines = vec![section("Everywhere", None)];
    for s in Screen::ALL {
        lines.push(section(s.title(), Some(s)));
    }
    lines
}
