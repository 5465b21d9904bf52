//! A small log-log plot of run time against error, drawn pixel by pixel (with a built-in 5x7
//! font, so that no font file is needed), saved as PNG.

use crate::Result;
use holorig_core::image_io::write_rgb8;
use std::path::Path;

/// One method's (time in seconds, relative error) points.
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

const W: usize = 960;
const H: usize = 640;
const LEFT: usize = 90;
const RIGHT: usize = 250;
const TOP: usize = 30;
const BOTTOM: usize = 70;
const COLOURS: [[u8; 3]; 10] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [148, 103, 189],
    [255, 127, 14],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
    [188, 189, 34],
    [90, 90, 90],
];

fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [30, 17, 17, 17, 17, 17, 30],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'J' => [7, 2, 2, 2, 2, 18, 12],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'Q' => [14, 17, 17, 17, 21, 18, 13],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [1, 2, 2, 4, 8, 8, 16],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        _ => [0; 7],
    }
}

struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = 3 * (y as usize * W + x as usize);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3], thick: i64) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()) as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (
                (x0 + t * (x1 - x0)).round() as i64,
                (y0 + t * (y1 - y0)).round() as i64,
            );
            for dx in -thick / 2..=thick / 2 {
                for dy in -thick / 2..=thick / 2 {
                    self.set(x + dx, y + dy, c);
                }
            }
        }
    }

    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3], scale: i64) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (16 >> col) != 0 {
                        for sx in 0..scale {
                            for sy in 0..scale {
                                self.set(
                                    x + (k as i64 * 6 + col) * scale + sx,
                                    y + row as i64 * scale + sy,
                                    c,
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

fn decades(lo: f64, hi: f64) -> (i32, i32) {
    let a = lo.log10().floor() as i32;
    let b = hi.log10().ceil() as i32;
    (a, if b > a { b } else { a + 1 })
}

/// Plot every curve (log time on x, log error on y) into a PNG at `path` under the given axis
/// labels (upper case: the built-in font has no lower case).
pub fn plot_labelled(path: &Path, curves: &[Curve], x_label: &str, y_label: &str) -> Result<()> {
    let mut cv = Canvas {
        px: vec![255; 3 * W * H],
    };
    let all: Vec<(f64, f64)> = curves
        .iter()
        .flat_map(|c| c.points.iter().copied())
        .filter(|(t, e)| *t > 0.0 && *e > 0.0)
        .collect();
    let (tmin, tmax) = all.iter().fold((f64::INFINITY, 0.0f64), |(a, b), (t, _)| {
        (a.min(*t), b.max(*t))
    });
    let (emin, emax) = all.iter().fold((f64::INFINITY, 0.0f64), |(a, b), (_, e)| {
        (a.min(*e), b.max(*e))
    });
    let (tx0, tx1) = if all.is_empty() {
        (-3, 0)
    } else {
        decades(tmin, tmax)
    };
    let (ey0, ey1) = if all.is_empty() {
        (-8, 0)
    } else {
        decades(emin, emax)
    };
    let (pw, ph) = ((W - LEFT - RIGHT) as f64, (H - TOP - BOTTOM) as f64);
    let map = |t: f64, e: f64| {
        let x = LEFT as f64 + (t.log10() - tx0 as f64) / (tx1 - tx0) as f64 * pw;
        let y = TOP as f64 + (1.0 - (e.log10() - ey0 as f64) / (ey1 - ey0) as f64) * ph;
        (x, y)
    };
    let grey = [200, 200, 200];
    let black = [0, 0, 0];
    for d in tx0..=tx1 {
        let (x, _) = map(10f64.powi(d), 1.0);
        cv.line((x, TOP as f64), (x, (H - BOTTOM) as f64), grey, 1);
        cv.text(
            x as i64 - 12,
            (H - BOTTOM + 8) as i64,
            &format!("1E{d}"),
            black,
            2,
        );
    }
    for d in ey0..=ey1 {
        let (_, y) = map(1.0, 10f64.powi(d));
        cv.line((LEFT as f64, y), ((W - RIGHT) as f64, y), grey, 1);
        cv.text(8, y as i64 - 7, &format!("1E{d}"), black, 2);
    }
    let (l, r, t, b) = (
        LEFT as f64,
        (W - RIGHT) as f64,
        TOP as f64,
        (H - BOTTOM) as f64,
    );
    for (p, q) in [
        ((l, t), (r, t)),
        ((r, t), (r, b)),
        ((r, b), (l, b)),
        ((l, b), (l, t)),
    ] {
        cv.line(p, q, black, 1);
    }
    cv.text(LEFT as i64 + 140, (H - 28) as i64, x_label, black, 2);
    cv.text(8, 6, y_label, black, 2);
    for (k, c) in curves.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let mut pts: Vec<(f64, f64)> = c
            .points
            .iter()
            .copied()
            .filter(|(t, e)| *t > 0.0 && *e > 0.0)
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in pts.windows(2) {
            cv.line(map(w[0].0, w[0].1), map(w[1].0, w[1].1), col, 2);
        }
        for &(tt, e) in &pts {
            let (x, y) = map(tt, e);
            for dx in -3..=3 {
                for dy in -3..=3 {
                    cv.set(x as i64 + dx, y as i64 + dy, col);
                }
            }
        }
        let ly = (TOP + 10 + 22 * k) as i64;
        let lx = (W - RIGHT + 14) as i64;
        for dx in 0..18 {
            for dy in 0..10 {
                cv.set(lx + dx, ly + dy, col);
            }
        }
        cv.text(lx + 24, ly - 2, &c.label, black, 2);
    }
    write_rgb8(path, W as u32, H as u32, &cv.px)?;
    Ok(())
}
