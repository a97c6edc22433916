//! One way to draw figures as SVG: a document, panels with linear or log axes (frame,
//! grid lines or tick marks, tick and axis labels, a title), points and a legend. The
//! bouncing map (`plot`), `bench structure` and `bench accuracy` all draw with it.

use std::fmt::Write;

/// Text made safe for SVG content and attributes: markup escaped, and control
/// characters other than tab and line ends (which XML 1.0 cannot carry at all, escaped
/// or not: a sweep stored before names were checked may have one) shown as U+FFFD.
pub fn esc(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() && !matches!(c, '\t' | '\n' | '\r') { '\u{fffd}' } else { c })
        .collect::<String>()
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// An SVG document being written.
pub struct Svg {
    out: String,
}

impl Svg {
    /// A `w` × `h` document on white, with `title` as its accessible name and, when
    /// `heading` gives a position, as a heading there.
    pub fn new(w: f64, h: f64, title: &str, font_size: f64, heading: Option<(f64, f64)>) -> Svg {
        let t = esc(title);
        let mut out = format!(
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="DejaVu Sans, Helvetica, Arial, sans-serif" font-size="{font_size}" role="img" aria-label="{t}">
<title>{t}</title>
<rect width="100%" height="100%" fill="white"/>
"#
        );
        if let Some((x, y)) = heading {
            let _ =
                writeln!(out, r#"<text x="{x}" y="{y}" font-size="{}" font-weight="bold">{t}</text>"#, font_size + 3.0);
        }
        Svg { out }
    }

    /// Markup written as it is (the caller escapes what it interpolates).
    pub fn raw(&mut self, markup: &str) {
        self.out.push_str(markup);
    }

    pub fn text(&mut self, x: f64, y: f64, anchor: &str, text: &str) {
        let _ = writeln!(self.out, r#"<text x="{x:.2}" y="{y:.2}" text-anchor="{anchor}">{}</text>"#, esc(text));
    }

    /// A legend: a dot and a label per item, one per line from (x, y).
    pub fn legend(&mut self, x: f64, y: f64, items: &[(&str, &str)]) {
        for (k, (colour, label)) in items.iter().enumerate() {
            let ly = y + 22.0 * k as f64;
            let _ = writeln!(
                self.out,
                r#"<circle cx="{x}" cy="{ly}" r="5" fill="{colour}"/><text x="{}" y="{}">{}</text>"#,
                x + 12.0,
                ly + 4.0,
                esc(label)
            );
        }
    }

    pub fn finish(mut self) -> String {
        self.out.push_str("</svg>\n");
        self.out
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    Linear,
    Log10,
}

/// An axis over [lo, hi] in data units (a log axis: both > 0), its ticks (value, label).
#[derive(Clone, Debug)]
pub struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub scale: Scale,
    pub ticks: Vec<(f64, String)>,
    pub label: String,
}

impl Axis {
    /// A linear axis with ticks every `step` from `lo`, labelled with `decimals` digits.
    pub fn linear(lo: f64, hi: f64, step: f64, decimals: usize, label: &str) -> Axis {
        let n = ((hi - lo) / step + 1e-9).floor() as usize;
        let ticks = (0..=n).map(|k| lo + k as f64 * step).map(|v| (v, format!("{v:.decimals$}"))).collect();
        Axis { lo, hi, scale: Scale::Linear, ticks, label: label.to_string() }
    }

    /// A log axis spanning the values (padded by 8 % of the decades, at least 0.1), with a
    /// tick at every power of ten inside.
    pub fn log_around(values: &[f64], label: &str) -> Axis {
        let lo = values.iter().cloned().filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min).log10();
        let hi = values.iter().cloned().filter(|v| *v > 0.0).fold(f64::NEG_INFINITY, f64::max).log10();
        let (lo, hi) = if lo.is_finite() && hi.is_finite() { (lo, hi) } else { (-1.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(0.1);
        let (lo, hi) = (lo - pad, hi + pad);
        let ticks = ((lo.floor() as i32)..=(hi.ceil() as i32))
            .filter(|e| (*e as f64) >= lo && (*e as f64) <= hi)
            .map(|e| (10f64.powi(e), format!("1e{e}")))
            .collect();
        Axis { lo: 10f64.powf(lo), hi: 10f64.powf(hi), scale: Scale::Log10, ticks, label: label.to_string() }
    }

    /// Where `v` falls, 0 at `lo` and 1 at `hi`.
    pub fn frac(&self, v: f64) -> f64 {
        match self.scale {
            Scale::Linear => (v - self.lo) / (self.hi - self.lo),
            Scale::Log10 => (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10()),
        }
    }
}

/// Ticks of a log₁₀ axis from `lo` to `hi` (both log₁₀ values), as a journal figure has
/// them (issue 31): a labelled tick at every decade inside, unlabelled minor ticks at
/// 2–9 × each decade; where fewer than two decades fall inside, 2 × and 5 × are labelled
/// too. The positions are log₁₀ values.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let eps = 1e-9;
    let decades = (lo.ceil() as i32..=hi.floor() as i32).filter(|&k| (k as f64) >= lo - eps).count();
    let mut out = Vec::new();
    for k in (lo.floor() as i32)..=(hi.ceil() as i32) {
        for m in 1..=9 {
            let v = m as f64 * 10f64.powi(k);
            let l = v.log10();
            if l < lo - eps || l > hi + eps {
                continue;
            }
            let labelled = m == 1 || (decades < 2 && (m == 2 || m == 5));
            out.push((l, if labelled { round_label(v) } else { String::new() }));
        }
    }
    out
}

/// Ticks of a linear axis at a round step (1, 2 or 5 × 10ᵏ) with at most `most` of them
/// between `lo` and `hi`, labelled with the digits the step needs.
pub fn linear_ticks(lo: f64, hi: f64, most: usize) -> Vec<(f64, String)> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) || most == 0 {
        return Vec::new();
    }
    let raw = (hi - lo) / most as f64;
    let k = raw.log10().floor();
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * 10f64.powf(k)).find(|s| (hi - lo) / s <= most as f64).unwrap();
    let decimals = (-(step.log10().floor()) as i32).max(0) as usize;
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last).map(|i| (i as f64 * step, format!("{:.*}", decimals, i as f64 * step))).collect()
}

/// A tick value as a person writes it: 0.01, 0.5, 2, 30, 1000.
fn round_label(v: f64) -> String {
    let decimals = (-(v.log10().floor()) as i32).max(0) as usize;
    format!("{:.*}", decimals, v)
}

/// How ticks are drawn: light lines across the panel, or short marks outside it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ticks {
    Grid,
    Marks,
}

/// A plotting area at (left, top) of `width` × `height` with its two axes.
#[derive(Clone, Debug)]
pub struct Panel {
    pub left: f64,
    pub top: f64,
    pub width: f64,
    pub height: f64,
    pub x: Axis,
    pub y: Axis,
    pub title: String,
    pub ticks: Ticks,
}

impl Panel {
    pub fn px(&self, x: f64) -> f64 {
        self.left + self.x.frac(x) * self.width
    }

    /// y grows upwards.
    pub fn py(&self, y: f64) -> f64 {
        self.top + self.height - self.y.frac(y) * self.height
    }

    /// Ticks, their labels, the frame, the axis labels and the title.
    pub fn draw_axes(&self, svg: &mut Svg) {
        let (l, t, r, b) = (self.left, self.top, self.left + self.width, self.top + self.height);
        let mut s = String::new();
        // An unlabelled tick is a minor one: a shorter mark, a fainter grid line.
        let minor = |label: &str| label.is_empty();
        for (v, label) in &self.x.ticks {
            let x = self.px(*v);
            let (y1, y2) =
                if self.ticks == Ticks::Grid { (t, b) } else { (b, b + if minor(label) { 2.5 } else { 4.0 }) };
            let stroke = if self.ticks == Ticks::Grid { "gainsboro" } else { "#333" };
            let _ = writeln!(
                s,
                r#"<line x1="{x:.2}" y1="{y1:.2}" x2="{x:.2}" y2="{y2:.2}" stroke="{stroke}"/><text x="{x:.2}" y="{:.2}" text-anchor="middle">{}</text>"#,
                b + 16.0,
                esc(label)
            );
        }
        for (v, label) in &self.y.ticks {
            let y = self.py(*v);
            let (x1, x2) =
                if self.ticks == Ticks::Grid { (l, r) } else { (l - if minor(label) { 2.5 } else { 4.0 }, l) };
            let stroke = if self.ticks == Ticks::Grid { "gainsboro" } else { "#333" };
            let _ = writeln!(
                s,
                r#"<line x1="{x1:.2}" y1="{y:.2}" x2="{x2:.2}" y2="{y:.2}" stroke="{stroke}"/><text x="{:.2}" y="{:.2}" text-anchor="end">{}</text>"#,
                l - 6.0,
                y + 4.0,
                esc(label)
            );
        }
        let _ = writeln!(
            s,
            r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="#333"/>"##,
            self.width, self.height
        );
        let _ = writeln!(
            s,
            r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{}</text><text transform="translate({:.2},{:.2}) rotate(-90)" text-anchor="middle">{}</text>"#,
            l + self.width / 2.0,
            b + 34.0,
            esc(&self.x.label),
            l - 48.0,
            t + self.height / 2.0,
            esc(&self.y.label)
        );
        if !self.title.is_empty() {
            let _ = writeln!(s, r#"<text x="{l}" y="{:.2}" font-size="13">{}</text>"#, t - 8.0, esc(&self.title));
        }
        svg.raw(&s);
    }

    /// A dot at (x, y) with a hover text and, optionally, a small label beside it.
    pub fn point(&self, svg: &mut Svg, (x, y): (f64, f64), colour: &str, tip: &str, label: Option<&str>) {
        let (cx, cy) = (self.px(x), self.py(y));
        let mut s = format!(
            r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="4.5" fill="{colour}" fill-opacity="0.85"><title>{}</title></circle>"#,
            esc(tip)
        );
        if let Some(l) = label {
            let _ = write!(
                s,
                r#"<text x="{:.1}" y="{:.1}" font-size="9" fill="{colour}">{}</text>"#,
                cx + 5.0,
                cy - 4.0,
                esc(l)
            );
        }
        s.push('\n');
        svg.raw(&s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 31: decades labelled, minor ticks unlabelled; a short range labels 2 and 5;
    /// a linear axis at a round step.
    #[test]
    fn ticks_fall_at_decades_and_round_values() {
        let labels =
            |t: &[(f64, String)]| t.iter().filter(|(_, l)| !l.is_empty()).map(|(_, l)| l.clone()).collect::<Vec<_>>();
        // 0.05–20 m/s: decades 0.1, 1, 10 labelled; 0.05…0.09, 0.2…0.9, 2…9, 20 minor.
        let t = log_ticks(0.05f64.log10(), 20f64.log10());
        assert_eq!(labels(&t), ["0.1", "1", "10"]);
        assert_eq!(t.len(), 6 + 9 + 9 + 1, "{t:?}");
        assert!((t[0].0 - 0.05f64.log10()).abs() < 1e-12);
        // 0.5–5 m/s: one decade inside; 2 and 5 labelled as well.
        assert_eq!(labels(&log_ticks(0.5f64.log10(), 5f64.log10())), ["0.5", "1", "2", "5"]);
        let phi = linear_ticks(0.32, 0.71, 8);
        assert_eq!(
            phi.iter().map(|(_, l)| l.as_str()).collect::<Vec<_>>(),
            ["0.35", "0.40", "0.45", "0.50", "0.55", "0.60", "0.65", "0.70"]
        );
        assert_eq!(
            linear_ticks(0.1, 0.9, 5).iter().map(|(_, l)| l.as_str()).collect::<Vec<_>>(),
            ["0.2", "0.4", "0.6", "0.8"]
        );
        assert!(log_ticks(1.0, 1.0).is_empty() && linear_ticks(f64::NAN, 1.0, 4).is_empty());
    }

    #[test]
    fn axes_map_values_and_ticks_where_they_belong() {
        let x = Axis::linear(0.0, 12.0, 2.0, 0, "n_c");
        assert_eq!(x.ticks.len(), 7);
        assert_eq!(x.ticks[6], (12.0, "12".to_string()));
        let y = Axis::log_around(&[1e-6, 1e-2], "error");
        assert!(y.lo < 1e-6 && y.hi > 1e-2);
        assert_eq!(y.ticks.iter().map(|t| t.1.as_str()).collect::<Vec<_>>(), ["1e-6", "1e-5", "1e-4", "1e-3", "1e-2"]);
        let p =
            Panel { left: 10.0, top: 20.0, width: 100.0, height: 50.0, x, y, title: "t".into(), ticks: Ticks::Grid };
        assert_eq!((p.px(0.0), p.px(12.0)), (10.0, 110.0));
        assert!(p.py(1e-2) < p.py(1e-6), "up is larger");
        let mut svg = Svg::new(200.0, 100.0, "a < b", 12.0, Some((10.0, 15.0)));
        p.draw_axes(&mut svg);
        p.point(&mut svg, (6.0, 1e-4), "red", "tip & more", Some("3"));
        let out = svg.finish();
        assert!(out.contains("a &lt; b") && out.contains("tip &amp; more") && out.ends_with("</svg>\n"));
        assert_eq!(esc("bell\u{7} & esc\u{1b}\t"), "bell\u{fffd} &amp; esc\u{fffd}\t");
        assert_eq!(out.matches("stroke=\"gainsboro\"").count(), 7 + 5);
    }
}
