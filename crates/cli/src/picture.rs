//! `vla infer --attention-png`: one captured denoising step drawn the way the paper's
//! Fig. 3 and Fig. 4 show it.
//!
//! Left: the action queries' attention over every logical key (π0.5: vision | language |
//! actions; GR00T: state | future tokens | actions), averaged over layers and heads; one row per action query, camera and
//! token-slot boundaries marked, each block's columns rescaled to a readable width.
//! Right: the row-normalised p×p action self-attention `S` AutoHorizon reads, with the
//! chosen execution horizon N marked. Colours are log-scaled (three decades below each
//! panel's maximum); exact zeros (masked cameras, padding tokens) are grey. Text uses a
//! built-in 3×5 bitmap font, so no system fonts are needed.

use std::ops::Range;
use std::path::Path;

use anyhow::{bail, Context, Result};
use vla_core::AttentionCapture;

use crate::output::write_atomically;

/// What the picture annotates besides the weights.
pub struct Annotations<'a> {
    pub step: usize,
    pub horizon: usize,
    /// AutoHorizon's forward / backward horizons, when that strategy decided.
    pub forward_backward: Option<(usize, usize)>,
    pub strategy: &'a str,
    /// Names of the key blocks before the token slots: π0.5's short camera names in slot
    /// order, GR00T's state and future tokens.
    pub cameras: Vec<String>,
    /// The title's name for those keys (`vision | language`, `state | future tokens`).
    pub context: &'a str,
}

const PANEL_H: usize = 300;
const MARGIN: usize = 16;
const SCALE: usize = 2; // font pixel size
const LINE: usize = 6 * SCALE; // text line height
const BG: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [20, 20, 24];
const GREY: [u8; 3] = [150, 150, 150];
const ZERO: [u8; 3] = [95, 95, 100];
const MARK: [u8; 3] = [255, 40, 40];
const DECADES: f64 = 3.0;

pub fn write(path: &Path, capture: &AttentionCapture, notes: &Annotations) -> Result<()> {
    let bytes = render(capture, notes)?;
    write_atomically(path, &bytes)
}

/// The PNG file's bytes.
pub fn render(capture: &AttentionCapture, notes: &Annotations) -> Result<Vec<u8>> {
    let Some(block) = capture.step(notes.step) else {
        bail!(
            "denoising step {} was not captured (captured: {:?})",
            notes.step,
            capture.steps
        );
    };
    let (p, keys) = (capture.queries, capture.keys);
    let layout = &capture.layout;
    let prefix = layout.logical_prefix_len;
    if p < 1 || keys != prefix + p {
        bail!("capture has {keys} keys, expected {prefix} prefix keys + {p} actions");
    }
    // Mean over layers and heads: (p, keys).
    let mut mean = vec![0.0f64; p * keys];
    for lh in block.chunks_exact(p * keys) {
        for (m, &w) in mean.iter_mut().zip(lh) {
            *m += f64::from(w);
        }
    }
    let count = (capture.layers * capture.heads).max(1) as f64;
    mean.iter_mut().for_each(|m| *m /= count);
    // S exactly as the horizon strategies compute it from this step (the same function on the
    // same weights), so the picture cannot disagree with the horizon printed beside it.
    let s = vla_robot::horizon_attention(capture, notes.step)?
        .normalized()
        .context("action self-attention S")?;

    // Key blocks and their drawn widths.
    let mut blocks: Vec<(String, Range<usize>, usize)> = Vec::new();
    for (i, slot) in layout.camera_slots.iter().enumerate() {
        let name = notes
            .cameras
            .get(i)
            .cloned()
            .unwrap_or_else(|| format!("camera {i}"));
        blocks.push((name, slot.clone(), 150));
    }
    let tokens = layout.token_slots.clone();
    blocks.push((format!("language ({})", tokens.len()), tokens, 200));
    blocks.push((format!("actions ({p})"), prefix..keys, 200));
    let blocks: Vec<(String, Range<usize>, usize)> = blocks
        .into_iter()
        .filter(|(_, r, _)| !r.is_empty())
        .map(|(name, r, target)| {
            let per = (target / r.len()).max(1);
            let width = if r.len() >= target {
                target
            } else {
                per * r.len()
            };
            (name, r, width)
        })
        .collect();

    let row_h = (PANEL_H / p).max(1);
    let panel_h = row_h * p;
    let cell = row_h;
    let left_w: usize = blocks.iter().map(|b| b.2).sum::<usize>() + 2 * (blocks.len() - 1);
    let axis_w = 10 * 4 * SCALE / 2 + 8;
    let x0 = MARGIN + axis_w;
    let x1 = x0 + left_w + 60; // right panel
    let right_w = (cell * p).max(160);
    let y0 = MARGIN + 3 * LINE + 8;
    let legend_y = y0 + panel_h + 3 * LINE + 6;
    let width = (x1 + right_w.max(42 * 4 * SCALE) + MARGIN).max(x0 + 700);
    let height = legend_y + 4 * LINE + MARGIN;
    let mut c = Canvas::new(width, height);

    let fb = notes
        .forward_backward
        .map(|(f, b)| format!(" (forward {f}, backward {b})"))
        .unwrap_or_default();
    c.text(
        MARGIN,
        MARGIN,
        &format!(
            "denoising step {} - mean over {} layers x {} heads - {} - execution horizon N = {}{fb}",
            notes.step, capture.layers, capture.heads, notes.strategy, notes.horizon
        ),
        INK,
    );
    c.text(
        x0,
        MARGIN + LINE + 6,
        &format!("action queries -> {} | action keys", notes.context),
        INK,
    );
    c.text(
        x1,
        MARGIN + LINE + 6,
        "action self-attention s (rows normalised)",
        INK,
    );

    // Left panel.
    let max_left = mean.iter().cloned().fold(0.0, f64::max);
    let mut x = x0;
    for (bi, (name, range, w)) in blocks.iter().enumerate() {
        for px in 0..*w {
            let (k0, k1) = column_keys(range, *w, px);
            for i in 0..p {
                let row = &mean[i * keys..(i + 1) * keys];
                let v = row[k0..k1].iter().sum::<f64>() / (k1 - k0) as f64;
                let colour = colour(v, max_left);
                c.fill(x + px, y0 + i * row_h, 1, row_h, colour);
            }
        }
        // Per-block labels, clipped to the block's width.
        let max_chars = (*w / (4 * SCALE)).max(1);
        let label: String = name.chars().take(max_chars).collect();
        c.text(x, y0 + panel_h + 4, &label, INK);
        let keys_label: String = format!("{} keys", range.len())
            .chars()
            .take(max_chars)
            .collect();
        c.text(x, y0 + panel_h + 4 + LINE, &keys_label, GREY);
        x += w;
        if bi + 1 < blocks.len() {
            c.fill(x, y0 - 4, 2, panel_h + 8, INK);
            x += 2;
        }
    }
    // Horizon mark on the queries.
    c.dashed_h(x0, x0 + left_w, y0 + notes.horizon.min(p) * row_h, MARK);
    axis_rows(&mut c, x0, y0, row_h, p);

    // Right panel: S.
    let max_s = s.iter().cloned().fold(0.0, f64::max);
    for i in 0..p {
        for j in 0..p {
            c.fill(
                x1 + j * cell,
                y0 + i * cell,
                cell,
                cell,
                colour(s[i * p + j], max_s),
            );
        }
    }
    let n = notes.horizon.min(p);
    c.fill(x1 + n * cell, y0 - 4, 2, panel_h + 8, MARK);
    c.dashed_h(x1, x1 + p * cell, y0 + n * cell, MARK);
    c.text(
        x1 + n * cell + 4,
        y0 + panel_h + 4,
        &format!("n = {n}"),
        MARK,
    );
    c.text(
        x1,
        y0 + panel_h + 4 + LINE,
        &format!("action keys 0..{}", p - 1),
        GREY,
    );

    // Legend strip.
    let lx = x0;
    let lw = 300;
    for px in 0..lw {
        let v = 10f64.powf(-DECADES * (1.0 - px as f64 / (lw - 1) as f64));
        c.fill(lx + px, legend_y, 1, LINE, colour(v, 1.0));
    }
    c.text(lx, legend_y + LINE + 4, "1e-3 x max", INK);
    c.text(lx + lw - 3 * 4 * SCALE, legend_y + LINE + 4, "max", INK);
    c.fill(lx + lw + 30, legend_y, 3 * LINE, LINE, ZERO);
    c.text(
        lx + lw + 30 + 3 * LINE + 8,
        legend_y + 2,
        "exactly 0 (masked camera, padding)",
        INK,
    );
    c.fill(
        lx + lw + 30,
        legend_y + LINE + 4 + LINE / 2,
        3 * LINE,
        2,
        MARK,
    );
    c.text(
        lx + lw + 30 + 3 * LINE + 8,
        legend_y + LINE + 6,
        "execution horizon n (log colour scale, per panel)",
        INK,
    );

    c.png()
}

/// Keys `[k0, k1)` drawn by pixel column `px` of a block `w` pixels wide.
fn column_keys(range: &Range<usize>, w: usize, px: usize) -> (usize, usize) {
    let n = range.len();
    let k0 = range.start + px * n / w;
    let k1 = (range.start + (px + 1) * n / w).max(k0 + 1).min(range.end);
    (k0, k1)
}

fn axis_rows(c: &mut Canvas, x0: usize, y0: usize, row_h: usize, p: usize) {
    let right = x0 - 4;
    let label = |c: &mut Canvas, text: &str, y: usize| {
        let w = text.chars().count() * 4 * SCALE;
        c.text(right.saturating_sub(w), y, text, GREY);
    };
    label(c, "query 0", y0);
    label(c, &format!("{}", p - 1), y0 + p * row_h - LINE);
}

/// Log colour scale: three decades below `max` map onto a perceptual ramp; exact zeros grey.
fn colour(v: f64, max: f64) -> [u8; 3] {
    if v <= 0.0 || max <= 0.0 {
        return ZERO;
    }
    let t = ((v / max).log10() / DECADES + 1.0).clamp(0.0, 1.0);
    ramp(t)
}

/// A viridis-like ramp (dark blue → teal → yellow), `t` in [0, 1].
fn ramp(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 9] = [
        [13.0, 8.0, 135.0],
        [72.0, 26.0, 108.0],
        [59.0, 82.0, 139.0],
        [44.0, 114.0, 142.0],
        [33.0, 145.0, 140.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mix = |k: usize| (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f).round() as u8;
    [mix(0), mix(1), mix(2)]
}

struct Canvas {
    w: usize,
    h: usize,
    pixels: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        let mut pixels = Vec::with_capacity(w * h * 3);
        for _ in 0..w * h {
            pixels.extend_from_slice(&BG);
        }
        Self { w, h, pixels }
    }

    fn fill(&mut self, x: usize, y: usize, w: usize, h: usize, rgb: [u8; 3]) {
        for yy in y..(y + h).min(self.h) {
            for xx in x..(x + w).min(self.w) {
                let i = (yy * self.w + xx) * 3;
                self.pixels[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }

    fn dashed_h(&mut self, x0: usize, x1: usize, y: usize, rgb: [u8; 3]) {
        let mut x = x0;
        while x < x1 {
            self.fill(x, y.saturating_sub(1), 6.min(x1 - x), 2, rgb);
            x += 10;
        }
    }

    /// Text in the 3×5 font at `SCALE`, upper-cased, 4·SCALE pixels per character.
    fn text(&mut self, x: usize, y: usize, text: &str, rgb: [u8; 3]) {
        for (n, ch) in text.chars().enumerate() {
            let glyph = glyph(ch.to_ascii_uppercase());
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) != 0 {
                        self.fill(
                            x + n * 4 * SCALE + col * SCALE,
                            y + row * SCALE,
                            SCALE,
                            SCALE,
                            rgb,
                        );
                    }
                }
            }
        }
    }

    fn png(&self) -> Result<Vec<u8>> {
        let image = image::RgbImage::from_raw(self.w as u32, self.h as u32, self.pixels.clone())
            .context("picture buffer has the wrong size")?;
        let mut bytes = Vec::new();
        image
            .write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .context("cannot encode the attention picture as PNG")?;
        Ok(bytes)
    }
}

/// 3×5 glyphs, one row of three bits per entry (MSB = left).
fn glyph(ch: char) -> [u8; 5] {
    match ch {
        'A' => [0b010, 0b101, 0b111, 0b101, 0b101],
        'B' => [0b110, 0b101, 0b110, 0b101, 0b110],
        'C' => [0b011, 0b100, 0b100, 0b100, 0b011],
        'D' => [0b110, 0b101, 0b101, 0b101, 0b110],
        'E' => [0b111, 0b100, 0b110, 0b100, 0b111],
        'F' => [0b111, 0b100, 0b110, 0b100, 0b100],
        'G' => [0b011, 0b100, 0b101, 0b101, 0b011],
        'H' => [0b101, 0b101, 0b111, 0b101, 0b101],
        'I' => [0b111, 0b010, 0b010, 0b010, 0b111],
        'J' => [0b001, 0b001, 0b001, 0b101, 0b010],
        'K' => [0b101, 0b101, 0b110, 0b101, 0b101],
        'L' => [0b100, 0b100, 0b100, 0b100, 0b111],
        'M' => [0b101, 0b111, 0b111, 0b101, 0b101],
        'N' => [0b110, 0b101, 0b101, 0b101, 0b101],
        'O' => [0b010, 0b101, 0b101, 0b101, 0b010],
        'P' => [0b110, 0b101, 0b110, 0b100, 0b100],
        'Q' => [0b010, 0b101, 0b101, 0b110, 0b011],
        'R' => [0b110, 0b101, 0b110, 0b101, 0b101],
        'S' => [0b011, 0b100, 0b010, 0b001, 0b110],
        'T' => [0b111, 0b010, 0b010, 0b010, 0b010],
        'U' => [0b101, 0b101, 0b101, 0b101, 0b111],
        'V' => [0b101, 0b101, 0b101, 0b101, 0b010],
        'W' => [0b101, 0b101, 0b111, 0b111, 0b101],
        'X' => [0b101, 0b101, 0b010, 0b101, 0b101],
        'Y' => [0b101, 0b101, 0b010, 0b010, 0b010],
        'Z' => [0b111, 0b001, 0b010, 0b100, 0b111],
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b110, 0b001, 0b010, 0b100, 0b111],
        '3' => [0b110, 0b001, 0b010, 0b001, 0b110],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b110, 0b001, 0b110],
        '6' => [0b011, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b110],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        ',' => [0b000, 0b000, 0b000, 0b010, 0b100],
        ':' => [0b000, 0b010, 0b000, 0b010, 0b000],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '_' => [0b000, 0b000, 0b000, 0b000, 0b111],
        '=' => [0b000, 0b111, 0b000, 0b111, 0b000],
        '>' => [0b100, 0b010, 0b001, 0b010, 0b100],
        '<' => [0b001, 0b010, 0b100, 0b010, 0b001],
        '(' => [0b010, 0b100, 0b100, 0b100, 0b010],
        ')' => [0b010, 0b001, 0b001, 0b001, 0b010],
        '|' => [0b010, 0b010, 0b010, 0b010, 0b010],
        '/' => [0b001, 0b001, 0b010, 0b100, 0b100],
        '×' => [0b000, 0b101, 0b010, 0b101, 0b000],
        _ => [0; 5],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vla_core::KeyLayout;

    #[test]
    fn renders_a_png_for_a_small_capture() {
        let (p, prefix) = (6, 10);
        let keys = prefix + p;
        let weights: Vec<f32> = (0..2 * 2 * p * keys)
            .map(|i| ((i % 7) as f32 + 0.5) / 100.0)
            .collect();
        let action_weights = weights
            .chunks_exact(keys)
            .flat_map(|row| row[prefix..].to_vec())
            .collect();
        let capture = AttentionCapture {
            steps: vec![2],
            layers: 2,
            heads: 2,
            queries: p,
            keys,
            weights,
            action_weights,
            layout: KeyLayout {
                logical_prefix_len: prefix,
                kept: (0..prefix).collect(),
                language: 4..10,
                camera_slots: std::iter::once(0..4).collect(),
                token_slots: 4..10,
            },
        };
        let notes = Annotations {
            step: 2,
            horizon: 3,
            forward_backward: Some((3, 4)),
            strategy: "autohorizon",
            cameras: vec!["base_0_rgb".into()],
            context: "vision | language",
        };
        let png = render(&capture, &notes).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let missing = Annotations { step: 5, ..notes };
        assert!(render(&capture, &missing)
            .unwrap_err()
            .to_string()
            .contains("step 5 was not captured"));
    }
}
