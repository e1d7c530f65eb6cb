//! 5 Library: the saved skill memories — apply, save, rename, tag, blend, export, delete and
//! restore, filter and sort; a corrupt file is listed as such and hides nothing else.

use super::{footer, picture, Screen};
use crate::app::{ok, App};
use crate::keys::Action;
use crate::prompt::Ask;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table, TableState, Wrap};
use ratatui::Frame;
use wam_core::memory::library::{Entry, Filter, SortBy};
use wam_core::memory::utc;
use wam_core::sim::Task;
use wam_core::workstation::VariantChoice;

/// What the Library screen holds.
pub struct Library {
    /// The listing.
    pub entries: Vec<Entry>,
    /// Selected memory (index in the listing).
    pub sel: usize,
    /// Filter.
    pub filter: Filter,
    /// Order.
    pub sort: SortBy,
}

impl Default for Library {
    fn default() -> Library {
        Library { entries: Vec::new(), sel: 0, filter: Filter::default(), sort: SortBy::Created }
    }
}

impl App {
    /// Re-reads the library listing.
    pub fn refresh_library(&mut self) {
        match self.ws.library().list(&self.library.filter, self.library.sort) {
            Ok(l) => self.library.entries = l,
            Err(e) => self.error(e.to_string()),
        }
        self.library.sel = self.library.sel.min(self.library.entries.len().saturating_sub(1));
    }

    fn selected_memory(&self) -> Option<String> {
        match self.library.entries.get(self.library.sel) {
            Some(Entry::Ok { meta, .. }) => Some(meta.name.clone()),
            _ => None,
        }
    }

    pub(crate) fn library_key(&mut self, a: Action) {
        let n = self.library.entries.len();
        let sel = self.selected_memory();
        match a {
            Action::Up => self.library.sel = self.library.sel.saturating_sub(1),
            Action::Down => self.library.sel = (self.library.sel + 1).min(n.saturating_sub(1)),
            Action::Apply => {
                if let Some(name) = sel {
                    let r = ok(self.ws.apply_memory(&name)).map(|m| {
                        if let Ok(t) = m.task.parse::<Task>() {
                            self.task = t;
                            self.rollout.variant = VariantChoice::AsShown;
                        }
                        format!("applied {name}: rollouts and previews read it")
                    });
                    self.report(r);
                }
            }
            Action::SaveMemory => self.ask(Ask::SaveMemory, "save the current memory as", ""),
            Action::NoMemory => {
                self.ws.clear_memory();
                self.info("no memory: the WAM acts alone");
            }
            Action::Rename => {
                if let Some(name) = sel {
                    self.ask(Ask::Rename(name.clone()), &format!("rename {name} to"), &name);
                }
            }
            Action::Tag => {
                if let Some(name) = sel {
                    self.ask(Ask::Tag(name.clone()), &format!("tags for {name}: +add -remove"), "+");
                }
            }
            Action::Blend => {
                if let Some(name) = sel {
                    self.ask(Ask::Blend(name.clone()), &format!("blend {name} with: OTHER WEIGHT NAME"), "");
                }
            }
            Action::Export => {
                if let Some(name) = sel {
                    self.ask(Ask::Export(name.clone()), &format!("export {name} to"), &format!("{name}.safetensors"));
                }
            }
            Action::Delete => {
                if let Some(name) = sel {
                    let r = ok(self.ws.delete_memory(&name)).map(|_| format!("{name} moved to the trash (u restores)"));
                    self.report(r);
                }
            }
            Action::Restore => {
                let last = self.ws.library().trash().first().map(|t| t.name.clone()).unwrap_or_default();
                self.ask(Ask::Restore, "restore which deleted memory", &last);
            }
            Action::Filter => self.ask(Ask::Filter, "show memories containing", &self.library.filter.text.clone().unwrap_or_default()),
            Action::Sort => {
                self.library.sort = match self.library.sort {
                    SortBy::Created => SortBy::Name,
                    SortBy::Name => SortBy::Task,
                    SortBy::Task => SortBy::Loss,
                    SortBy::Loss => SortBy::Created,
                };
                self.refresh_library();
            }
            _ => {}
        }
    }
}

pub(crate) fn draw(f: &mut Frame, app: &App, area: Rect) {
    let st = &app.library;
    let [main, hint] = Layout::vertical([Constraint::Min(4), Constraint::Length(1)]).areas(area);
    let [table_a, detail_a] = Layout::horizontal([Constraint::Percentage(60), Constraint::Percentage(40)]).areas(main);
    let filter = st.filter.text.as_ref().map(|t| format!(", matching {t:?}")).unwrap_or_default();
    let block = Block::bordered().title(format!(" Library — {} ({} memories, by {:?}{filter}) ", app.ws.library().dir().display(), st.entries.len(), st.sort));
    if st.entries.is_empty() {
        f.render_widget(Paragraph::new("No memories yet: adapt one (2 Adapt), then S saves it here.").dim().block(block), table_a);
    } else {
        let rows: Vec<Row> = st
            .entries
            .iter()
            .map(|e| match e {
                Entry::Ok { meta: m, .. } => Row::new(vec![
                    Cell::from(m.name.clone()),
                    Cell::from(m.task.clone()),
                    Cell::from(m.variant.clone().unwrap_or("?".into())),
                    Cell::from(m.loss_after.map(|l| format!("{l:.4}")).unwrap_or("-".into())),
                    Cell::from(utc(m.created)),
                    Cell::from(m.tags.join(",")),
                ]),
                Entry::Corrupt { name, .. } => Row::new(vec![Cell::from(name.clone()), Cell::from("CORRUPT — not loaded")]).style(Style::new().fg(Color::Red)),
            })
            .collect();
        let widths = [Constraint::Length(20), Constraint::Length(15), Constraint::Length(10), Constraint::Length(8), Constraint::Length(16), Constraint::Min(6)];
        let header = Row::new(["name", "task", "variant", "L_after", "created", "tags"]).style(Style::new().bold());
        let mut ts = TableState::default().with_selected(Some(st.sel));
        f.render_stateful_widget(Table::new(rows, widths).header(header).block(block).row_highlight_style(Style::new().bg(Color::DarkGray)).highlight_symbol("▶ "), table_a, &mut ts);
    }
    let db = Block::bordered().title(" Memory ");
    let di = db.inner(detail_a);
    f.render_widget(db, detail_a);
    match st.entries.get(st.sel) {
        Some(Entry::Ok { meta: m, thumbnail, .. }) => {
            let [text_a, thumb_a] = Layout::vertical([Constraint::Min(6), Constraint::Percentage(45)]).areas(di);
            let mut lines = vec![
                Line::from(Span::styled(m.name.clone(), Style::new().bold())),
                Line::from(m.instruction.clone()).dim(),
                Line::from(format!("model {}{}", m.model_fingerprint, if m.model_fingerprint == app.ws.model().fingerprint { " (this model)" } else { " — ANOTHER MODEL" })),
                Line::from(format!("N = {}, η = {}, λ = {}", m.ttt.steps, m.ttt.eta, m.ttt.lambda)),
                Line::from(format!("L_TTT {} → {}", m.loss_before.map(|l| format!("{l:.4}")).unwrap_or("-".into()), m.loss_after.map(|l| format!("{l:.4}")).unwrap_or("-".into()))),
            ];
            for s in &m.sources {
                lines.push(
                    Line::from(format!("• {} [{}..{}]", std::path::Path::new(&s.path).file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or(s.path.clone()), s.frames.0, s.frames.1)).dim(),
                );
            }
            for l in &m.lineage {
                lines.push(Line::from(l.clone()).italic());
            }
            if !m.notes.is_empty() {
                lines.push(Line::from(format!("notes: {}", m.notes)));
            }
            f.render_widget(Paragraph::new(lines).wrap(Wrap { trim: true }), text_a);
            if let Some(t) = thumbnail {
                picture(f, app, t, thumb_a);
            }
        }
        Some(Entry::Corrupt { name, error }) => f.render_widget(Paragraph::new(format!("{name}\n\n{error}")).fg(Color::Red).wrap(Wrap { trim: true }), di),
        None => {}
    }
    footer(f, hint, Screen::Library);
}
