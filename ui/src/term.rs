//! The terminal loop: raw mode and the alternate screen (restored on exit, on panic — ratatui's
//! hook — and on Ctrl-C, which arrives as a key in raw mode), input polled every 33 ms so the
//! screen redraws at a steady rate while the workstation's worker adapts or rolls out.

use crate::app::App;
use crate::view;
use ratatui::crossterm::event::{self, Event, KeyEventKind};
use std::time::Duration;
use wam_core::workstation::Workstation;

/// Runs the terminal workstation until the user quits.
pub fn run(ws: std::sync::Arc<Workstation>, viewer_url: Option<String>) -> std::io::Result<()> {
    let mut app = App::new(ws);
    app.viewer_url = viewer_url;
    let mut terminal = ratatui::try_init()?;
    app.graphics = crate::image::Graphics::detect();
    let result = (|| -> std::io::Result<()> {
        while !app.quit {
            app.pump();
            app.tick();
            terminal.draw(|f| view::draw(f, &app))?;
            // Take every key that is waiting before the next frame, so typing never lags.
            if event::poll(Duration::from_millis(33))? {
                while {
                    match event::read()? {
                        Event::Key(k) if k.kind == KeyEventKind::Press => app.on_key(k),
                        _ => {} // resize: the next draw uses the new size
                    }
                    !app.quit && event::poll(Duration::ZERO)?
                } {}
            }
        }
        Ok(())
    })();
    ratatui::restore();
    app.ws.cancel();
    result
}
