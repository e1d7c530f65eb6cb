//! Frames in a terminal with half blocks: each cell is `▀` with the upper pixel as foreground
//! and the lower as background (24-bit colour), so one cell shows two pixel rows. Works in any
//! true-colour terminal, tmux and SSH included, and in ratatui's `TestBackend`.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Color;
use ratatui::widgets::Widget;
use wam_core::sim::world::Image;

/// Renders an RGB image as terminal text of `cols` columns (ANSI escapes; for printing).
pub fn halfblocks(img: &Image, cols: usize) -> String {
    let cols = cols.max(1);
    if !valid(img) {
        return String::new();
    }
    let (w, h) = (img.width as usize, img.height as usize);
    // Terminal cells are about twice as tall as wide: two pixel rows per cell keep the aspect.
    let rows = (h * cols).div_ceil(w).div_ceil(2).max(1);
    let mut out = String::with_capacity(rows * cols * 40);
    for r in 0..rows {
        for c in 0..cols {
            let (a, b) = (sample(img, c, 2 * r, cols, 2 * rows), sample(img, c, 2 * r + 1, cols, 2 * rows));
            out.push_str(&format!("\x1b[38;2;{};{};{}m\x1b[48;2;{};{};{}m▀", a.0, a.1, a.2, b.0, b.1, b.2));
        }
        out.push_str("\x1b[0m\n");
    }
    out
}

fn valid(img: &Image) -> bool {
    img.width > 0 && img.height > 0 && img.rgb.len() >= (img.width * img.height * 3) as usize
}

/// The source pixel for target pixel (x, y) of a `tw × th` nearest-neighbour resize.
fn sample(img: &Image, x: usize, y: usize, tw: usize, th: usize) -> (u8, u8, u8) {
    let (w, h) = (img.width as usize, img.height as usize);
    let sx = (x * w / tw.max(1)).min(w - 1);
    let sy = (y * h / th.max(1)).min(h - 1);
    let k = (sy * w + sx) * 3;
    (img.rgb[k], img.rgb[k + 1], img.rgb[k + 2])
}

/// A frame drawn into a ratatui area, as large as fits with its aspect kept, centred.
pub struct Frame<'a>(pub &'a Image);

impl Frame<'_> {
    /// Cells the image takes in an area of `area` (columns, rows).
    pub fn fit(img: &Image, area: Rect) -> (u16, u16) {
        if !valid(img) || area.width == 0 || area.height == 0 {
            return (0, 0);
        }
        let (w, h) = (img.width as f64, img.height as f64);
        // Cell = 1 pixel wide, 2 pixels tall.
        let scale = (area.width as f64 / w).min(2.0 * area.height as f64 / h);
        (((w * scale).floor() as u16).clamp(1, area.width), ((h * scale / 2.0).floor() as u16).clamp(1, area.height))
    }
}

impl Widget for Frame<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let img = self.0;
        let (cols, rows) = Frame::fit(img, area);
        if cols == 0 {
            return;
        }
        let x0 = area.x + (area.width - cols) / 2;
        let y0 = area.y + (area.height - rows) / 2;
        let (tw, th) = (cols as usize, 2 * rows as usize);
        for r in 0..rows {
            for c in 0..cols {
                let (a, b) = (sample(img, c as usize, 2 * r as usize, tw, th), sample(img, c as usize, 2 * r as usize + 1, tw, th));
                if let Some(cell) = buf.cell_mut((x0 + c, y0 + r)) {
                    cell.set_symbol("▀");
                    cell.fg = Color::Rgb(a.0, a.1, a.2);
                    cell.bg = Color::Rgb(b.0, b.1, b.2);
                }
            }
        }
    }
}

/// Frames through the terminal's graphics protocol (kitty, sixel, iTerm2), where it has one:
/// sharper than half blocks. Detected once at start; encoded images are cached per frame and
/// area, so a still frame is not encoded again at every redraw.
pub struct Graphics {
    picker: ratatui_image::picker::Picker,
    cache: std::cell::RefCell<Vec<(usize, Rect, ratatui_image::protocol::Protocol)>>,
}

impl Graphics {
    /// Asks the terminal (after entering the alternate screen, before reading input) which
    /// protocol it speaks; `None` where the answer is "half blocks only" (tmux, SSH, xterm),
    /// for which our own half-block widget is exact.
    pub fn detect() -> Option<Graphics> {
        let picker = ratatui_image::picker::Picker::from_query_stdio().ok()?;
        if picker.protocol_type() == ratatui_image::picker::ProtocolType::Halfblocks {
            return None;
        }
        Some(Graphics { picker, cache: std::cell::RefCell::new(Vec::new()) })
    }

    /// The protocol's name.
    pub fn name(&self) -> String {
        format!("{:?}", self.picker.protocol_type()).to_lowercase()
    }

    /// Draws `img` scaled into `area` (aspect kept).
    pub fn draw(&self, f: &mut ratatui::Frame, img: &Image, area: Rect) {
        if !valid(img) || area.width == 0 || area.height == 0 {
            return;
        }
        let key = img.rgb.as_ptr() as usize;
        let mut cache = self.cache.borrow_mut();
        let pos = cache.iter().position(|(k, a, _)| *k == key && *a == area);
        let pos = match pos {
            Some(p) => p,
            None => {
                let Some(buf) = ::image::RgbImage::from_raw(img.width, img.height, img.rgb.clone()) else { return };
                let size = ratatui::layout::Size::new(area.width, area.height);
                let Ok(p) = self.picker.new_protocol(::image::DynamicImage::ImageRgb8(buf), size, ratatui_image::Resize::Scale(None)) else { return };
                if cache.len() >= 8 {
                    cache.remove(0);
                }
                cache.push((key, area, p));
                cache.len() - 1
            }
        };
        f.render_widget(ratatui_image::Image::new(&cache[pos].2), area);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn red_over_blue() -> Image {
        Image { width: 2, height: 2, rgb: vec![255, 0, 0, 255, 0, 0, 0, 0, 255, 0, 0, 255] }
    }

    #[test]
    fn two_pixel_rows_per_cell_with_their_colours() {
        let s = halfblocks(&red_over_blue(), 2);
        assert_eq!(s.lines().count(), 1);
        assert_eq!(s.matches('▀').count(), 2);
        assert!(s.starts_with("\x1b[38;2;255;0;0m\x1b[48;2;0;0;255m▀"));
        assert_eq!(halfblocks(&Image { width: 0, height: 0, rgb: vec![] }, 10), "");
    }

    #[test]
    fn the_widget_keeps_the_aspect_and_centres() {
        let area = Rect::new(0, 0, 20, 4);
        // A square image in 20×4 cells: 8 pixel rows → 8 columns wide, 4 rows, centred.
        assert_eq!(Frame::fit(&red_over_blue(), area), (8, 4));
        let mut buf = Buffer::empty(area);
        Frame(&red_over_blue()).render(area, &mut buf);
        let c = &buf[(6, 0)];
        assert_eq!((c.symbol(), c.fg, c.bg), ("▀", Color::Rgb(255, 0, 0), Color::Rgb(255, 0, 0)));
        assert_eq!(buf[(6, 3)].fg, Color::Rgb(0, 0, 255));
        assert_eq!(buf[(5, 0)].symbol(), " ", "outside the image nothing is drawn");
    }
}
