//! A row of image panels with captions under each, as `compare-bases` writes
//! (GT | SH | wavelet | SG with their DSSIM). Text is drawn with the 8×8
//! bitmap font of `font8x8`, so a figure needs no font file.

use image::{Rgb, RgbImage};

/// Pixels per caption line at scale 1 (8 for the glyph, 2 of spacing).
const LINE: u32 = 10;

/// Draws `text` (ASCII; other characters as '?') with its top-left corner at
/// (x, y), each font pixel `scale`×`scale` image pixels; clipped at the image edge.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, color: Rgb<u8>) {
    let scale = scale.max(1);
    for (i, ch) in text.chars().enumerate() {
        let code = if ch.is_ascii() {
            ch as usize
        } else {
            '?' as usize
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[code];
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8u32 {
                // font8x8: bit 0 is the leftmost pixel of the row.
                if bits & (1 << col) == 0 {
                    continue;
                }
                for dy in 0..scale {
                    for dx in 0..scale {
                        let px = x + (i as u32 * 8 + col) * scale + dx;
                        let py = y + row as u32 * scale + dy;
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, color);
                        }
                    }
                }
            }
        }
    }
}

/// Side by side, `panels` (all the same size), each upscaled by the same
/// integer factor to at least `min_width` pixels wide (nearest neighbour:
/// texels stay visible), with its caption lines underneath on black.
pub fn panel_row(panels: &[(&RgbImage, Vec<String>)], min_width: u32) -> RgbImage {
    let (w, h) = panels
        .first()
        .map(|(p, _)| (p.width().max(1), p.height().max(1)))
        .unwrap_or((1, 1));
    let f = min_width.div_ceil(w).max(1);
    let (pw, ph) = (w * f, h * f);
    let lines = panels.iter().map(|(_, c)| c.len()).max().unwrap_or(0) as u32;
    let longest = panels
        .iter()
        .flat_map(|(_, c)| c.iter().map(|s| s.chars().count()))
        .max()
        .unwrap_or(1)
        .max(1) as u32;
    // The largest text scale at which the longest line fits the panel width.
    let scale = (pw / (8 * longest + 4)).clamp(1, 4);
    let band = if lines == 0 {
        0
    } else {
        lines * LINE * scale + 4
    };
    let mut out = RgbImage::new(pw * panels.len() as u32, ph + band);
    for (k, (p, caption)) in panels.iter().enumerate() {
        let x0 = k as u32 * pw;
        for y in 0..ph {
            for x in 0..pw {
                let (sx, sy) = ((x / f).min(p.width() - 1), (y / f).min(p.height() - 1));
                out.put_pixel(x0 + x, y, *p.get_pixel(sx, sy));
            }
        }
        for (l, text) in caption.iter().enumerate() {
            let y = ph + 2 + l as u32 * LINE * scale;
            draw_text(&mut out, x0 + 2, y, text, scale, Rgb([255, 255, 255]));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glyphs_are_drawn_as_the_font_defines_them() {
        let mut img = RgbImage::new(20, 10);
        draw_text(&mut img, 1, 1, "L7", 1, Rgb([255, 0, 0]));
        for (i, ch) in ['L', '7'].into_iter().enumerate() {
            let glyph = font8x8::legacy::BASIC_LEGACY[ch as usize];
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    let on = img.get_pixel(1 + 8 * i as u32 + col, 1 + row as u32)[0] == 255;
                    assert_eq!(on, bits & (1 << col) != 0, "{ch} row {row} col {col}");
                }
            }
        }
        // Something was drawn, and nothing outside the glyph cells.
        assert!(img.pixels().any(|p| p[0] == 255));
        assert!((0..10).all(|y| img.get_pixel(0, y)[0] == 0 && img.get_pixel(17, y)[0] == 0));
    }

    #[test]
    fn panels_are_upscaled_and_captioned() {
        let mut a = RgbImage::new(32, 32);
        a.put_pixel(3, 5, Rgb([9, 9, 9]));
        let b = RgbImage::new(32, 32);
        let fig = panel_row(
            &[
                (&a, vec!["GT".into()]),
                (&b, vec!["SH".into(), "DSSIM 0.1234".into()]),
            ],
            128,
        );
        // Upscaled x4 to 128, two caption lines of 10 px under the panels.
        assert_eq!(fig.width(), 256);
        assert_eq!(fig.height(), 128 + 2 * 10 + 4);
        assert_eq!(*fig.get_pixel(3 * 4 + 2, 5 * 4 + 3), Rgb([9, 9, 9]));
        // The caption band has white text under each panel.
        let white = |x0: u32| {
            (x0..x0 + 128).any(|x| (128..fig.height()).any(|y| fig.get_pixel(x, y)[0] == 255))
        };
        assert!(white(0) && white(128));
    }
}
