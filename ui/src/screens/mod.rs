//! The five screens, one file each: the screen's own state, what its keys do (an `impl App`
//! block, since a key can reach the session and the shared task/setting/seed) and how it is
//! drawn. [`crate::app`] holds what they share and routes events and keys to them.

pub mod adapt;
pub mod demos;
pub mod library;
pub mod preview;
pub mod rollout;

use crate::app::App;
use crate::image::Frame as Picture;
use ratatui::layout::Rect;
use ratatui::style::{Color, Stylize};
use ratatui::widgets::{Paragraph, Wrap};
use ratatui::Frame;

/// The screens, in tab order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screen {
    /// Loaded and recorded human videos.
    Demos,
    /// Test-time adaptation.
    Adapt,
    /// The imagined robot video beside the demo.
    Preview,
    /// Closed-loop rollout in the simulator.
    Rollout,
    /// Saved skill memories.
    Library,
}

impl Screen {
    /// Every screen, in tab order.
    pub const ALL: [Screen; 5] = [Screen::Demos, Screen::Adapt, Screen::Preview, Screen::Rollout, Screen::Library];

    /// Its tab title.
    pub fn title(self) -> &'static str {
        match self {
            Screen::Demos => "1 Demos",
            Screen::Adapt => "2 Adapt",
            Screen::Preview => "3 Preview",
            Screen::Rollout => "4 Rollout",
            Screen::Library => "5 Library",
        }
    }

    /// Its place in the tab order.
    pub fn index(self) -> usize {
        Screen::ALL.iter().position(|s| *s == self).unwrap_or(0)
    }
}

/// The accent colour of borders and gauges.
pub(crate) const ACCENT: Color = Color::Cyan;

/// A frame, through the terminal's graphics protocol if it has one, else in half blocks.
pub(crate) fn picture(f: &mut Frame, app: &App, img: &wam_core::sim::world::Image, area: Rect) {
    match &app.graphics {
        Some(g) => g.draw(f, img, area),
        None => f.render_widget(Picture(img), area),
    }
}

/// A screen's footer: its keys, from the binding table.
pub(crate) fn footer(f: &mut Frame, area: Rect, screen: Screen) {
    f.render_widget(Paragraph::new(crate::keys::footer(screen)).dim().wrap(Wrap { trim: true }), area);
}
