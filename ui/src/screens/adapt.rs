//! 2 Adapt: test-time training of a skill memory on the included demos — the inner-loop
//! settings, progress, and the loss curves as they arrive.

use super::{footer, Screen, ACCENT};
use crate::app::{ok, App};
use crate::keys::Action;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::symbols::Marker;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Chart, Dataset, Gauge, GraphType, Paragraph};
use ratatui::Frame;
use wam_core::model::adapt::AdaptConfig;
use wam_core::workstation::{AdaptRequest, Job};

/// One adaptation step as plotted.
#[derive(Debug, Clone, Copy)]
pub struct LossPoint {
    /// Step.
    pub step: usize,
    /// L_vg.
    pub vg: f64,
    /// Σ L_KVM.
    pub kvm: f64,
    /// Total.
    pub total: f64,
}

/// What the Adapt screen holds.
pub struct Adapt {
    /// The variant the demos show, if the user says.
    pub shown: Option<usize>,
    /// TTT settings.
    pub cfg: AdaptConfig,
    /// Continue from the current memory instead of W_init.
    pub continue_current: bool,
    /// The adaptation's loss trace so far.
    pub trace: Vec<LossPoint>,
    /// Demo being encoded (index, count).
    pub encoding: Option<(usize, usize)>,
}

impl Adapt {
    /// The screen at the model's own inner loop `cfg`.
    pub fn new(cfg: AdaptConfig) -> Adapt {
        Adapt { shown: None, cfg, continue_current: false, trace: Vec::new(), encoding: None }
    }
}

impl App {
    pub(crate) fn adapt_key(&mut self, a: Action) {
        let st = &mut self.adapt;
        match a {
            Action::CycleTask => self.cycle_task(),
            Action::CycleShown => {
                let n = self.task.variants().len();
                st.shown = match st.shown {
                    None => Some(0),
                    Some(v) if v + 1 < n => Some(v + 1),
                    Some(_) => None,
                };
            }
            Action::StepsUp => st.cfg.steps = (st.cfg.steps + 1).min(100),
            Action::StepsDown => st.cfg.steps = st.cfg.steps.saturating_sub(1).max(1),
            Action::EtaUp => st.cfg.eta *= 2.0,
            Action::EtaDown => st.cfg.eta /= 2.0,
            Action::LambdaUp => st.cfg.lambda *= 2.0,
            Action::LambdaDown => st.cfg.lambda /= 2.0,
            Action::ToggleContinue => st.continue_current = !st.continue_current,
            Action::Adapt => {
                let demos = self.adapt_demos();
                if demos.is_empty() {
                    self.error("no demo is selected for adaptation: load one (1 Demos, o) or include one (u)");
                    return;
                }
                let n = demos.len();
                let st = &self.adapt;
                let req = AdaptRequest { demos, task: self.task, variant: st.shown, cfg: st.cfg, continue_current: st.continue_current };
                let r = ok(self.ws.adapt(req)).map(|_| format!("adapting on {n} demo(s) (N = {}, η = {}, λ = {})", st.cfg.steps, st.cfg.eta, st.cfg.lambda));
                self.report(r);
            }
            _ => {}
        }
    }

    /// The demos adaptation uses: every loaded one not left out.
    pub fn adapt_demos(&self) -> Vec<u64> {
        self.ws.with_session(|s| s.demos.iter().map(|d| d.id).filter(|id| !self.demos.excluded.contains(id)).collect())
    }
}

pub(crate) fn draw(f: &mut Frame, app: &App, area: Rect) {
    let st = &app.adapt;
    let [info, gauge, chart, hint] = Layout::vertical([Constraint::Length(7), Constraint::Length(3), Constraint::Min(6), Constraint::Length(1)]).areas(area);
    let used = app.adapt_demos();
    let (n_demos, frames) = app.ws.with_session(|s| (s.demos.len(), s.demos.iter().filter(|d| used.contains(&d.id)).map(|d| d.len()).sum::<usize>()));
    let shown = st.shown.map(|v| app.task.variants()[v]).unwrap_or("not said");
    // What the model was meta-trained with (the starting values; the paper's N = 1, η = 0.01, λ = 0.04 for older models).
    let own = app.ws.adapt_config();
    let lines = vec![
        Line::from(vec![Span::raw("task      "), Span::styled(app.task.name(), Style::new().bold()), Span::raw("  (t)")]),
        Line::from(format!("          {}", app.task.instruction())).dim(),
        Line::from(format!("shown     {shown}  (v)")),
        Line::from(format!(
            "TTT       N = {} (n/N)   η = {} (e/E)   λ = {} (l/L)   the model's N = {}, η = {}, λ = {}; objective {}",
            st.cfg.steps,
            st.cfg.eta,
            st.cfg.lambda,
            own.steps,
            own.eta,
            own.lambda,
            if st.cfg.vg_weight == 1.0 { "L_vg + λ L_KVM".to_string() } else { format!("{} L_vg + λ L_KVM", st.cfg.vg_weight) }
        )),
        Line::from(format!(
            "demos     {} of {n_demos} ({frames} frames; u on 1 Demos includes/excludes)   start from {}  (m)",
            used.len(),
            if st.continue_current { "the current memory" } else { "W_init" }
        )),
    ];
    f.render_widget(Paragraph::new(lines).block(Block::bordered().title(" Adapt a skill memory ")), info);
    let running = app.ws.busy() == Some(Job::Adapt);
    let done = st.trace.len().saturating_sub(1);
    let (ratio, label) = match st.encoding {
        Some((i, n)) if running => (i as f64 / n.max(1) as f64, format!("encoding video {}/{n}", i + 1)),
        _ if st.trace.is_empty() => (0.0, if running { "starting…".into() } else { "Enter adapts on the demos marked [x]".into() }),
        _ => {
            let elapsed = app.job_started.map(|t| t.elapsed().as_secs_f64());
            let eta = match elapsed {
                Some(e) if running && done > 0 => format!("  ·  {:.1} s, about {:.0} s left", e, e / done as f64 * (st.cfg.steps - done.min(st.cfg.steps)) as f64),
                Some(e) => format!("  ·  {e:.1} s"),
                None => String::new(),
            };
            (done as f64 / st.cfg.steps.max(1) as f64, format!("step {done}/{}{eta}", st.cfg.steps))
        }
    };
    f.render_widget(Gauge::default().block(Block::bordered().title(" Progress ")).gauge_style(Style::new().fg(ACCENT)).ratio(ratio.clamp(0.0, 1.0)).label(label), gauge);
    loss_chart(f, st, chart);
    footer(f, hint, Screen::Adapt);
}

fn loss_chart(f: &mut Frame, st: &Adapt, area: Rect) {
    let block = Block::bordered().title(" L_TTT = L_vg + λ·L_KVM per inner step ");
    if st.trace.is_empty() {
        f.render_widget(Paragraph::new("the loss curves appear here while adapting").dim().block(block), area);
        return;
    }
    let vg: Vec<(f64, f64)> = st.trace.iter().map(|p| (p.step as f64, p.vg)).collect();
    let kvm: Vec<(f64, f64)> = st.trace.iter().map(|p| (p.step as f64, p.kvm * st.cfg.lambda)).collect();
    let tot: Vec<(f64, f64)> = st.trace.iter().map(|p| (p.step as f64, p.total)).collect();
    let all = vg.iter().chain(&kvm).chain(&tot).map(|p| p.1);
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    let pad = ((hi - lo) * 0.1).max(1e-6);
    let xmax = st.cfg.steps.max(1) as f64;
    let last = st.trace.last().copied();
    let ds = vec![
        Dataset::default().name("total").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::new().fg(Color::White)).data(&tot),
        Dataset::default().name("L_vg").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::new().fg(Color::Green)).data(&vg),
        Dataset::default().name("λ·L_KVM").marker(Marker::Braille).graph_type(GraphType::Line).style(Style::new().fg(Color::Magenta)).data(&kvm),
    ];
    let title = last.map(|l| format!(" L_TTT {:.4} → {:.4} ", st.trace[0].total, l.total)).unwrap_or_default();
    let chart = Chart::new(ds)
        .block(block.title_bottom(title))
        .x_axis(Axis::default().title("step").bounds([0.0, xmax]).labels(["0".to_string(), format!("{}", st.cfg.steps)]))
        .y_axis(Axis::default().bounds([lo - pad, hi + pad]).labels([format!("{:.3}", lo - pad), format!("{:.3}", hi + pad)]));
    f.render_widget(chart, area);
}
