//! Terminal views of the WAM-TTT workstation. The full ratatui workstation is still to come
//! (issue 6); what is here already is the half-block image renderer it will use, which
//! `wam render --show` prints with today.

use wam_core::sim::world::Image;

/// Renders an RGB image as terminal text of `cols` columns: each cell is the upper half block
/// `▀` with the upper pixel as foreground and the lower as background (24-bit ANSI colour), so
/// one cell shows two pixel rows. Works in any terminal with true colour, tmux included.
pub fn halfblocks(img: &Image, cols: usize) -> String {
    let cols = cols.max(1);
    if img.width == 0 || img.height == 0 || img.rgb.len() < (img.width * img.height * 3) as usize {
        return String::new();
    }
    let (w, h) = (img.width as usize, img.height as usize);
    // Terminal cells are about twice as tall as wide: two pixel rows per cell keep the aspect.
    let rows = (h * cols).div_ceil(w).div_ceil(2).max(1);
    let px = |x: usize, y: usize| {
        let sx = (x * w / cols).min(w - 1);
        let sy = (y * h / (2 * rows)).min(h - 1);
        let k = (sy * w + sx) * 3;
        (img.rgb[k], img.rgb[k + 1], img.rgb[k + 2])
    };
    let mut out = String::with_capacity(rows * cols * 40);
    for r in 0..rows {
        for c in 0..cols {
            let (a, b) = (px(c, 2 * r), px(c, 2 * r + 1));
            out.push_str(&format!("\x1b[38;2;{};{};{}m\x1b[48;2;{};{};{}m▀", a.0, a.1, a.2, b.0, b.1, b.2));
        }
        out.push_str("\x1b[0m\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_pixel_rows_per_cell_with_their_colours() {
        // 2×2: top row red, bottom row blue.
        let img = Image { width: 2, height: 2, rgb: vec![255, 0, 0, 255, 0, 0, 0, 0, 255, 0, 0, 255] };
        let s = halfblocks(&img, 2);
        assert_eq!(s.lines().count(), 1);
        assert_eq!(s.matches('▀').count(), 2);
        assert!(s.starts_with("\x1b[38;2;255;0;0m\x1b[48;2;0;0;255m▀"));
        assert_eq!(halfblocks(&Image { width: 0, height: 0, rgb: vec![] }, 10), "");
    }
}
