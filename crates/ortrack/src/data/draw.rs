//! Minimal drawing on frames for visualisations: box outlines and short labels
//! (digits, `.`, `#`, `:`, `-`, space and a few letters) in a built-in 3x5 pixel
//! font, so no font file is needed.

use super::FrameBuf;

/// Glyphs of the built-in font: 5 rows of 3 bits (MSB = left column).
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        ':' => [0b000, 0b010, 0b000, 0b010, 0b000],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '#' => [0b101, 0b111, 0b101, 0b111, 0b101],
        ' ' => [0; 5],
        's' => [0b011, 0b100, 0b010, 0b001, 0b110],
        'c' => [0b000, 0b011, 0b100, 0b100, 0b011],
        'o' => [0b000, 0b111, 0b101, 0b101, 0b111],
        'r' => [0b000, 0b110, 0b101, 0b100, 0b100],
        'e' => [0b111, 0b100, 0b111, 0b100, 0b111],
        'f' => [0b011, 0b100, 0b110, 0b100, 0b100],
        'p' => [0b111, 0b101, 0b111, 0b100, 0b100],
        _ => return None,
    })
}

#[inline]
fn put(img: &mut FrameBuf, x: i64, y: i64, rgb: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    if x >= 0 && y >= 0 && x < w && y < h {
        let i = 3 * (y as usize * w as usize + x as usize);
        img.as_raw_mut()[i..i + 3].copy_from_slice(&rgb);
    }
}

fn fill(img: &mut FrameBuf, x0: i64, y0: i64, x1: i64, y1: i64, rgb: [u8; 3]) {
    let x0 = x0.max(0);
    let y0 = y0.max(0);
    let x1 = x1.min(img.width() as i64);
    let y1 = y1.min(img.height() as i64);
    for y in y0..y1 {
        for x in x0..x1 {
            put(img, x, y, rgb);
        }
    }
}

/// Draws the outline of box `[x, y, w, h]` (frame pixels), `thickness` pixels
/// wide, inside the box edges; parts outside the image are skipped. Non-finite
/// boxes draw nothing.
pub fn draw_box(img: &mut FrameBuf, bbox: [f64; 4], rgb: [u8; 3], thickness: usize) {
    if !bbox.iter().all(|v| v.is_finite()) {
        return;
    }
    let lim = 1e7;
    let x0 = bbox[0].round().clamp(-lim, lim) as i64;
    let y0 = bbox[1].round().clamp(-lim, lim) as i64;
    let x1 = (bbox[0] + bbox[2]).round().clamp(-lim, lim) as i64;
    let y1 = (bbox[1] + bbox[3]).round().clamp(-lim, lim) as i64;
    let t = thickness.max(1) as i64;
    fill(img, x0, y0, x1, y0 + t, rgb);
    fill(img, x0, y1 - t, x1, y1, rgb);
    fill(img, x0, y0, x0 + t, y1, rgb);
    fill(img, x1 - t, y0, x1, y1, rgb);
}

/// Draws `text` with its top-left corner at `(x, y)`, each font pixel a
/// `scale x scale` square, on a dark backing box for legibility. Characters
/// the font lacks are drawn as spaces.
pub fn draw_label(img: &mut FrameBuf, x: i64, y: i64, text: &str, rgb: [u8; 3], scale: usize) {
    let s = scale.max(1) as i64;
    let n = text.chars().count() as i64;
    fill(img, x - s, y - s, x + n * 4 * s, y + 6 * s, [0, 0, 0]);
    for (i, c) in text.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        let cx = x + i as i64 * 4 * s;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..3 {
                if bits & (0b100 >> col) != 0 {
                    let px = cx + col * s;
                    let py = y + r as i64 * s;
                    fill(img, px, py, px + s, py + s, rgb);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_outline_is_drawn_and_clipped() {
        let mut img = FrameBuf::filled(20, 10, [0, 0, 0]).unwrap();
        draw_box(&mut img, [2.0, 2.0, 5.0, 4.0], [255, 0, 0], 1);
        let v = img.view();
        assert_eq!(v.pixel(2, 2), [255, 0, 0]);
        assert_eq!(v.pixel(6, 5), [255, 0, 0]);
        assert_eq!(v.pixel(4, 4), [0, 0, 0]);
        // Partly outside, and NaN: no panic.
        draw_box(&mut img, [15.0, -5.0, 100.0, 100.0], [0, 255, 0], 2);
        draw_box(&mut img, [f64::NAN, 0.0, 1.0, 1.0], [0, 255, 0], 2);
        assert_eq!(img.view().pixel(15, 0), [0, 255, 0]);
    }

    #[test]
    fn labels_draw_known_glyphs() {
        let mut img = FrameBuf::filled(40, 12, [9, 9, 9]).unwrap();
        draw_label(&mut img, 1, 1, "1.0", [255, 255, 255], 1);
        let v = img.view();
        // '1' has its top-middle pixel set; the backing box is black.
        assert_eq!(v.pixel(2, 1), [255, 255, 255]);
        assert_eq!(v.pixel(1, 1), [0, 0, 0]);
        assert_eq!(v.pixel(39, 11), [9, 9, 9]);
        draw_label(&mut img, -10, -10, "x?", [1, 2, 3], 3);
    }
}
